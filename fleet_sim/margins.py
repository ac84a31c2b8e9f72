"""The sampling margins measured: the longest off-time that the simulator finds safe.

The design (:func:`policies.sets.design`, ``docs/theory.md`` Section 5) cuts the
ideal off-time ``t_off*(0)`` (eq. (14)) down to ``t_off_used`` to cover sampling,
command delay, lost frames and the arrival set. This module asks how much of that
cut a run needs:

* :func:`measure_axis` searches, with runs of the engine, for the longest off-time
  ``T`` of one axis model that stays safe under the worst-case adversary with the
  scenario's sampled feedback, and brackets it (a section search to a stated
  tolerance);
* :func:`decompose` splits the cut ``t_off*(0) -> t_off_used`` into the terms of
  the margin (shrink of ``S*`` to ``S*_used``, the arrival set ``E``, the reaction
  time), each also split by its cause (sample period, command delay, lost
  frames, arrival tolerance).

What one run at a candidate ``T`` is
-------------------------------------
The axis model alone, on ``drones`` drones, with ``wind.model = "worst-case"``, the
scenario's clock (sample tick, command delay, lost frames; the bandwidth is left
out: every drone gets its sample at every tick), and a design whose off-time is
``T`` (a :func:`dataclasses.replace` of the axis's :class:`~policies.sets.Design`):

* the off-phase adversary is aimed at ``t_contact = T + reaction`` (the longest
  stretch with ``u = 0`` that the design allows for, Section 5.8): the signal
  ``d(s) = dmax sign(eta' e^{A (t_contact - s)} B)`` from the arrival, with ``eta``
  the direction of the point of ``A_D(t_contact)`` with the largest min-max time
  (``aim = "reach"``, as the design computes ``eta_contact``) or the direction in
  which ``A_D(t_contact)`` pushes farthest out of ``S*_used``
  (``aim = "margin"``); a probe tries both and is safe only if both are;
* the on-phase adversary is ``f_d*`` (10) along each plan;
* lost frames: with ``lost_frames = L`` the scheduler may withhold ``L`` samples
  after a switch-on. While they are withheld the link is on, the last plan has
  arrived (``u = 0``) and the adversary's off signal goes on: the dynamics are those
  of an off-phase ``L Ts`` longer. A probe of ``T`` therefore runs the off-timer at
  ``T + L Ts``, which is that worst case exactly. Lost frames inside an on-phase
  are not exercised: under ``f_d*`` a min-max plan that keeps running is exact, so
  they do no harm to this adversary;
* the drones start on ``∂R(t_k)`` in one direction with ``t_k`` spread over one
  sample period, so that the ends of their off-timers fall at different phases of
  the tick grid (the worst alignment waits almost ``Ts`` for the next tick);
* the run lasts ``cycles`` worst off-phases with the on-phases that follow them.

A probe is safe when no axis row leaves ``W`` after entering ``S*``
(``excursions == 0``, the largest ``W``-gauge within ``1 + GAUGE_TOL``) and none
leaves ``X_0``.

What the measurement covers: this adversary pair, not every admissible
disturbance. Under ``f_d*`` the min-max plans are exact; the final plan of an
on-phase, the nominal one (``d = 0`` assumed), is not: ``f_d*`` along it ends the
on-phase at one point of ``∂A_D(t_go)``, so the arrival set ``E`` of the design is
exercised in one direction, not in all. The longest safe off-time found is an upper
estimate of the longest off-time that is safe against every disturbance, and
``t_off_used / longest`` a lower estimate of how close the design comes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.optimize import brentq

from policies.sets import (MEMBER_TOL, Design, Sampling, boundary_point_R, design, max_over_directions, support_AD,
                          support_R)

from .kernels import GAUGE_TOL

__all__ = ["Probe", "Bracket", "Measurement", "CRITERIA", "aim_direction", "probe_off_times", "measure_axis", "measure",
           "decompose", "AIMS"]

AIMS = ("reach", "margin")
"""Directions the off-phase adversary is aimed at (see the module docstring)."""


# ---------------------------------------------------------------------------- the adversary's aim
def _gap(d: Design, t_contact: float, t: float) -> tuple[float, np.ndarray]:
    """``max_eta (h_A_D(t_contact)(eta) - h_R(t)(eta)) / |eta|`` and its maximiser."""
    model = d.model

    def F(eta):
        return (support_AD(model, eta, t_contact) - support_R(model, eta, t)) / np.linalg.norm(eta, axis=-1)

    return max_over_directions(F, model.n)


def aim_direction(d: Design, t_contact: float, aim: str = "reach") -> tuple[np.ndarray, float | None]:
    """Direction of the tight off-phase adversary for a stretch of ``t_contact`` s with ``u = 0``.

    Parameters
    ----------
    d : Design
        The axis model's design (its ``S*_used``).
    t_contact : float
        Length (s) of the off-phase the adversary drives, from the arrival at the
        origin to the first command acting.
    aim : {"reach", "margin"}
        ``"reach"``: the direction of the point of ``A_D(t_contact)`` with the largest
        min-max time ``t_reach`` (the design's ``eta_contact`` when ``t_contact`` is the
        design's); ``"margin"``: the direction in which ``A_D(t_contact)`` pushes
        farthest out of ``S*_used`` (largest ``(h_A_D - h_S*used) / |eta|``).

    Returns
    -------
    eta : ndarray, shape (n,)
        Unit direction.
    t_reach : float or None
        ``"reach"``: the largest min-max time (s) in ``A_D(t_contact)``; ``None`` when
        ``A_D(t_contact)`` leaves the null-controllable region (then ``eta`` is the
        ``"margin"`` direction) and for ``"margin"``.
    """
    if aim not in AIMS:
        raise ValueError(f"aim must be one of {AIMS}, got {aim!r}")
    if aim == "margin":
        return _gap(d, t_contact, d.t_max_used)[1], None
    hi = d.t_max_used
    limit = 600.0 / max(float(np.max(np.abs(d.model.lam))), 1e-3)
    while _gap(d, t_contact, hi)[0] > 0:  # the farthest point lies beyond ∂R(hi)
        if hi >= limit:
            return _gap(d, t_contact, d.t_max_used)[1], None
        hi = min(2.0 * hi, limit)
    if _gap(d, t_contact, hi)[0] == 0:
        return _gap(d, t_contact, hi)[1], hi
    t_reach = brentq(lambda t: _gap(d, t_contact, t)[0], 1e-9 * hi, hi, xtol=1e-12)
    return _gap(d, t_contact, t_reach)[1], t_reach


def _probe_design(d: Design, t_off: float, eta: np.ndarray, t_contact: float) -> Design:
    """The axis's design with the off-timer at ``t_off`` and the adversary aimed at ``t_contact``."""
    return replace(d, t_off=t_off, t_contact=t_contact, eta_contact=np.asarray(eta, dtype=float))


# ---------------------------------------------------------------------------- probes
@dataclass(frozen=True)
class Probe:
    """One candidate off-time run in the simulator.

    Attributes
    ----------
    t_off : float
        The candidate off-time ``T`` (s), before the ``L`` withheld samples.
    safe : bool
        No excursion out of ``W`` after entering ``S*`` and no state outside ``X_0``,
        for every drone and both aims (the criterion ``"W"``).
    kept : bool
        ``safe``, and moreover every state seen at a tick while no plan runs (off-phase,
        waiting for the first command) lies in ``S*_used`` (``t* <= t_max_used``, relative
        tolerance ``MEMBER_TOL``): the invariant that the design's on-phase guarantee
        starts from (``docs/theory.md`` Steps 4 and 6; the criterion ``"S*"``).
    max_gauge : float
        Largest ``W``-gauge seen after entering ``S*`` (1 is the edge of ``W``).
    max_t_star : float
        Largest min-max time ``t*`` (s) seen at a tick while no plan runs; compare with
        ``t_max_used``.
    violations : int
        Excursions out of ``W`` (both aims, all drones).
    """

    t_off: float
    safe: bool
    kept: bool
    max_gauge: float
    max_t_star: float
    violations: int

    def ok(self, criterion: str) -> bool:
        """Safe under ``criterion`` (one of :data:`CRITERIA`)."""
        return self.safe if criterion == "W" else self.kept


CRITERIA = ("W", "S*")
"""Safety criteria of a probe (:meth:`Probe.ok`)."""


class _CoastWatch:
    """Observer: the largest ``t*`` of every axis row at the ticks where no plan runs."""

    def __init__(self, engine):
        self.engine = engine
        self.top = np.zeros(engine.N)

    def __call__(self, view) -> None:
        st, eng = view.state, view.engine
        rows = np.flatnonzero(st.entered & (st.plan_t[:, -1] <= view.clock.t1) & (view.clock.t1 > 0))
        if rows.size:
            x = eng.batch.rows_state(st.xi, rows)
            t_star = eng.planner.plan(eng.tab.model_of[rows], x).t_go
            np.maximum.at(self.top, rows, t_star)


def _scenario_for(scenario, axis: str, designs: list[Design], x0: list[np.ndarray], duration: float):
    """A scenario of the one axis model ``axis``, one axis copy per design, on an
    unconstrained channel with the scenario's clock and the worst-case adversary."""
    from .scenario import FleetSpec, SchedulerSpec

    spec = scenario.axes[axis]
    names = [f"{axis}#{i}" for i in range(len(designs))]
    axes = {nm: replace(spec, name=nm, design=dz) for nm, dz in zip(names, designs)}
    drones = x0[0].shape[0]
    fleet = FleetSpec(drones=drones, axes=tuple(names), initial_state=dict(zip(names, x0)))
    channel = replace(scenario.channel, bitrate=None, loss=0.0)  # the clock stays: scenario.timing
    policy = replace(scenario.policy, kind="intermittent", wake_together=False)
    return replace(scenario, name=f"{scenario.name}-margins-{axis}", axes=axes, fleet=fleet,
                   wind={"model": "worst-case"}, channel=channel, policy=policy, scheduler=SchedulerSpec(),
                   duration=duration, source={})


def _starts(d: Design, Ts: float, drones: int, run_off: float, eta: np.ndarray) -> np.ndarray:
    """Initial states (drones, n) on ``∂R(t_k)`` whose first arrivals, and so the ends of their
    first off-timers, fall at ``drones`` phases spread over one tick (one just past a tick)."""
    base = 0.5 * d.t_max_used
    # without a command delay the first on-phase from ∂R(t) lasts t: put (t_k + run_off) just past a tick
    shift = (-(base + run_off)) % Ts
    t_k = base + shift + (np.arange(drones) + 1e-3) * Ts / drones
    t_k = np.minimum(t_k, d.t_max_used)
    return np.stack([boundary_point_R(d.model, eta, float(t)) for t in t_k])


def probe_off_times(scenario, axis: str, t_offs, *, drones: int = 8, cycles: int = 3, span: float = 4.0,
                    aims=AIMS, engine_options: dict | None = None) -> list[Probe]:
    """Run the axis model ``axis`` of ``scenario`` at each candidate off-time, in one run.

    Parameters
    ----------
    scenario : Scenario
    axis : str
        Axis model name (a key of ``scenario.axes``).
    t_offs : sequence of float
        Candidate off-times ``T`` (s), each ``> 0``.
    drones : int
        Drones per candidate, started at phases spread over one sample tick.
    cycles : int
        Worst off-phases per drone (each followed by its on-phase) of the longest candidate.
    span : float
        The run lasts as long as ``cycles`` cycles of an off-time of at least ``span t_off*(0)``,
        whatever the candidates, so that a candidate's verdict does not depend on the others
        it runs with.
    aims : sequence of str
        Aims of the off-phase adversary (:data:`AIMS`), each its own axis copy.
    engine_options : dict, optional
        Keyword arguments of :class:`fleet_sim.engine.Engine` (e.g. ``threads``).

    Returns
    -------
    list of Probe
        One per candidate, in the order given.
    """
    from .engine import Engine

    spec = scenario.axes[axis]
    d = spec.design
    if d.t_off is None:
        raise ValueError(f"axis model {axis!r} needs no feedback once at the origin: nothing to measure")
    samp, Ts = scenario.timing.sampling, scenario.timing.Ts
    withheld = samp.lost_frames * Ts
    designs, x0, owner = [], [], []
    t_span = span * d.t_off_ideal + samp.reaction
    longest = t_span + (aim_direction(d, t_span)[1] or d.t_max)
    for j, T in enumerate(t_offs):
        T = float(T)
        if not T > 0:
            raise ValueError(f"candidate off-times must be > 0 s, got {T:g}")
        t_contact = T + samp.reaction
        for aim in aims:
            eta, t_reach = aim_direction(d, t_contact, aim)
            designs.append(_probe_design(d, T + withheld, eta, t_contact))
            x0.append(_starts(d, Ts, drones, T + withheld, d.eta_contact))
            owner.append(j)
        longest = max(longest, t_contact + (t_reach if t_reach is not None else d.t_max))
    duration = d.t_max_used + 2 * Ts + cycles * (longest + 2 * Ts)
    duration = math.ceil(duration / scenario.dt) * scenario.dt
    sc = _scenario_for(scenario, axis, designs, x0, duration)
    engine = Engine(sc, **(engine_options or {}))
    watch = _CoastWatch(engine)
    engine.observers.append(watch)
    result = engine.run()
    pa = result.per_axis
    gone = np.zeros(result.slot_of.size, dtype=bool)
    gone[result.totals["outside_X0"]] = True
    out = []
    owner = np.asarray(owner)
    for j, T in enumerate(t_offs):
        rows = np.isin(result.slot_of, np.flatnonzero(owner == j))
        violations = int(pa["excursions"][rows].sum())
        top = float(pa["max_gauge"][rows].max())
        safe = (violations == 0 and top <= 1 + GAUGE_TOL and not gone[rows].any()
                and bool(pa["entered_S_star"][rows].all()))
        t_star = float(watch.top[rows].max())
        kept = safe and t_star <= d.t_max_used * (1 + MEMBER_TOL)
        out.append(Probe(float(T), safe, kept, top, t_star, violations))
    return out


# ---------------------------------------------------------------------------- the search
@dataclass(frozen=True)
class Bracket:
    """The search's result under one criterion (:data:`CRITERIA`).

    Attributes
    ----------
    longest : float or None
        The largest candidate found safe (s) below the smallest found unsafe; ``None``
        when even the smallest candidate tried was unsafe.
    first_unsafe : float or None
        The smallest candidate found unsafe (s); ``None`` when every candidate up to the
        search's limit was safe (then ``longest`` is that limit, a lower bound).
    """

    longest: float | None
    first_unsafe: float | None

    @property
    def closed(self) -> bool:
        return self.longest is not None and self.first_unsafe is not None


def _bracket(probes, criterion: str) -> Bracket:
    ordered = sorted(probes, key=lambda p: p.t_off)
    unsafe = [p.t_off for p in ordered if not p.ok(criterion)]
    first_unsafe = unsafe[0] if unsafe else None
    safe = [p.t_off for p in ordered if p.ok(criterion) and (first_unsafe is None or p.t_off < first_unsafe)]
    return Bracket(safe[-1] if safe else None, first_unsafe)


@dataclass(frozen=True)
class Measurement:
    """The longest safe off-time of one axis model, found by search in the simulator.

    Attributes
    ----------
    axis : str
    t_off_ideal : float
        ``t_off*(0)`` (s), eq. (14).
    t_off_used : float
        The design's off-time (s).
    brackets : dict
        Criterion (:data:`CRITERIA`) -> :class:`Bracket`: ``"W"``, no excursion out of
        ``W``; ``"S*"``, the state also stays in ``S*_used`` while no plan runs.
    tolerance : float
        Relative width the brackets were searched to: ``first_unsafe <= longest (1 + tolerance)``.
    design_safe : bool
        The run at ``t_off_used`` itself met both criteria (if not: a bug of the margins).
    probes : tuple of Probe
        Every candidate run, in increasing ``t_off``.
    """

    axis: str
    t_off_ideal: float
    t_off_used: float
    brackets: dict
    tolerance: float
    design_safe: bool
    probes: tuple = field(default=(), repr=False)

    @property
    def longest_safe(self) -> float | None:
        """Longest off-time found safe in ``W`` (s)."""
        return self.brackets["W"].longest

    @property
    def longest_kept(self) -> float | None:
        """Longest off-time found to keep the state in ``S*_used`` until the first command (s)."""
        return self.brackets["S*"].longest

    def ratio(self, criterion: str = "W") -> float | None:
        """``t_off_used / longest`` under ``criterion``: the share of the measured off-time the design uses."""
        longest = self.brackets[criterion].longest
        return None if not longest else self.t_off_used / longest

    def summary(self) -> dict:
        """Plain values for ``fleet-sim design --measure --json``."""
        return {"t_off_ideal": self.t_off_ideal, "t_off_used": self.t_off_used, "tolerance": self.tolerance,
                "design_safe": self.design_safe,
                **{key: {"longest": b.longest, "first_unsafe": b.first_unsafe, "ratio": self.ratio(c)}
                   for c, key, b in ((c, _KEYS[c], self.brackets[c]) for c in CRITERIA)},
                "probes": [{"t_off": p.t_off, "safe": p.safe, "kept_in_S_star": p.kept, "max_gauge": p.max_gauge,
                            "max_t_star": p.max_t_star, "violations": p.violations} for p in self.probes]}


_KEYS = {"W": "safe_in_W", "S*": "kept_in_S_star"}


def measure_axis(scenario, axis: str, *, tolerance: float = 2e-3, per_round: int = 6, limit: float = 4.0,
                 drones: int = 8, cycles: int = 3, engine_options: dict | None = None) -> Measurement:
    """Search for the longest off-times of axis model ``axis`` that the simulator finds safe.

    A section search on both criteria at once: each round runs ``per_round``
    candidates in one run (see :func:`probe_off_times`), shared between the brackets
    still open, and keeps each bracket between the largest safe candidate below the
    smallest unsafe one, until ``first_unsafe <= longest (1 + tolerance)``. The first
    round also runs ``t_off_used``; the search starts on ``[t_off_used, limit t_off*(0)]``
    (below ``t_off_used`` if that is unsafe).

    Parameters
    ----------
    scenario : Scenario
    axis : str
        Axis model name.
    tolerance : float
        Relative bracket width to stop at (> 0).
    per_round : int
        Candidates per run (>= 2).
    limit : float
        Upper end of the search as a multiple of ``t_off*(0)`` (> 1).
    drones, cycles, engine_options :
        As in :func:`probe_off_times`.

    Returns
    -------
    Measurement
    """
    if not tolerance > 0:
        raise ValueError(f"tolerance must be > 0, got {tolerance!r}")
    if per_round < 2:
        raise ValueError(f"per_round must be >= 2, got {per_round!r}")
    if not limit > 1:
        raise ValueError(f"limit must be > 1, got {limit!r}")
    d = scenario.axes[axis].design
    if d.t_off is None:
        raise ValueError(f"axis model {axis!r} needs no feedback once at the origin: nothing to measure")
    opts = dict(drones=drones, cycles=cycles, span=limit, engine_options=engine_options)
    probes: dict[float, Probe] = {}

    def run(candidates):
        fresh = [float(t) for t in candidates if float(t) not in probes]
        probes.update((p.t_off, p) for p in probe_off_times(scenario, axis, fresh, **opts))

    run(np.geomspace(d.t_off, limit * d.t_off_ideal, per_round + 1))
    design_safe = probes[float(d.t_off)].kept
    if not design_safe:  # the design itself fails: search below it too
        run(np.geomspace(0.05 * d.t_off, d.t_off, per_round + 1)[:-1])
    while True:
        brackets = {c: _bracket(probes.values(), c) for c in CRITERIA}
        open_ = [b for b in brackets.values()
                 if b.closed and b.first_unsafe > b.longest * (1 + tolerance)]
        if not open_:
            return Measurement(axis, d.t_off_ideal, d.t_off, brackets, tolerance, design_safe,
                               tuple(sorted(probes.values(), key=lambda p: p.t_off)))
        share = max(1, per_round // len(open_))
        run(np.concatenate([np.linspace(b.longest, b.first_unsafe, share + 2)[1:-1] for b in open_]))


def measure(scenario, **options) -> dict[str, Measurement]:
    """:func:`measure_axis` for every axis model of ``scenario`` that needs feedback (axis models
    with the same design are measured once)."""
    done: dict[int, Measurement] = {}
    out = {}
    for name, spec in scenario.axes.items():
        if spec.design.t_off is None:
            continue
        key = id(spec.design)
        if key not in done:
            done[key] = measure_axis(scenario, name, **options)
        out[name] = replace(done[key], axis=name)
    return out


# ---------------------------------------------------------------------------- decomposition
def decompose(model, sampling: Sampling) -> dict:
    """Split the off-time cut ``t_off*(0) -> t_off_used`` into the terms of the margin.

    The design's off-time is ``t_off = t_robust(E, S*_used) - reaction`` (``docs/theory.md``
    Sections 5.5-5.8), so the cut is the sum of three mechanisms, taken in this order:

    * ``shrink``: ``t_off*(0)`` into ``S*`` minus the off-time from the origin into
      ``S*_used = R(t_max_used)``;
    * ``arrival``: that minus the robust off-time from the arrival set ``E`` into ``S*_used``;
    * ``reaction``: the reaction time ``(1 + L) Ts + 2 latency``.

    Each mechanism is split by cause, adding the causes one at a time in the order
    sample period, command delay (``2 latency``), lost frames, arrival tolerance
    (the shrink and ``E`` grow with the horizon ``(1 + L) Ts + 2 latency``; the reaction
    is ``Ts + 2 latency + L Ts``). The parts add up to the cut exactly.

    Also ``alone``: for each cause, the off-time the design gets with that cause
    switched off and the others kept (the gain of removing it alone).

    Parameters
    ----------
    model : AxisModel
    sampling : Sampling

    Returns
    -------
    dict
        ``t_off_ideal``, ``t_off_used`` (s); ``terms``: {mechanism: {cause: s}};
        ``alone``: {cause: t_off (s) without it}; ``dominant``: {"term": the mechanism with
        the largest sum, "cause": the cause with the largest sum over the mechanisms}.
    """
    full = design(model, sampling)
    if full.t_off is None:
        raise ValueError("this axis model needs no feedback once at the origin: no off-time to decompose")
    Ts, lat, L, eps = sampling.period, sampling.latency, sampling.lost_frames, sampling.arrival_tolerance
    k = sampling.arrival_samples  # the final plans' length in periods comes with the sample period
    steps = [("sample_period", Sampling(period=Ts, arrival_samples=k)),
             ("command_delay", Sampling(period=Ts, latency=lat, arrival_samples=k)),
             ("lost_frames", Sampling(period=Ts, latency=lat, lost_frames=L, arrival_samples=k)),
             ("arrival_tolerance", sampling)]
    causes = [c for c, _ in steps]
    shrink, arrival, reaction = {}, {}, {}
    prev_shrink = prev_robust = full.t_off_ideal
    prev_reaction = 0.0
    for cause, samp in steps:
        dz = design(model, samp) if samp != Sampling() else None
        t_origin = (dz.t_off_origin + samp.reaction) if dz is not None else full.t_off_ideal
        t_robust = (dz.t_off + samp.reaction) if dz is not None else full.t_off_ideal
        shrink[cause] = prev_shrink - t_origin
        arrival[cause] = (prev_robust - t_robust) - shrink[cause]
        reaction[cause] = samp.reaction - prev_reaction
        prev_shrink, prev_robust, prev_reaction = t_origin, t_robust, samp.reaction
    terms = {"shrink": shrink, "arrival": arrival, "reaction": reaction}
    alone = {}
    for cause, samp in (("sample_period", None), ("command_delay", replace(sampling, latency=0.0)),
                        ("lost_frames", replace(sampling, lost_frames=0)),
                        ("arrival_tolerance", replace(sampling, arrival_tolerance=0.0))):
        if samp is None:  # without sampling only the arrival tolerance is left
            samp = Sampling(arrival_tolerance=eps)
        alone[cause] = design(model, samp).t_off
    term = max(terms, key=lambda m: sum(terms[m].values()))
    cause = max(causes, key=lambda c: sum(terms[m][c] for m in terms))
    return {"t_off_ideal": full.t_off_ideal, "t_off_used": full.t_off, "terms": terms, "alone": alone,
            "dominant": {"term": term, "cause": cause}}

