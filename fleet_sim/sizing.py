"""``fleet-sim size``: the smallest air bitrate that carries a fleet's feedback safely.

For every fleet size ``N`` and link policy ``P`` the scenario is run on a
constrained channel at a series of bitrates, and the smallest bitrate (bit/s on
air) is searched at which every seed shows no deadline miss and no safety
violation.

1. **Reference runs** at ``channel.bitrate = 1e12`` bit/s (plenty of capacity,
   but the timing and design of any constrained channel: a command acts at the
   next sample tick) give the measured link duty (mean ``link_duty``), the air
   bits per delivered telemetry sample (all traffic, radio packet overhead
   included) and the reference air load (bit/s).
2. **Bounds** (bit/s of air bitrate): the *necessary average*
   ``N * duty * sample_rate * bits_per_sample / (1 - 2 latency sample_rate)``
   (the measured traffic squeezed into the airtime of a tick) and the *worst
   case from the design*, the same with the design's worst-case duty
   ``max over the fleet's axes of t_max_used / (t_max_used + t_off)`` (an axis
   that never needs feedback again counts 0; 1 for continuous and
   event-triggered feedback, ``on / (on + off)`` for periodic). Both are averages:
   bursts of links on at once can need more, and with ``lost_frames`` slack in
   the deadlines a scheduler may serve a drone less often than every tick and
   need less.
3. **Search** (bracketing, not a grid): ``hi`` starts at
   ``max(worst case, 1.25 x necessary)`` and doubles while it fails (at most 8
   times, else "not found"); ``lo`` starts at ``necessary / 1.25`` and halves
   while it passes (at most 8 times); then ``b = sqrt(lo hi)`` bisects until
   ``hi / lo <= 1 + tolerance``. When ``hi`` had to double, the last failing
   ``hi`` is already a failing bitrate below the passing one and serves as
   ``lo`` directly (a tighter bracket, so fewer runs). The result is
   the smallest bitrate seen to pass. Feasibility is not strictly monotone in
   the bitrate (a different bitrate shifts the scheduler's decisions, and with
   them the times at which the links switch on); the search assumes it is, and
   ``sizing_runs.csv`` lists every run for a look at the neighbourhood.

The searches of all ``(N, P)`` pairs advance in lockstep: each round every
unfinished search proposes one bitrate and the runs of all pairs and seeds of
the round are submitted together, to local processes or a Dask scheduler. A
proposal depends only on finished results, and a run only on its scenario,
bitrate and seed, so the outcome is the same on any number of workers.

Every finished run is written at once to ``DIR/runs/`` (the run store of
:mod:`fleet_sim.store`), named by fleet size, policy, bitrate (6 significant
digits, the value actually simulated) and seed; a restarted ``size`` reuses the
runs whose scenario (after the overrides), seed and fleet-sim version are
unchanged, and computes the others again.
"""

from __future__ import annotations

import math
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from .errors import InputError
from .files import check_out_dir, default_out
from .memory import check_memory
from .provenance import Clock, resolved_data, write_metadata, write_toml
from .store import Job, RunStore, Tally, fingerprint, progress_bar
from .scenario import POLICIES, load_scenario, override, read_toml

__all__ = [
    "RunKey",
    "Search",
    "SizeRequest",
    "bounds",
    "format_bitrate",
    "parse_request",
    "run_size",
    "size_command",
    "stable_bitrate",
    "worst_case_duty",
]

DEFAULT_POLICIES = ("intermittent", "continuous")
REFERENCE_BITRATE = 1e12
"""bit/s: a constrained channel with plenty of capacity (the reference runs)."""
WIDEN = 1.25
"""Factor between the bounds and the first bracket ends."""
MAX_STEPS = 8
"""Most doublings of ``hi`` and halvings of ``lo``."""
MAX_BISECTIONS = 60
MAX_SIZES = 1000
"""Most fleet sizes of one sizing."""
MAX_SEEDS = 10_000
"""Most seeds per bitrate."""
FLOOR_BPS = 1000.0
"""bit/s: start of the bracket when the reference runs carry no traffic at all."""
OCCUPANCY = ["drones_on_mean", "drones_on_p99", "drones_on_peak", "samples_granted_mean", "samples_granted_p99",
             "samples_granted_peak", "early_wakes"]
"""Per-tick occupancy figures of a run (``summary.json``), in ``sizing_runs.csv`` and, at the
minimum bitrate, in ``sizing.csv``."""
SIZING_COLUMNS = ["drones", "policy", "min_bitrate", "found", "necessary_bps", "worst_case_bps", "duty",
                  "worst_case_duty", "bits_per_sample", "reference_air_load_bps", "lo_bps", "evaluations",
                  "runs", "seeds", "ratio_to_necessary", *OCCUPANCY, "note"]
RUN_COLUMNS = ["drones", "policy", "bitrate", "seed", "role", "deadline_misses", "safety_violations",
               "link_duty", "air_load_bps", "samples", *OCCUPANCY, "pass"]


# ----------------------------------------------------------------------------
# The request and its checks
# ----------------------------------------------------------------------------
@dataclass(frozen=True)
class SizeRequest:
    """A checked ``size`` request.

    Attributes
    ----------
    scenario : str
        Scenario file (TOML).
    drones : tuple of int
        Fleet sizes, ascending.
    policies : tuple of str
        Link policies (from :data:`~fleet_sim.scenario.POLICIES`).
    seeds : int
        Runs per bitrate: seeds ``scenario.seed + 0, 1, ..., seeds - 1``.
    tolerance : float
        The search stops when ``hi / lo <= 1 + tolerance``.
    duration : float or None
        Overrides the scenario's duration (s).
    """

    scenario: str
    drones: tuple[int, ...]
    policies: tuple[str, ...] = DEFAULT_POLICIES
    seeds: int = 3
    tolerance: float = 0.02
    duration: float | None = None


def _parse_drones(text: str) -> tuple[int, ...]:
    parts = [p.strip() for p in str(text).split(",")]
    try:
        values = [int(p) for p in parts]
    except ValueError:
        values = []
    if not values or any(v < 1 for v in values):
        raise InputError(f"must be a comma-separated list of positive integers (fleet sizes), e.g. 10,50,100; "
                         f"got {text!r}", key="--drones")
    if len(set(values)) != len(values):
        raise InputError(f"lists a fleet size twice: {text!r}", key="--drones")
    if len(values) > MAX_SIZES:
        raise InputError(f"lists {len(values)} fleet sizes, more than a sizing may search ({MAX_SIZES})",
                         key="--drones")
    return tuple(sorted(values))


def _parse_policies(text: str) -> tuple[str, ...]:
    names = [p.strip() for p in str(text).split(",")]
    for name in names:
        if name not in POLICIES:
            raise InputError(f"unknown policy {name!r}; choose from {', '.join(POLICIES)}", key="--policies")
    if len(set(names)) != len(names):
        raise InputError(f"lists a policy twice: {text!r}", key="--policies")
    return tuple(names)


def _parse_number(text, key: str, kind, what: str, maximum: float = math.inf):
    try:
        value = kind(text)
    except (TypeError, ValueError, OverflowError):
        raise InputError(f"must be {what}, got {text!r}", key=key) from None
    if not math.isfinite(value) or value <= 0 or value > maximum:
        raise InputError(f"must be {what}, got {text!r}", key=key)
    return value


def parse_request(scenario, drones, policies=None, seeds=3, tolerance=0.02, duration=None) -> SizeRequest:
    """Check the command-line values (strings or numbers); an :class:`InputError` names the flag."""
    return SizeRequest(
        scenario=str(scenario),
        drones=_parse_drones(drones) if isinstance(drones, str) else _parse_drones(",".join(map(str, drones))),
        policies=DEFAULT_POLICIES if policies is None else
        _parse_policies(policies if isinstance(policies, str) else ",".join(policies)),
        seeds=_parse_number(seeds, "--seeds", int, f"an integer from 1 to {MAX_SEEDS}", MAX_SEEDS),
        tolerance=_parse_number(tolerance, "--tolerance", float, "a number > 0 (relative width of the bracket)"),
        duration=None if duration is None else _parse_number(duration, "--duration", float, "a duration > 0 (s)"),
    )


# ----------------------------------------------------------------------------
# Runs: keys, overrides, identity, execution
# ----------------------------------------------------------------------------
def stable_bitrate(bitrate: float) -> float:
    """``bitrate`` (bit/s) rounded to 6 significant digits: the value simulated and stored."""
    return float(f"{bitrate:.6g}")


@dataclass(frozen=True)
class RunKey:
    """One run: fleet size, policy, bitrate (bit/s, from :func:`stable_bitrate`), seed."""

    drones: int
    policy: str
    bitrate: float
    seed: int

    @property
    def stem(self) -> str:
        """File name (without ``.json``) of the run under ``DIR/runs/``."""
        return f"n{self.drones}_{self.policy}_b{self.bitrate:.6g}_s{self.seed}"


def _overrides(request: SizeRequest, base, key: RunKey) -> dict:
    """Dotted scenario overrides of the run ``key``."""
    from .compare import policy_overrides

    out = {"fleet.drones": key.drones, "channel.bitrate": key.bitrate, "seed": key.seed,
           **policy_overrides(base, key.policy)}
    if request.duration is not None:
        out["duration"] = request.duration
    return out


def _execute(path: str, key: RunKey, overrides: dict) -> dict:
    """Simulate one run; the few summary figures the sizing needs."""
    from .metrics import summary
    from .runner import simulate

    scenario = load_scenario(path, overrides)
    s = summary(simulate(scenario, seed=key.seed))
    return {
        "drones": key.drones, "policy": key.policy, "bitrate": key.bitrate,
        "seed": key.seed, "deadline_misses": s["deadline_misses"], "safety_violations": s["safety_violations"],
        "link_duty": s["link_duty"], "air_load_bps": s["air_load_bps"], "air_bits": 8.0 * s["air_bytes"],
        "samples": int(s["messages_by_type"].get("LOCAL_POSITION_NED", 0)), "duration_s": s["duration_s"],
        **{k: s[k] for k in OCCUPANCY},
        "pass": s["deadline_misses"] == 0 and s["safety_violations"] == 0,
    }


class _Runs:
    """The runs of a sizing: its :class:`~fleet_sim.store.RunStore` under ``DIR/runs/``,
    by :class:`RunKey`. ``run(keys)`` returns the rows of ``keys``, reading finished
    runs from the store and simulating the others together."""

    def __init__(self, request: SizeRequest, base, store: RunStore):
        self.request = request
        self.base = base
        self.store = store
        self.path = str(Path(request.scenario).resolve())  # workers of a cluster may run elsewhere
        self.data = read_toml(request.scenario)

    def job(self, key: RunKey) -> Job:
        overrides = _overrides(self.request, self.base, key)
        resolved = override(self.data, overrides, file=self.request.scenario)
        return Job(key.stem, {"drones": key.drones, "policy": key.policy, "bitrate": key.bitrate, "seed": key.seed},
                   fingerprint(resolved, key.seed), (self.path, key, overrides))

    def run(self, keys: list[RunKey]) -> dict[RunKey, dict]:
        rows = self.store.run([self.job(k) for k in keys])
        return {k: rows[k.stem] for k in keys}


# ----------------------------------------------------------------------------
# Bounds and the search
# ----------------------------------------------------------------------------
def worst_case_duty(scenario) -> float:
    """Worst-case fraction of time a drone's link is on, from the design.

    ``intermittent``: ``max over the fleet's axes of t_max_used / (t_max_used + t_off)``
    (an axis that never needs feedback again counts 0); ``continuous`` and
    ``event-triggered`` (no design bound): 1; ``periodic``: ``on / (on + off)``.
    """
    kind = scenario.policy.kind
    if kind == "intermittent":
        return max((scenario.axes[a].design.duty for a in scenario.fleet.axes), default=0.0)
    if kind == "periodic":
        return scenario.policy.on_time / (scenario.policy.on_time + scenario.policy.off_time)
    return 1.0


def bounds(drones: int, duty: float, design_duty: float, sample_rate: float, latency: float,
           bits_per_sample: float) -> tuple[float, float]:
    """``(necessary, worst_case)`` air bitrates (bit/s) of ``drones`` drones.

    Parameters
    ----------
    duty, design_duty : float
        Measured and worst-case fraction of time a drone's link is on.
    sample_rate : float
        Feedback samples per second while a link is on (Hz).
    latency : float
        One-way latency (s); a tick's airtime is ``1/sample_rate - 2 latency``.
    bits_per_sample : float
        Air bits per delivered telemetry sample (bit), all traffic included.
    """
    scale = drones * sample_rate * bits_per_sample / (1.0 - 2.0 * latency * sample_rate)
    return duty * scale, design_duty * scale


@dataclass(eq=False)
class Search:
    """The bracketing search of one ``(drones, policy)`` pair.

    Stages: ``reference`` (the runs at :data:`REFERENCE_BITRATE`), ``hi`` (find a
    passing bitrate), ``lo`` (find a failing one), ``bisect``, ``done``.
    :meth:`propose` gives the bitrate to run next, :meth:`record` takes its
    verdict (all seeds passed or not).
    """

    drones: int
    policy: str
    tolerance: float
    stage: str = "reference"
    hi: float = math.nan
    lo: float = math.nan
    doublings: int = 0
    halvings: int = 0
    bisections: int = 0
    necessary: float = math.nan
    worst_case: float = math.nan
    passed: dict = field(default_factory=dict)
    """bitrate (bit/s) -> bool: all seeds passed."""
    note: str = ""

    @property
    def done(self) -> bool:
        return self.stage == "done"

    def start(self, necessary: float, worst_case: float, reference_ok: bool) -> None:
        """Leave the reference stage with the bounds (bit/s) and the verdict of the reference runs."""
        self.necessary, self.worst_case = necessary, worst_case
        if not reference_ok:
            self.stage = "done"
            self.note = (f"the reference runs at {REFERENCE_BITRATE:g} bit/s already show deadline "
                         "misses or safety violations: no bitrate makes this fleet safe")
            return
        start = max(worst_case, WIDEN * necessary)
        self.hi = stable_bitrate(start if start > 0 else FLOOR_BPS)
        self.stage = "hi"

    def propose(self) -> float:
        """The next bitrate to run (bit/s)."""
        if self.stage == "reference":
            return REFERENCE_BITRATE
        if self.stage == "hi":
            return self.hi
        if self.stage == "lo":
            return self.lo
        if self.stage == "bisect":
            return stable_bitrate(math.sqrt(self.lo * self.hi))
        raise RuntimeError("the search is done")

    def record(self, bitrate: float, ok: bool) -> None:
        """Take the verdict at ``bitrate`` (bit/s) and move on."""
        self.passed[bitrate] = ok
        if self.stage == "hi":
            self._after_hi(ok)
        elif self.stage == "lo":
            self._after_lo(ok)
        elif self.stage == "bisect":
            self.bisections += 1
            if ok:
                self.hi = bitrate
            else:
                self.lo = bitrate
        if self.stage == "bisect":
            self._check_converged()

    def _after_hi(self, ok: bool) -> None:
        if not ok:
            if self.doublings < MAX_STEPS:
                self.doublings += 1
                self.hi = stable_bitrate(2 * self.hi)
            else:
                self.stage = "done"
                self.note = (f"no bitrate up to {format_bitrate(self.hi)} passed ({MAX_STEPS} doublings of "
                             "the upper end)")
            return
        failing = [b for b, p in self.passed.items() if not p and b < self.hi]
        if failing:  # the last doubling step failed: it brackets already
            self.lo = max(failing)
            self.stage = "bisect"
            return
        lo = self.necessary / WIDEN
        self.lo = stable_bitrate(lo if 0 < lo < self.hi else self.hi / 2)
        self.stage = "lo"

    def _after_lo(self, ok: bool) -> None:
        if not ok:
            self.stage = "bisect"
            return
        self.hi = self.lo
        if self.halvings < MAX_STEPS:
            self.halvings += 1
            self.lo = stable_bitrate(self.lo / 2)
        else:
            self.stage = "done"
            self.note = (f"even {format_bitrate(self.lo)} passed ({MAX_STEPS} halvings of the lower end): "
                         "the true minimum may be lower")

    def _check_converged(self) -> None:
        nxt = stable_bitrate(math.sqrt(self.lo * self.hi))
        if (self.hi / self.lo <= 1 + self.tolerance or nxt in self.passed
                or self.bisections >= MAX_BISECTIONS):
            self.stage = "done"

    @property
    def min_bitrate(self) -> float:
        """Smallest bitrate seen to pass (bit/s); NaN if none did."""
        good = [b for b, p in self.passed.items() if p]
        return min(good) if good else math.nan

    @property
    def lo_bps(self) -> float:
        """Largest bitrate below :attr:`min_bitrate` seen to fail (bit/s); NaN if none."""
        bad = [b for b, p in self.passed.items() if not p and b < self.min_bitrate]
        return max(bad) if bad else math.nan


def _reference_figures(rows: list[dict], scenario) -> dict:
    """What the reference runs ``rows`` (one per seed) of ``scenario`` say.

    ``duty``: mean link duty; ``bits_per_sample``: air bits / delivered telemetry
    samples, pooled over the seeds (bit); ``reference_air_load_bps``: mean air load
    (bit/s); ``worst_case_duty``: from the design; the two bounds (bit/s); ``ok``:
    every reference run passed.
    """
    samples = sum(r["samples"] for r in rows)
    air_bits = sum(r["air_bits"] for r in rows)
    ch = scenario.channel
    fig = {
        "duty": sum(r["link_duty"] for r in rows) / len(rows),
        "bits_per_sample": air_bits / samples if samples else math.nan,
        "reference_air_load_bps": sum(r["air_load_bps"] for r in rows) / len(rows),
        "worst_case_duty": worst_case_duty(scenario),
        "ok": all(r["pass"] for r in rows),
    }
    if samples:
        fig["necessary_bps"], fig["worst_case_bps"] = bounds(
            scenario.fleet.drones, fig["duty"], fig["worst_case_duty"], ch.sample_rate, ch.latency,
            fig["bits_per_sample"])
    else:  # no telemetry at all: the reference air load is all there is
        load = fig["reference_air_load_bps"] / (1 - 2 * ch.latency * ch.sample_rate)
        fig["necessary_bps"] = fig["worst_case_bps"] = load
    return fig


# ----------------------------------------------------------------------------
# The whole sizing
# ----------------------------------------------------------------------------
def _variants(request: SizeRequest, base, parallel: int = 1) -> dict:
    """The reference scenario of every ``(drones, policy)`` pair, each checked before anything
    runs, also for memory with ``parallel`` runs at once."""
    out = {}
    for n in request.drones:
        for policy in request.policies:
            key = RunKey(n, policy, REFERENCE_BITRATE, base.seed)
            try:
                out[n, policy] = load_scenario(request.scenario, _overrides(request, base, key))
                check_memory(out[n, policy], parallel)
            except InputError as exc:
                flag = _FLAGS.get(exc.key) if exc.key != "duration" or request.duration is not None else None
                raise InputError(f"{exc.message} (with {n} drones, policy {policy})",
                                 file=None if flag else exc.file, key=flag or exc.key) from None
    return out


_FLAGS = {"fleet.drones": "--drones", "duration": "--duration"}
"""Scenario keys that a ``size`` flag sets."""


def run_size(request: SizeRequest, out, workers: int | None = None, cluster: str | None = None,
             progress: bool = True, base=None, command=None) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Run every search of ``request`` into ``out``; returns ``(sizing, runs)`` tables.

    ``base`` is the scenario of ``request`` loaded already, if the caller has it;
    ``command`` the command line, for ``metadata.json``. The run store's tally of
    reused and recomputed runs is ``sizing.attrs["tally"]``.
    """
    clock = Clock()
    base = load_scenario(request.scenario) if base is None else base
    local = workers or os.cpu_count() or 1
    at_once = min(local, len(request.drones) * len(request.policies) * request.seeds)  # runs of a round
    variants = _variants(request, base, 1 if cluster is not None else at_once)
    out = check_out_dir(out)
    seeds = [base.seed + i for i in range(request.seeds)]
    searches = [Search(n, p, request.tolerance) for n in request.drones for p in request.policies]
    with RunStore(out / "runs", _execute, workers=local, cluster=cluster) as store, \
            progress_bar(progress, "size") as store.bar:
        figures, history = _lockstep(searches, seeds, _Runs(request, base, store), variants)
    sizing = _sizing_table(searches, figures, request, history)
    runs = _runs_table(history, request)
    sizing.to_csv(out / "sizing.csv", index=False)
    runs.to_csv(out / "sizing_runs.csv", index=False)
    write_report(sizing, request, base, out, store.tally)
    _write_record(request, base, out, clock, command)
    sizing.attrs["tally"] = store.tally
    return sizing, runs


def _write_record(request: SizeRequest, base, out: Path, clock: Clock, command) -> None:
    """``scenario.toml`` (the scenario sized) and ``metadata.json`` with the request in ``out``."""
    write_toml(out / "scenario.toml", resolved_data(base), header=f"The scenario {base.name!r} as sized.")
    study = {"drones": list(request.drones), "policies": list(request.policies), "seeds": request.seeds,
             "tolerance": request.tolerance, "duration": request.duration}
    write_metadata(out, clock, command, base.seed, size=study)


def _lockstep(searches: list[Search], seeds: list[int], store: _Runs, variants: dict) -> tuple[dict, list[dict]]:
    """Advance every search one bitrate per round until all are done.

    Returns the reference figures per ``(drones, policy)`` and every run's row (with
    its ``role``, ``reference`` or ``search``) in the order the rounds ran them.
    """
    figures, history = {}, []
    while not all(s.done for s in searches):
        plan = {s: s.propose() for s in searches if not s.done}
        rows = store.run([RunKey(s.drones, s.policy, b, seed) for s, b in plan.items() for seed in seeds])
        for s, b in plan.items():
            mine = [rows[RunKey(s.drones, s.policy, b, seed)] for seed in seeds]
            history += [{**r, "role": s.stage if s.stage == "reference" else "search"} for r in mine]
            if s.stage == "reference":
                fig = figures[s.drones, s.policy] = _reference_figures(mine, variants[s.drones, s.policy])
                s.start(fig["necessary_bps"], fig["worst_case_bps"], fig["ok"])
            else:
                s.record(b, all(r["pass"] for r in mine))
    return figures, history


def _occupancy_at(rows: list[dict]) -> dict:
    """The occupancy figures of the runs ``rows`` (the seeds at one bitrate): means and
    early wakes averaged over the seeds, p99 and peaks the largest (NaN from records that
    lack them)."""
    out = {}
    for key in OCCUPANCY:
        values = [r.get(key) for r in rows]
        values = [math.nan if v is None else float(v) for v in values] or [math.nan]
        worst = key.endswith(("_p99", "_peak"))
        out[key] = max(values) if worst else sum(values) / len(values)
    return out


def _sizing_table(searches: list[Search], figures: dict, request: SizeRequest, history: list[dict]) -> pd.DataFrame:
    rows = []
    for s in searches:
        f = figures[s.drones, s.policy]
        at_min = [r for r in history if r["drones"] == s.drones and r["policy"] == s.policy
                  and r["bitrate"] == s.min_bitrate]
        rows.append({
            "drones": s.drones, "policy": s.policy, "min_bitrate": s.min_bitrate,
            "found": bool(math.isfinite(s.min_bitrate)), "necessary_bps": s.necessary,
            "worst_case_bps": s.worst_case, "duty": f["duty"], "worst_case_duty": f["worst_case_duty"],
            "bits_per_sample": f["bits_per_sample"], "reference_air_load_bps": f["reference_air_load_bps"],
            "lo_bps": s.lo_bps, "evaluations": len(s.passed), "runs": (1 + len(s.passed)) * request.seeds,
            "seeds": request.seeds, "ratio_to_necessary": s.min_bitrate / s.necessary if s.necessary > 0
            else math.nan, **_occupancy_at(at_min), "note": _note(s),
        })
    table = pd.DataFrame(rows, columns=SIZING_COLUMNS)
    if "continuous" in request.policies:
        cont = table[table.policy == "continuous"].set_index("drones")["min_bitrate"]
        table["ratio_to_continuous"] = table["min_bitrate"] / table["drones"].map(cont)
    return table


def _note(s: Search) -> str:
    """The search's note, and a word when the minimum lies below the necessary bound."""
    notes = [s.note] if s.note else []
    if math.isfinite(s.min_bitrate) and s.min_bitrate < s.necessary:
        notes.append("the minimum is below the necessary average bound: with the deadline slack of lost "
                     "frames the scheduler serves the drones less often than at every tick")
    return "; ".join(notes)


def _runs_table(history: list[dict], request: SizeRequest) -> pd.DataFrame:
    """Every run, sorted by fleet size, policy (in request order), bitrate and seed."""
    order = {p: i for i, p in enumerate(request.policies)}
    table = pd.DataFrame([{c: r.get(c) for c in RUN_COLUMNS} for r in history], columns=RUN_COLUMNS)
    table["_p"] = table["policy"].map(order)
    table = table.sort_values(["drones", "_p", "bitrate", "seed"], kind="stable").drop(columns="_p")
    return table.reset_index(drop=True)


# ----------------------------------------------------------------------------
# Report
# ----------------------------------------------------------------------------
def format_bitrate(bps: float) -> str:
    """``1.93 Mbit/s``, ``340 kbit/s``, ``850 bit/s`` (3 significant digits); ``-`` for NaN."""
    if bps is None or not math.isfinite(bps):
        return "-"
    for scale, prefix in ((1e9, "G"), (1e6, "M"), (1e3, "k")):
        if abs(bps) >= scale:
            return f"{bps / scale:.3g} {prefix}bit/s"
    return f"{bps:.3g} bit/s"


def fleet_sentence(part: pd.DataFrame) -> str:
    """One sentence for one fleet size (rows of the sizing table of that size, in policy order)."""
    n = int(part["drones"].iloc[0])
    said = []
    for i, (_, r) in enumerate(part.iterrows()):
        feedback = " feedback" if i == 0 else ""
        if r["found"]:
            said.append(f"{format_bitrate(r['min_bitrate'])} with {r['policy']}{feedback}")
        else:
            said.append(f"no bitrate found with {r['policy']}{feedback}")
    ratios = [f"{r['policy']}: {100 * r['ratio_to_continuous']:.0f} % of continuous"
              for _, r in part.iterrows()
              if r["policy"] != "continuous" and "ratio_to_continuous" in r
              and math.isfinite(r["ratio_to_continuous"])]
    sentence = f"{n} drone{'s' if n != 1 else ''} need{'s' if n == 1 else ''} " + ", ".join(said)
    return sentence + (f" ({'; '.join(ratios)})" if ratios else "") + "."


def _sentences(sizing: pd.DataFrame) -> list[str]:
    return [fleet_sentence(part) for _, part in sizing.groupby("drones", sort=True)]


def _table_rows(sizing: pd.DataFrame) -> tuple[list[str], list[list]]:
    """Header and rows of the report's table (bitrates with k/M prefixes)."""
    header = ["drones", "policy", "min bitrate", "necessary", "of necessary", "worst case", "duty", "design duty",
              "bits/sample", "drones on mean / p99 / peak", "early wakes", "bitrates run"]
    has_ratio = "ratio_to_continuous" in sizing
    if has_ratio:
        header.append("of continuous")
    rows = []
    for _, r in sizing.iterrows():
        row = [int(r["drones"]), r["policy"], format_bitrate(r["min_bitrate"]) if r["found"] else "not found",
               format_bitrate(r["necessary_bps"]), _times(r["ratio_to_necessary"]),
               format_bitrate(r["worst_case_bps"]), float(r["duty"]), float(r["worst_case_duty"]),
               float(r["bits_per_sample"]), _occupancy_cell(r), _number(r["early_wakes"]), int(r["evaluations"])]
        if has_ratio:
            ratio = r["ratio_to_continuous"]
            row.append(f"{100 * ratio:.0f} %" if math.isfinite(ratio) else "-")
        rows.append(row)
    return header, rows


def _times(ratio: float) -> str:
    """``1.35x``; ``-`` for NaN."""
    return f"{ratio:.3g}x" if math.isfinite(ratio) else "-"


def _number(value: float) -> str:
    return f"{value:.4g}" if math.isfinite(value) else "-"


def _occupancy_cell(r) -> str:
    """Drones on per tick at the minimum bitrate: ``mean / p99 / peak``."""
    if not math.isfinite(r["drones_on_mean"]):
        return "-"
    return f"{r['drones_on_mean']:.3g} / {r['drones_on_p99']:.0f} / {r['drones_on_peak']:.0f}"


def _method_lines(request: SizeRequest) -> list[str]:
    return [
        "## Method", "",
        (f"* **Reference runs** at {REFERENCE_BITRATE:g} bit/s (plenty of capacity, the timing of a "
         "constrained channel) measure the link duty (fraction of time a drone's link is on) and the air bits "
         "per delivered telemetry sample (all traffic: telemetry, commands, heartbeats, radio packet "
         "overhead)."),
        ("* **Necessary** bitrate: `drones x duty x sample_rate x bits_per_sample / (1 - 2 latency "
         "sample_rate)`, the reference traffic squeezed into the airtime of the ticks. It assumes a sample at "
         "every tick of a link-on phase; when the margins allow lost frames, the deadline of a sample is "
         "`1 + lost_frames` periods and a scheduler may serve a drone less often, so the minimum can lie "
         "below it."),
        ("* **Worst case**: the same with the design's worst-case duty, `max over the axes of t_max_used / "
         "(t_max_used + t_off)` (1 for continuous feedback): every drone's link on as long as the design "
         "allows. Both bounds are averages over time; when many links are on at once a tick needs more, "
         "which is why a minimum can lie above both."),
        (f"* **Search** (bracketing, not a grid): the upper end starts at `max(worst case, {WIDEN} x "
         f"necessary)` and doubles while it fails (at most {MAX_STEPS} times), the lower end starts at "
         f"`necessary / {WIDEN}` (or at the last failing upper end) and halves while it passes; then "
         f"geometric bisection until `hi / lo <= 1 + {request.tolerance:g}`. The minimum is the smallest "
         "bitrate seen to pass in every run. The search assumes that feasibility is monotone in the bitrate; "
         "it is not strictly (another bitrate shifts the scheduler's choices, and with them the "
         "times at which the links switch on): `sizing_runs.csv` lists every run."),
        "",
        ("* **Occupancy** at the minimum bitrate (over its runs): drones whose link is on per tick (mean, "
         "the 99th percentile and the peak, largest over the seeds), samples granted per tick likewise, and "
         "the drones the scheduler switched on early (mean per run)."),
        "",
        "Data: `sizing.csv` (this table), `sizing_runs.csv` (every run), `runs/` (one file per run).", "",
    ]


def write_report(sizing: pd.DataFrame, request: SizeRequest, base, out: Path, tally: Tally | None = None) -> None:
    """``report.md`` and ``sizing.png`` next to the tables."""
    from .plots import plot_sizing, save_figure
    from .report import markdown_table

    save_figure(plot_sizing(sizing), out / "sizing.png")
    ch = base.channel
    duration = request.duration if request.duration is not None else base.duration
    seeds = ", ".join(str(base.seed + i) for i in range(request.seeds))
    lines = [
        f"# {base.name}: bandwidth sizing", "",
        (f"The smallest air bitrate at which the scenario `{Path(request.scenario).name}` shows **no deadline "
         f"miss and no safety violation** in every run, for {', '.join(map(str, request.drones))} drones "
         f"under {', '.join(request.policies)} feedback. Every bitrate is run for {duration:g} s with seed(s) "
         f"{seeds}; feedback at {ch.sample_rate:g} Hz, latency {ch.latency:g} s, scheduler "
         f"`{base.scheduler.kind}`, margins for {base.policy.lost_frames} lost frame(s)."), "",
        "## Results", "",
        *[f"* {s}" for s in _sentences(sizing)], "",
        markdown_table(*_table_rows(sizing)), "",
        ("![minimum bitrate against fleet size (solid), with the necessary (dashed) and worst-case (dotted) "
         "bounds](sizing.png)"), "",
    ]
    notes = [f"* {int(r['drones'])} drones, {r['policy']}: {r['note']}" for _, r in sizing.iterrows() if r["note"]]
    if notes:
        lines += ["Notes:", "", *notes, ""]
    if tally is not None:
        lines += [f"Runs: {tally.sentence()}.", ""]
    lines += _method_lines(request)
    (out / "report.md").write_text("\n".join(lines))


def terminal_summary(sizing: pd.DataFrame, out: Path) -> str:
    """One line per fleet size and the outputs."""
    lines = _sentences(sizing)
    lines.append(f"outputs: {out}/ (sizing.csv, sizing_runs.csv, sizing.png, report.md)")
    return "\n".join(lines)


def size_command(args) -> int:
    """The ``size`` command."""
    request = parse_request(args.scenario, args.drones, args.policies, args.seeds, args.tolerance, args.duration)
    if args.workers is not None:
        workers = _parse_number(args.workers, "--workers", int, "an integer >= 1")
    else:
        workers = None
    base = load_scenario(request.scenario)
    out = args.out if args.out is not None else default_out(base.name, "-size")
    sizing, _ = run_size(request, out, workers=workers, cluster=args.cluster, progress=not args.quiet,
                         base=base, command=getattr(args, "command_line", None))
    tally = sizing.attrs["tally"]
    for warning in tally.warnings:
        print(f"fleet-sim: warning: {warning}", file=sys.stderr)
    print(terminal_summary(sizing, out))
    print(tally.sentence())
    return 0
