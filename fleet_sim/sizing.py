"""``fleet-sim size``: the smallest air bitrate that carries a fleet's feedback safely,
or the largest fleet that a bitrate carries, validated on seeds the search never saw.

Two questions, one method:

* ``--drones N1,N2,...``: for every fleet size ``N`` and link policy ``P``, the
  smallest bitrate (bit/s on air) at which the runs pass;
* ``--bitrate B1,B2,...``: for every bitrate ``B`` and policy ``P``, the largest
  fleet (drones) whose runs pass.

A set of runs **passes** when no run has a safety violation and, by default, no run
has a deadline miss; with a target (``--target-misses``, misses per drone-hour) when
its deadline misses per drone-hour (all its runs pooled) are at most the target.

1. **Reference runs** at ``channel.bitrate = 1e12`` bit/s (plenty of capacity, but
   the timing and design of any constrained channel: a command acts at the next
   sample tick) give the measured link duty (mean ``link_duty``), the air bits per
   delivered telemetry sample (all traffic, radio packet overhead included) and the
   reference air load (bit/s): per ``(N, P)`` for ``--drones``, per policy at the
   scenario's own fleet size for ``--bitrate``.
2. **Bounds**: the *necessary average*
   ``N * duty * sample_rate * bits_per_sample / (1 - 2 latency sample_rate)`` bit/s
   (the measured traffic squeezed into the airtime of a tick) and the *worst case
   from the design*, the same with the design's worst-case duty
   ``max over the fleet's axes of t_max_used / (t_max_used + t_off)`` (an axis that
   never needs feedback again counts 0; 1 for continuous and event-triggered
   feedback, ``on / (on + off)`` for periodic). Turned around for ``--bitrate``: the
   fleet whose necessary average is ``B`` (more drones cannot fit on average) and
   the fleet that fits at the worst-case duty. Both are averages: bursts of links
   on at once can need more, and with ``lost_frames`` slack in the deadlines a
   scheduler may serve a drone less often than every tick and need less.
3. **Search** on the *search seeds* ``seed + 0 ... seeds - 1`` (bracketing, not a
   grid). Bitrates (:class:`Search`): ``hi`` starts at ``max(worst case, 1.25 x
   necessary)`` and doubles while it fails (at most 8 times, else "not found"); ``lo``
   starts at ``necessary / 1.25`` and halves while it passes (at most 8 times); then
   ``b = sqrt(lo hi)`` bisects until ``hi / lo <= 1 + tolerance``; when ``hi`` had to
   double, its last failing value serves as ``lo``. The answer is the smallest
   bitrate seen to pass. Fleet sizes (:class:`FleetSearch`, integers): ``lo`` starts
   at ``min(worst-case fleet, necessary fleet / 1.25)`` (at least 1) and halves while
   it fails; when even 1 drone fails, no fleet fits (answer 0); ``hi`` starts at
   ``1.25 x`` the necessary fleet and doubles while it passes (at most 8 times); then
   integer bisection until ``hi = lo + 1``. The answer is the largest fleet seen to
   pass. Feasibility is not strictly monotone (another bitrate or fleet shifts the
   scheduler's decisions); the search assumes it is, and ``sizing_runs.csv`` lists
   every run.
4. **Held-out validation** (``--holdout M``, default :data:`DEFAULT_HOLDOUT`): the
   answer is run on ``M`` *held-out seeds*, the next ``M`` seeds after the search
   seeds, which the search never saw. If they pass, the answer is confirmed. If not,
   the held-out block joins the search seeds, the search goes on from the answer
   (which now fails: a bitrate search brackets upwards from ``1.25 x`` the answer, a
   fleet search downwards from ``answer / 1.25``), and its new answer is run on the
   next ``M`` fresh seeds; at most :data:`MAX_ROUNDS` blocks, else the answer is
   reported as not confirmed. A confirmed answer has passed ``M`` seeds it was not
   chosen on, which bounds the share of runs that fail at it (``holdout_fail_share_hi``,
   :func:`fail_share_bound`: 9.5 % for 30 runs at 95 %). The held-out block's deadline
   misses per drone-hour are reported with a two-sided 95 % interval (Garwood's exact
   Poisson interval, widened by the over-dispersion of the misses across the runs when
   it exceeds 1).

The searches of all pairs advance in lockstep: each round every unfinished search
proposes one point (a bitrate or a fleet size) and the runs of all pairs and seeds of
the round are submitted together, to local processes or a Dask scheduler. A proposal
depends only on finished results, and a run only on its scenario, fleet size,
bitrate and seed, so the outcome is the same on any number of workers.

Every finished run is written at once to ``DIR/runs/`` (the run store of
:mod:`fleet_sim.store`), named by fleet size, policy, bitrate (6 significant digits,
the value actually simulated) and seed; a restarted ``size`` reuses the runs whose
scenario (after the overrides), seed and fleet-sim version are unchanged, and
computes the others again.
"""

from __future__ import annotations

import math
import os
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import pandas as pd

from .errors import InputError
from .files import check_out_dir, default_out
from .memory import check_memory
from .provenance import Clock, resolved_data, write_metadata, write_toml
from .store import Job, RunStore, fingerprint, progress_bar
from .scenario import POLICIES, Source, load_scenario, override, source_of

__all__ = [
    "DEFAULT_HOLDOUT",
    "FleetSearch",
    "RunKey",
    "Search",
    "SizeRequest",
    "Study",
    "bounds",
    "format_bitrate",
    "fail_share_bound",
    "miss_rate",
    "parse_request",
    "run_size",
    "size_command",
    "stable_bitrate",
    "verdict",
    "worst_case_duty",
]

DEFAULT_POLICIES = ("intermittent", "continuous")
BASELINES = (("continuous", "ratio_to_continuous"), ("continuous-linear", "ratio_to_continuous_linear"))
"""The continuous baselines and the column of each policy's answer relative to theirs."""
DEFAULT_HOLDOUT = 30
"""Held-out seeds that must pass the answer (``--holdout``): 30 runs that all pass put the
share of runs with a deadline miss or a violation at that bitrate below 9.5 % (one-sided
95 %, :func:`fail_share_bound`); 10 would only put it below 26 %."""
MAX_ROUNDS = 4
"""Most held-out blocks per answer."""
CONFIDENCE = 0.95
"""Level of the interval on the held-out miss rate."""
REFERENCE_BITRATE = 1e12
"""bit/s: a constrained channel with plenty of capacity (the reference runs)."""
WIDEN = 1.25
"""Factor between the bounds and the first bracket ends."""
MAX_STEPS = 8
"""Most doublings of ``hi`` and halvings of ``lo``."""
MAX_BISECTIONS = 60
MAX_SIZES = 1000
"""Most fleet sizes or bitrates of one sizing."""
MAX_SEEDS = 10_000
"""Most seeds per bitrate, and most held-out seeds."""
MAX_FLEET = 2 ** 31
"""Largest fleet a fleet search starts from (the scenario's limit)."""
FLOOR_BPS = 1000.0
"""bit/s: start of the bracket when the reference runs carry no traffic at all."""
HOLDOUT_COLUMNS = ["holdout", "holdout_seeds", "holdout_rounds", "holdout_passed",
                   "holdout_misses", "holdout_violations", "holdout_drone_hours", "holdout_miss_rate",
                   "holdout_rate_lo", "holdout_rate_hi", "holdout_fail_share_hi", "confirmed", "seed_band_lo",
                   "seed_band_hi"]
OCCUPANCY = ["drones_on_mean", "drones_on_p99", "drones_on_peak", "samples_granted_mean", "samples_granted_p99",
             "samples_granted_peak", "early_wakes"]
"""Per-tick occupancy figures of a run (``summary.json``), in ``sizing_runs.csv`` and, over the
runs of the answer, in ``sizing.csv``."""
SIZING_COLUMNS = ["drones", "policy", "min_bitrate", "found", "necessary_bps", "worst_case_bps", "duty",
                  "worst_case_duty", "bits_per_sample", "command_frames_per_sample", "reference_air_load_bps", "lo_bps",
                  "evaluations", "runs", "seeds", "ratio_to_necessary", *OCCUPANCY, *HOLDOUT_COLUMNS, "note"]
FLEET_COLUMNS = ["bitrate", "policy", "max_drones", "found", "necessary_drones", "worst_case_drones", "duty",
                 "worst_case_duty", "bits_per_sample", "command_frames_per_sample", "reference_drones", "hi_drones",
                 "evaluations", "runs", "seeds", *OCCUPANCY, *HOLDOUT_COLUMNS, "note"]
RUN_COLUMNS = ["drones", "policy", "bitrate", "seed", "role", "deadline_misses", "safety_violations",
               "link_duty", "air_load_bps", "samples", "loss_bursts_beyond_slack", *OCCUPANCY, "pass",
               "runs_at_point", "passed_at_point"]


# ----------------------------------------------------------------------------
# The request and its checks
# ----------------------------------------------------------------------------
@dataclass(frozen=True)
class SizeRequest:
    """A checked ``size`` request: fleet sizes (``drones``) or bitrates (``bitrates``), not both.

    Attributes
    ----------
    scenario : str or Source
        Scenario file (TOML), or the scenario as data (:class:`fleet_sim.scenario.Source`).
    drones : tuple of int
        Fleet sizes, ascending: find the smallest bitrate of each (empty with ``bitrates``).
    policies : tuple of str
        Link policies (from :data:`~fleet_sim.scenario.POLICIES`).
    seeds : int
        Search seeds: ``scenario.seed + 0, 1, ..., seeds - 1``.
    tolerance : float
        A bitrate search stops when ``hi / lo <= 1 + tolerance``.
    duration : float or None
        Overrides the scenario's duration (s).
    bitrates : tuple of float
        Air bitrates (bit/s), ascending: find the largest fleet of each (empty with ``drones``).
    holdout : int
        Held-out seeds per validation block (0: no validation).
    target : float or None
        Deadline misses per drone-hour that a set of runs may have; ``None``: none at all.
    """

    scenario: str | Source
    drones: tuple[int, ...] = ()
    policies: tuple[str, ...] = DEFAULT_POLICIES
    seeds: int = 3
    tolerance: float = 0.02
    duration: float | None = None
    bitrates: tuple[float, ...] = ()
    holdout: int = DEFAULT_HOLDOUT
    target: float | None = None

    @property
    def inverse(self) -> bool:
        """True for the largest fleet of each bitrate."""
        return bool(self.bitrates)


def _parse_list(text, key: str, kind, what: str) -> tuple:
    parts = [p.strip() for p in (str(text).split(",") if isinstance(text, str) else map(str, text))]
    try:
        values = [kind(p) for p in parts]
    except ValueError:
        values = []
    if not values or any(not math.isfinite(v) or v <= 0 for v in values):
        raise InputError(f"must be a comma-separated list of {what}; got {text!r}", key=key)
    if len(set(values)) != len(values):
        raise InputError(f"lists a value twice: {text!r}", key=key)
    if len(values) > MAX_SIZES:
        raise InputError(f"lists {len(values)} values, more than a sizing may search ({MAX_SIZES})", key=key)
    return tuple(sorted(values))


def _parse_drones(text) -> tuple[int, ...]:
    return _parse_list(text, "--drones", int, "positive integers (fleet sizes), e.g. 10,50,100")


_PREFIX = {"": 1.0, "k": 1e3, "M": 1e6, "G": 1e9}


def _bitrate(text: str) -> float:
    """``250000``, ``2.5e5``, ``250k``, ``2M`` (bit/s)."""
    m = re.fullmatch(r"\s*([0-9.eE+-]+)\s*([kMG]?)\s*", text)
    if m is None:
        raise ValueError(text)
    return stable_bitrate(float(m.group(1)) * _PREFIX[m.group(2)])


def _parse_bitrates(text) -> tuple[float, ...]:
    return _parse_list(text, "--bitrate", _bitrate, "positive air bitrates (bit/s), e.g. 250000 or 250k,1M")


def _parse_policies(text: str) -> tuple[str, ...]:
    names = [p.strip() for p in str(text).split(",")]
    for name in names:
        if name not in POLICIES:
            raise InputError(f"unknown policy {name!r}; choose from {', '.join(POLICIES)}", key="--policies")
    if len(set(names)) != len(names):
        raise InputError(f"lists a policy twice: {text!r}", key="--policies")
    return tuple(names)


def _parse_number(text, key: str, kind, what: str, maximum: float = math.inf, minimum: float = 0.0,
                  strict: bool = True):
    try:
        value = kind(text)
    except (TypeError, ValueError, OverflowError):
        raise InputError(f"must be {what}, got {text!r}", key=key) from None
    if not math.isfinite(value) or value < minimum or (strict and value <= minimum) or value > maximum:
        raise InputError(f"must be {what}, got {text!r}", key=key)
    return value


def _parse_target(text) -> float:
    """``--target-misses``: ``1``, ``0.5/drone-hour`` (deadline misses per drone-hour)."""
    raw = str(text).strip()
    number = re.sub(r"\s*/\s*drone-hours?$", "", raw)
    return _parse_number(number, "--target-misses", float,
                         "deadline misses per drone-hour, a number >= 0 such as 1 or 1/drone-hour", strict=False)


def parse_request(scenario, drones=None, policies=None, seeds=3, tolerance=0.02, duration=None, *,
                  bitrates=None, holdout=None, target=None) -> SizeRequest:
    """Check the command-line values (strings or numbers); an :class:`InputError` names the flag.

    ``scenario``: a scenario file, or a :class:`~fleet_sim.scenario.Source`. Exactly one of
    ``drones`` (fleet sizes) and ``bitrates`` (bit/s) is given; ``holdout`` None is
    :data:`DEFAULT_HOLDOUT`.
    """
    if drones is not None and bitrates is not None:
        raise InputError("give fleet sizes (--drones) or bitrates (--bitrate), not both", key="--bitrate")
    if drones is None and bitrates is None:
        raise InputError("is required, or --bitrate: the fleet sizes to find a bitrate for, or the bitrates "
                         "to find a fleet for", key="--drones")
    return SizeRequest(
        scenario=scenario if isinstance(scenario, Source) else str(scenario),
        drones=() if drones is None else _parse_drones(drones),
        policies=DEFAULT_POLICIES if policies is None else
        _parse_policies(policies if isinstance(policies, str) else ",".join(policies)),
        seeds=_parse_number(seeds, "--seeds", int, f"an integer from 1 to {MAX_SEEDS}", MAX_SEEDS),
        tolerance=_parse_number(tolerance, "--tolerance", float, "a number > 0 (relative width of the bracket)"),
        duration=None if duration is None else _parse_number(duration, "--duration", float, "a duration > 0 (s)"),
        bitrates=() if bitrates is None else _parse_bitrates(bitrates),
        holdout=DEFAULT_HOLDOUT if holdout is None else
        _parse_number(holdout, "--holdout", int, f"an integer from 0 to {MAX_SEEDS} (held-out seeds)", MAX_SEEDS,
                      strict=False),
        target=None if target is None else _parse_target(target),
    )


# ----------------------------------------------------------------------------
# Runs: keys, verdicts, overrides, identity, execution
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


def run_passed(row: dict) -> bool:
    """One run: no deadline miss and no safety violation."""
    return row["deadline_misses"] == 0 and row["safety_violations"] == 0


def drone_hours(rows: list[dict]) -> float:
    """Drone-hours simulated by ``rows`` (each ``drones x duration_s / 3600``)."""
    return sum(r["drones"] * r["duration_s"] for r in rows) / 3600.0


def verdict(rows: list[dict], target: float | None = None) -> bool:
    """Do the runs ``rows`` pass? No safety violation, and no deadline miss (``target``
    ``None``) or at most ``target`` misses per drone-hour over all of them pooled."""
    if target is None:
        return all(run_passed(r) for r in rows)
    return all(r["safety_violations"] == 0 for r in rows) and miss_rate(rows)[0] <= target


def miss_rate(rows: list[dict], level: float = CONFIDENCE) -> tuple[float, float, float]:
    """Deadline misses per drone-hour of the runs ``rows`` and its two-sided ``level`` interval.

    Garwood's exact Poisson interval on the pooled count ``M`` over the exposure ``T``
    (drone-hours), ``[chi2(a/2; 2M) / 2T, chi2(1 - a/2; 2M + 2) / 2T]``; when the runs'
    counts scatter more than a Poisson count would (dispersion ``phi``, Pearson's
    statistic over ``runs - 1``, above 1) it is computed for ``M / phi`` events over
    ``T / phi`` (quasi-Poisson), which widens it.

    Returns
    -------
    rate, lo, hi : float
        Misses per drone-hour (NaN without exposure).
    """
    from scipy.stats import chi2

    m = np.array([r["deadline_misses"] for r in rows], dtype=float)
    t = np.array([r["drones"] * r["duration_s"] / 3600.0 for r in rows])
    M, T = float(m.sum()), float(t.sum())
    if T <= 0:
        return math.nan, math.nan, math.nan
    rate = M / T
    phi = 1.0
    if len(rows) >= 2 and M > 0:
        expected = rate * t
        phi = max(1.0, float(((m - expected) ** 2 / expected).sum()) / (len(rows) - 1))
    a = 1.0 - level
    lo = float(chi2.ppf(a / 2, 2 * M / phi)) / (2 * T / phi) if M > 0 else 0.0
    hi = float(chi2.ppf(1 - a / 2, 2 * M / phi + 2)) / (2 * T / phi)
    return rate, lo, hi


def _overrides(request: SizeRequest, base, key: RunKey) -> dict:
    """Dotted scenario overrides of the run ``key`` (the scenario's loss model and the rest as they are)."""
    from .compare import policy_overrides

    out = {"fleet.drones": key.drones, "channel.bitrate": key.bitrate, "seed": key.seed,
           **policy_overrides(base, key.policy)}
    if request.duration is not None:
        out["duration"] = request.duration
    return out


def _execute(source: Source, key: RunKey, overrides: dict) -> dict:
    """Simulate one run (``source`` with the run's ``overrides``); the few summary figures
    the sizing needs."""
    from .metrics import summary
    from .runner import simulate

    scenario = source.load(overrides)
    s = summary(simulate(scenario, seed=key.seed))
    row = {
        "drones": key.drones, "policy": key.policy, "bitrate": key.bitrate,
        "seed": key.seed, "deadline_misses": s["deadline_misses"], "safety_violations": s["safety_violations"],
        "link_duty": s["link_duty"], "air_load_bps": s["air_load_bps"], "air_bits": 8.0 * s["air_bytes"],
        "samples": int(s["messages_by_type"].get("LOCAL_POSITION_NED", 0)), "duration_s": s["duration_s"],
        "loss_bursts_beyond_slack": s["loss_bursts"]["longer_than_slack"], **{k: s[k] for k in OCCUPANCY},
        "commands": int(s["messages_by_type"].get("SET_POSITION_TARGET_LOCAL_NED", 0)),
    }
    row["pass"] = run_passed(row)
    return row


class _Runs:
    """The runs of a sizing: its :class:`~fleet_sim.store.RunStore` under ``DIR/runs/``,
    by :class:`RunKey`. ``run(keys)`` returns the rows of ``keys``, reading finished
    runs from the store and simulating the others together; :meth:`variant` is the
    checked scenario of a fleet size and policy."""

    def __init__(self, request: SizeRequest, base, store: RunStore | None, parallel: int = 1):
        self.request = request
        self.base = base
        self.store = store
        self.parallel = parallel
        self.source = source_of(request.scenario)  # the data: workers of a cluster may run elsewhere
        self._variants: dict = {}
        self._rows: dict = {}  # the rows had so far, by RunKey

    def variant(self, drones: int, policy: str):
        """The reference scenario of ``drones`` and ``policy``, checked (also for memory with
        :attr:`parallel` runs at once); an :class:`InputError` names the flag or the key."""
        found = self._variants.get((drones, policy))
        if found is None:
            key = RunKey(drones, policy, REFERENCE_BITRATE, self.base.seed)
            request = self.request
            try:
                found = self.source.load(_overrides(request, self.base, key))
                check_memory(found, self.parallel)
            except InputError as exc:
                flag = _FLAGS.get(exc.key) if exc.key != "duration" or request.duration is not None else None
                raise InputError(f"{exc.message} (with {drones} drones, policy {policy})",
                                 file=None if flag else exc.file, key=flag or exc.key) from None
            self._variants[drones, policy] = found
        return found

    def job(self, key: RunKey) -> Job:
        overrides = _overrides(self.request, self.base, key)
        resolved = override(self.source.data, overrides, file=self.source.file)
        return Job(key.stem, {"drones": key.drones, "policy": key.policy, "bitrate": key.bitrate, "seed": key.seed},
                   fingerprint(resolved, key.seed), (self.source, key, overrides))

    def run(self, keys: list[RunKey]) -> dict[RunKey, dict]:
        """The rows of ``keys``: those had in this sizing already, then the store's."""
        todo = list(dict.fromkeys(k for k in keys if k not in self._rows))
        rows = self.store.run([self.job(k) for k in todo])
        self._rows.update({k: rows[k.stem] for k in todo})
        return {k: self._rows[k] for k in keys}


_FLAGS = {"fleet.drones": "--drones", "duration": "--duration"}
"""Scenario keys that a ``size`` flag sets."""


# ----------------------------------------------------------------------------
# Bounds and the searches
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


def bounds(drones: float, duty: float, design_duty: float, sample_rate: float, latency: float,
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


@dataclass(eq=False, kw_only=True)
class _Bracket:
    """What the two searches share: the stage, the bracket's steps, the bounds, and the
    verdict of every point run (``passed``: of the current search seeds)."""

    stage: str = "reference"
    doublings: int = 0
    halvings: int = 0
    necessary: float = math.nan
    worst_case: float = math.nan
    passed: dict = field(default_factory=dict)
    evaluated: set = field(default_factory=set)
    """Every point the search ran."""
    note: str = ""

    @property
    def done(self) -> bool:
        return self.stage == "done"

    def _reopen(self, point) -> None:
        """Held-out seeds failed ``point`` and joined the search seeds: the verdicts of
        passing points are void (the new seeds were not run there), the failing ones stand."""
        self.passed = {b: ok for b, ok in self.passed.items() if not ok}
        self.passed[point] = False
        self.doublings = self.halvings = 0
        self.note = ""


@dataclass(eq=False)
class Search(_Bracket):
    """The bracketing search of the smallest passing bitrate of one ``(drones, policy)`` pair.

    Stages: ``reference`` (the runs at :data:`REFERENCE_BITRATE`), ``hi`` (find a
    passing bitrate), ``lo`` (find a failing one), ``bisect``, ``done``.
    :meth:`propose` gives the bitrate to run next, :meth:`record` takes its
    verdict (the runs of all search seeds passed or not), :meth:`reopen` goes on
    above an answer that held-out seeds failed.
    """

    drones: int
    policy: str
    tolerance: float
    hi: float = math.nan
    lo: float = math.nan
    bisections: int = 0

    def key(self, bitrate: float, seed: int) -> RunKey:
        return RunKey(self.drones, self.policy, bitrate, seed)

    def start(self, necessary: float, worst_case: float, reference_ok: bool) -> None:
        """Leave the reference stage with the bounds (bit/s) and the verdict of the reference runs."""
        self.necessary, self.worst_case = necessary, worst_case
        if not reference_ok:
            self.stage = "done"
            self.note = (f"the reference runs at {REFERENCE_BITRATE:g} bit/s already fail (deadline "
                         "misses or safety violations): no bitrate makes this fleet pass")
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
        self.evaluated.add(bitrate)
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

    def reopen(self, bitrate: float) -> None:
        """Held-out seeds failed ``bitrate``: search again upwards, ``hi`` from ``1.25 x bitrate``."""
        self._reopen(bitrate)
        self.hi = stable_bitrate(WIDEN * bitrate)
        self.bisections = 0
        self.stage = "hi"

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
        if failing:  # a failing bitrate below: it brackets already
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

    answer = min_bitrate

    @property
    def found(self) -> bool:
        return math.isfinite(self.min_bitrate)

    @property
    def lo_bps(self) -> float:
        """Largest bitrate below :attr:`min_bitrate` seen to fail (bit/s); NaN if none."""
        bad = [b for b, p in self.passed.items() if not p and b < self.min_bitrate]
        return max(bad) if bad else math.nan


@dataclass(eq=False)
class FleetSearch(_Bracket):
    """The bracketing search of the largest passing fleet (drones, an integer) of one
    ``(bitrate, policy)`` pair; the stages and methods of :class:`Search`, turned
    around: ``lo`` (find a passing fleet, halving), ``hi`` (find a failing one,
    doubling), ``bisect`` (on integers), ``done``. :attr:`necessary` is the fleet whose
    necessary average is :attr:`bitrate`, :attr:`worst_case` the fleet it carries at the
    design's worst-case duty (drones, not rounded)."""

    bitrate: float
    policy: str
    lo: int = 0
    hi: int = 0

    def key(self, drones: int, seed: int) -> RunKey:
        return RunKey(drones, self.policy, self.bitrate, seed)

    def start(self, necessary: float, worst_case: float, reference_ok: bool) -> None:
        """Leave the reference stage with the bound fleets (drones) and the verdict of the reference runs."""
        self.necessary, self.worst_case = necessary, worst_case
        if not reference_ok:
            self.stage = "done"
            self.note = (f"the reference runs at {REFERENCE_BITRATE:g} bit/s already fail (deadline misses "
                         "or safety violations): no fleet passes at any bitrate")
            return
        start = min(worst_case, necessary / WIDEN, MAX_FLEET)  # inf without traffic
        self.lo = max(1, math.floor(start))
        self.stage = "lo"

    def propose(self) -> int:
        """The next fleet size to run (drones)."""
        if self.stage == "lo":
            return self.lo
        if self.stage == "hi":
            return self.hi
        if self.stage == "bisect":
            return (self.lo + self.hi) // 2
        raise RuntimeError("the search is done" if self.done else "the reference runs come first")

    def record(self, drones: int, ok: bool) -> None:
        """Take the verdict for ``drones`` and move on."""
        self.passed[drones] = ok
        self.evaluated.add(drones)
        if self.stage == "lo":
            self._after_lo(ok)
        elif self.stage == "hi":
            self._after_hi(ok)
        elif self.stage == "bisect":
            if ok:
                self.lo = drones
            else:
                self.hi = drones
        if self.stage == "bisect" and self.hi - self.lo <= 1:
            self.stage = "done"

    def too_big(self, drones: int) -> None:
        """``drones`` cannot be run (memory): it counts as failing, and the note says why."""
        self.note = f"fleets of {drones} drones or more were not run: they need more memory than is available"
        self.record(drones, False)

    def reopen(self, drones: int) -> None:
        """Held-out seeds failed ``drones``: search again downwards, ``lo`` from ``drones / 1.25``."""
        self._reopen(drones)
        self.hi = drones
        self.lo = max(1, min(drones - 1, math.floor(drones / WIDEN)))
        self.stage = "lo" if drones > 1 else "done"
        if drones <= 1:
            self._none_fit()

    def _after_lo(self, ok: bool) -> None:
        if ok:
            failing = [n for n, p in self.passed.items() if not p and n > self.lo]
            if failing:  # a failing fleet above: it brackets already
                self.hi = min(failing)
                self.stage = "bisect"
            else:
                self.hi = max(self.lo + 1, math.ceil(min(WIDEN * self.necessary, MAX_FLEET)))
                self.stage = "hi"
            return
        if self.lo == 1:
            self._none_fit()
            return
        self.hi = self.lo
        self.halvings += 1
        self.lo = max(1, self.lo // 2)

    def _none_fit(self) -> None:
        self.stage = "done"
        self.note = (f"even 1 drone does not pass at {format_bitrate(self.bitrate)}: the bitrate carries no "
                     "fleet of this scenario")

    def _after_hi(self, ok: bool) -> None:
        if not ok:
            self.stage = "bisect"
            return
        self.lo = self.hi
        if self.doublings < MAX_STEPS:
            self.doublings += 1
            self.hi = 2 * self.hi
        else:
            self.stage = "done"
            self.note = f"even {self.lo} drones passed ({MAX_STEPS} doublings of the upper end): the largest " \
                        "fleet may be larger"

    @property
    def max_drones(self) -> int:
        """Largest fleet seen to pass (drones); 0 if none did."""
        good = [n for n, p in self.passed.items() if p]
        return max(good) if good else 0

    answer = max_drones

    @property
    def found(self) -> bool:
        return self.max_drones > 0

    @property
    def hi_drones(self) -> float:
        """Smallest fleet above :attr:`max_drones` seen to fail; NaN if none."""
        bad = [n for n, p in self.passed.items() if not p and n > self.max_drones]
        return min(bad) if bad else math.nan


@dataclass(eq=False)
class Study:
    """One pair's search and its held-out validation (see the module docstring, step 4).

    Parameters
    ----------
    search : Search or FleetSearch
    seeds : list of int
        The search seeds; held-out blocks that fail join them.
    holdout : int
        Held-out seeds per block (0: no validation).
    first_holdout : int
        First seed of the first held-out block; block ``j`` is the ``holdout`` seeds from
        ``first_holdout + j holdout``.
    target : float or None
        Misses per drone-hour allowed (:func:`verdict`).
    """

    search: Search | FleetSearch
    seeds: list
    holdout: int
    first_holdout: int
    target: float | None = None
    stage: str = "search"
    block: list = field(default_factory=list)
    rounds: int = 0
    validation: list = field(default_factory=list)
    """The rows of the last held-out block run."""
    confirmed: bool | None = None

    @property
    def done(self) -> bool:
        return self.stage == "done"

    @property
    def role(self) -> str:
        return "holdout" if self.stage == "validate" else "search"

    def plan(self) -> tuple[float, list[RunKey]]:
        """The point (bitrate or fleet size) to run next and its runs."""
        if self.stage == "validate":
            point, seeds = self.search.answer, self.block
        else:
            point, seeds = self.search.propose(), self.seeds
        return point, [self.search.key(point, s) for s in seeds]

    def take(self, point, rows: list[dict]) -> None:
        """The rows of the runs of :meth:`plan`."""
        if self.stage == "search":
            self.search.record(point, verdict(rows, self.target))
            if self.search.done:
                self._validate()
            return
        self.validation = rows
        if verdict(rows, self.target):
            self.confirmed, self.stage = True, "done"
        elif self.rounds >= MAX_ROUNDS:
            self.confirmed, self.stage = False, "done"
        else:  # the block joins the search seeds, and the search goes on from the answer
            self.seeds = self.seeds + self.block
            self.search.reopen(point)
            self.stage = "search"
            if self.search.done:
                self.confirmed = False
                self.stage = "done"

    def too_big(self) -> None:
        """The fleet size proposed cannot be run (memory): it counts as failing."""
        self.search.too_big(self.search.propose())
        if self.search.done:
            self._validate()

    def _validate(self) -> None:
        if not self.search.found or self.holdout == 0:
            self.stage = "done"
            return
        start = self.first_holdout + self.rounds * self.holdout
        self.block = list(range(start, start + self.holdout))
        self.rounds += 1
        self.stage = "validate"

    def holdout_figures(self) -> dict:
        """The columns of the held-out validation (NaN and empty where none ran)."""
        rows = self.validation
        rate, lo, hi = miss_rate(rows) if rows else (math.nan,) * 3
        passed = sum(run_passed(r) for r in rows)
        seeds = sorted(r["seed"] for r in rows)
        return {
            "holdout": self.holdout,
            "holdout_seeds": f"{seeds[0]}-{seeds[-1]}" if seeds else "", "holdout_rounds": self.rounds,
            "holdout_passed": passed if rows else math.nan,
            "holdout_misses": sum(r["deadline_misses"] for r in rows) if rows else math.nan,
            "holdout_violations": sum(r["safety_violations"] for r in rows) if rows else math.nan,
            "holdout_drone_hours": drone_hours(rows) if rows else math.nan,
            "holdout_miss_rate": rate, "holdout_rate_lo": lo, "holdout_rate_hi": hi,
            "holdout_fail_share_hi": fail_share_bound(len(rows) - passed, len(rows)),
            "confirmed": bool(self.confirmed),
        }


def fail_share_bound(failed: int, runs: int, confidence: float = CONFIDENCE) -> float:
    """Upper ``confidence`` bound (one-sided, Clopper-Pearson) on the share of runs that
    fail, from ``failed`` of ``runs`` runs: with none failed ``1 - (1 - confidence)^(1/runs)``
    (0.095 for 30 runs at 95 %)."""
    if runs <= 0:
        return math.nan
    if failed >= runs:
        return 1.0
    from scipy.stats import beta

    return float(beta.ppf(confidence, failed + 1, runs - failed))


def _reference_figures(rows: list[dict], scenario, target: float | None = None) -> dict:
    """What the reference runs ``rows`` (one per seed) of ``scenario`` say.

    ``duty``: mean link duty; ``bits_per_sample``: air bits / delivered telemetry
    samples, pooled over the seeds (bit); ``reference_air_load_bps``: mean air load
    (bit/s); ``worst_case_duty``: from the design; the two bounds (bit/s) of the
    scenario's fleet; ``ok``: the reference runs pass (:func:`verdict`).
    """
    samples = sum(r["samples"] for r in rows)
    air_bits = sum(r["air_bits"] for r in rows)
    ch = scenario.channel
    fig = {
        "duty": sum(r["link_duty"] for r in rows) / len(rows),
        "bits_per_sample": air_bits / samples if samples else math.nan,
        "command_frames_per_sample": sum(r.get("commands", math.nan) for r in rows) / samples if samples else math.nan,
        "reference_air_load_bps": sum(r["air_load_bps"] for r in rows) / len(rows),
        "worst_case_duty": worst_case_duty(scenario),
        "ok": verdict(rows, target),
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
def _studies(request: SizeRequest, base) -> list[Study]:
    seeds = [base.seed + i for i in range(request.seeds)]
    first = base.seed + request.seeds
    if request.inverse:
        searches = [FleetSearch(b, p) for b in request.bitrates for p in request.policies]
    else:
        searches = [Search(n, p, request.tolerance) for n in request.drones for p in request.policies]
    return [Study(s, list(seeds), request.holdout, first, request.target) for s in searches]


def _references(studies: list[Study], runs: _Runs, request: SizeRequest, base) -> tuple[dict, list[dict]]:
    """Run the reference runs and start every search with its bounds; returns the reference
    figures (by ``(drones, policy)``) and the reference rows."""
    seeds = studies[0].seeds if studies else []
    pairs = sorted({(base.fleet.drones if request.inverse else s.search.drones, s.search.policy)
                    for s in studies}, key=lambda p: (p[0], request.policies.index(p[1])))
    keys = {pair: [RunKey(*pair, REFERENCE_BITRATE, seed) for seed in seeds] for pair in pairs}
    rows = runs.run([k for ks in keys.values() for k in ks])
    figures, history = {}, []
    for pair, ks in keys.items():
        mine = [rows[k] for k in ks]
        history += [{**r, "role": "reference"} for r in mine]
        figures[pair] = _reference_figures(mine, runs.variant(*pair), request.target)
    for study in studies:
        s = study.search
        if request.inverse:
            f = figures[base.fleet.drones, s.policy]
            per_drone = f["necessary_bps"] / base.fleet.drones, f["worst_case_bps"] / base.fleet.drones
            fleets = [s.bitrate / b if b > 0 else math.inf for b in per_drone]
            s.start(fleets[0], fleets[1], f["ok"])
        else:
            f = figures[s.drones, s.policy]
            s.start(f["necessary_bps"], f["worst_case_bps"], f["ok"])
        study.stage = "search" if not s.done else "done"
    return figures, history


def _lockstep(studies: list[Study], run: Callable[[list[RunKey]], dict], fits=None) -> list[dict]:
    """Advance every study one point per round until all are done.

    ``run(keys)`` returns the rows of the runs ``keys``; ``fits(key)`` (optional) says
    whether a fleet size can be run at all (memory). Returns every run's row (with its
    ``role``, ``search`` or ``holdout``) in the order the rounds ran them.
    """
    history = []
    while not all(s.done for s in studies):
        plan = {}
        for s in studies:
            while fits is not None and s.stage == "search" and not fits(s.plan()[1][0]):
                s.too_big()
            if not s.done:
                plan[s] = (s.role, *s.plan())
        rows = run([k for _, _, keys in plan.values() for k in keys])
        for s, (role, point, keys) in plan.items():
            mine = [rows[k] for k in keys]
            history += [{**r, "role": role} for r in mine]
            s.take(point, mine)
    return history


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
    pairs = len(request.bitrates or request.drones) * len(request.policies)
    at_once = min(local, pairs * max(request.seeds, request.holdout))  # runs of a round
    runs = _Runs(request, base, None, 1 if cluster is not None else at_once)
    if request.inverse:
        for policy in request.policies:
            runs.variant(base.fleet.drones, policy)
    else:
        for n in request.drones:
            for policy in request.policies:
                runs.variant(n, policy)
    out = check_out_dir(out)
    studies = _studies(request, base)
    with RunStore(out / "runs", _execute, workers=local, cluster=cluster) as store, \
            progress_bar(progress, "size") as store.bar:
        runs.store = store
        figures, history = _references(studies, runs, request, base)
        history += _lockstep(studies, runs.run, _fits(runs) if request.inverse else None)
    runs_table = _runs_table(history, request)
    if request.inverse:
        sizing = _fleet_table(studies, figures, request, base, runs_table)
    else:
        sizing = _sizing_table(studies, figures, request, runs_table)
    sizing.to_csv(out / "sizing.csv", index=False)
    runs_table.to_csv(out / "sizing_runs.csv", index=False)
    from .sizing_report import write_report

    write_report(sizing, request, base, out, store.tally)
    _write_record(request, base, out, clock, command)
    sizing.attrs["tally"] = store.tally
    return sizing, runs_table


def _fits(runs: _Runs):
    """``fits(key)``: the fleet of ``key`` can be run (memory); other bad input is raised."""
    def fits(key: RunKey) -> bool:
        try:
            runs.variant(key.drones, key.policy)
        except InputError as exc:
            if "of memory" in exc.message:
                return False
            raise
        return True
    return fits


def _write_record(request: SizeRequest, base, out: Path, clock: Clock, command) -> None:
    """``scenario.toml`` (the scenario sized) and ``metadata.json`` with the request in ``out``."""
    write_toml(out / "scenario.toml", resolved_data(base), header=f"The scenario {base.name!r} as sized.")
    study = {"drones": list(request.drones), "policies": list(request.policies), "seeds": request.seeds,
             "tolerance": request.tolerance, "duration": request.duration, "bitrates": list(request.bitrates),
             "holdout": request.holdout, "target_misses_per_drone_hour": request.target}
    write_metadata(out, clock, command, base.seed, size=study)


def _seed_band(study: Study, runs: pd.DataFrame, inverse: bool) -> tuple[float, float]:
    """The range over the search seeds of each seed's own answer among the points run: the
    smallest bitrate from which on the seed passed at every bitrate run (bit/s), or the
    largest fleet up to which it passed at every fleet run (drones); NaN without one."""
    s = study.search
    if inverse:
        mine = runs[(runs.policy == s.policy) & (runs.bitrate == s.bitrate) & (runs.role != "reference")]
        point = "drones"
    else:
        mine = runs[(runs.policy == s.policy) & (runs.drones == s.drones) & (runs.role != "reference")]
        point = "bitrate"
    answers = []
    for _, seed in mine[mine.seed.isin(study.seeds)].groupby("seed"):
        seed = seed.sort_values(point, ascending=inverse)  # from the easiest point on
        ok = seed["pass"].to_numpy()
        upto = len(ok) if ok.all() else int(np.argmin(ok))  # the points passed before the first failure
        if upto:
            answers.append(float(seed[point].iloc[upto - 1]))
    if not answers or not s.found:
        return math.nan, math.nan
    return min(answers), max(answers)


def _occupancy_at(runs: pd.DataFrame) -> dict:
    """The occupancy figures over ``runs`` (the runs of one point): means and early wakes
    averaged over the runs, p99 and peaks the largest (NaN without runs, or from records
    that lack them)."""
    out = {}
    for key in OCCUPANCY:
        values = pd.to_numeric(runs[key], errors="coerce") if key in runs else pd.Series(dtype=float)
        worst = key.endswith(("_p99", "_peak"))
        out[key] = float(values.max() if worst else values.mean()) if values.notna().any() else math.nan
    return out


def _common_columns(study: Study, runs: pd.DataFrame, inverse: bool, f: dict) -> dict:
    lo, hi = _seed_band(study, runs, inverse)
    s = study.search
    return {"duty": f["duty"], "worst_case_duty": f["worst_case_duty"], "bits_per_sample": f["bits_per_sample"],
            "command_frames_per_sample": f["command_frames_per_sample"],
            "evaluations": len(s.evaluated), "seeds": len(study.seeds), **study.holdout_figures(),
            "seed_band_lo": lo, "seed_band_hi": hi, "note": _note(study)}


def _sizing_table(studies: list[Study], figures: dict, request: SizeRequest, runs: pd.DataFrame) -> pd.DataFrame:
    rows = []
    for study in studies:
        s = study.search
        f = figures[s.drones, s.policy]
        mine = runs[(runs.drones == s.drones) & (runs.policy == s.policy)]
        rows.append({
            "drones": s.drones, "policy": s.policy, "min_bitrate": s.min_bitrate,
            "found": s.found, "necessary_bps": s.necessary, "worst_case_bps": s.worst_case,
            "reference_air_load_bps": f["reference_air_load_bps"], "lo_bps": s.lo_bps, "runs": len(mine),
            "ratio_to_necessary": s.min_bitrate / s.necessary if s.necessary > 0 else math.nan,
            **_occupancy_at(mine[mine.bitrate == s.min_bitrate]), **_common_columns(study, runs, False, f),
        })
    table = pd.DataFrame(rows, columns=SIZING_COLUMNS)
    for baseline, column in BASELINES:
        if baseline in request.policies:
            ref = table[table.policy == baseline].set_index("drones")["min_bitrate"]
            table[column] = table["min_bitrate"] / table["drones"].map(ref)
    return table


def _fleet_table(studies: list[Study], figures: dict, request: SizeRequest, base,
                 runs: pd.DataFrame) -> pd.DataFrame:
    rows = []
    for study in studies:
        s = study.search
        f = figures[base.fleet.drones, s.policy]
        mine = runs[((runs.bitrate == s.bitrate) | (runs.role == "reference")) & (runs.policy == s.policy)]
        rows.append({
            "bitrate": s.bitrate, "policy": s.policy, "max_drones": s.max_drones, "found": s.found,
            "necessary_drones": s.necessary, "worst_case_drones": s.worst_case,
            "reference_drones": base.fleet.drones, "hi_drones": s.hi_drones, "runs": len(mine),
            **_occupancy_at(mine[(mine.bitrate == s.bitrate) & (mine.drones == s.max_drones)]),
            **_common_columns(study, runs, True, f),
        })
    table = pd.DataFrame(rows, columns=FLEET_COLUMNS)
    for baseline, column in BASELINES:
        if baseline in request.policies:
            ref = table[table.policy == baseline].set_index("bitrate")["max_drones"]
            table[column] = table["max_drones"] / table["bitrate"].map(ref).replace(0, math.nan)
    return table


def _note(study: Study) -> str:
    """The search's note, and a word when the answer lies beyond the necessary average bound
    or the held-out seeds did not confirm it."""
    s = study.search
    notes = [s.note] if s.note else []
    beyond = (s.min_bitrate < s.necessary if isinstance(s, Search) else s.max_drones > s.necessary)
    if s.found and beyond:
        notes.append("the answer is beyond the necessary average bound: with the deadline slack of lost "
                     "frames the scheduler serves the drones less often than at every tick")
    if s.found and study.confirmed is False:
        notes.append(f"not confirmed: held-out seeds still failed after {study.rounds} block(s)")
    return "; ".join(notes)


def _runs_table(history: list[dict], request: SizeRequest) -> pd.DataFrame:
    """Every run once (its first role), sorted by fleet size, policy (in request order),
    bitrate and seed (by policy, bitrate, fleet size and seed for ``--bitrate``), with the
    runs and passes of its point (fleet size, policy, bitrate)."""
    order = {p: i for i, p in enumerate(request.policies)}
    seen, unique = set(), []
    for r in history:
        key = (r["drones"], r["policy"], r["bitrate"], r["seed"])
        if key not in seen:
            seen.add(key)
            unique.append({**r, "pass": run_passed(r)})
    table = pd.DataFrame([{c: r.get(c) for c in RUN_COLUMNS} for r in unique], columns=RUN_COLUMNS)
    point = table.groupby(["drones", "policy", "bitrate"])["pass"]
    table["runs_at_point"] = point.transform("size")
    table["passed_at_point"] = point.transform("sum").astype(int)
    table["_p"] = table["policy"].map(order)
    by = ["_p", "bitrate", "drones", "seed"] if request.inverse else ["drones", "_p", "bitrate", "seed"]
    table = table.sort_values(by, kind="stable").drop(columns="_p")
    return table.reset_index(drop=True)


def format_bitrate(bps: float) -> str:
    """``1.93 Mbit/s``, ``340 kbit/s``, ``850 bit/s`` (3 significant digits); ``-`` for NaN."""
    if bps is None or not math.isfinite(bps):
        return "-"
    for scale, prefix in ((1e9, "G"), (1e6, "M"), (1e3, "k")):
        if abs(bps) >= scale:
            return f"{bps / scale:.3g} {prefix}bit/s"
    return f"{bps:.3g} bit/s"



def size_command(args) -> int:
    """The ``size`` command: :func:`fleet_sim.size` into ``--out``, then what it found."""
    from .api import size

    request = parse_request(args.scenario, args.drones, args.policies, args.seeds, args.tolerance, args.duration,
                            bitrates=args.bitrate, holdout=args.holdout, target=args.target_misses)
    if args.workers is not None:
        workers = _parse_number(args.workers, "--workers", int, "an integer >= 1")
    else:
        workers = None
    base = load_scenario(request.scenario)
    out = args.out if args.out is not None else default_out(base.name, "-size")
    sizing = size(base, request.drones or None, request.policies, request.seeds, request.tolerance,
                  request.duration, out=out, bitrates=request.bitrates or None, holdout=request.holdout,
                  target_misses=request.target, workers=workers, cluster=args.cluster, progress=not args.quiet,
                  command=getattr(args, "command_line", None))
    tally = sizing.attrs["tally"]
    for warning in tally.warnings:
        print(f"fleet-sim: warning: {warning}", file=sys.stderr)
    from .sizing_report import terminal_summary

    print(terminal_summary(sizing, out))
    print(tally.sentence())
    return 0
