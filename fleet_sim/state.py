"""The fleet's state: every array of every axis and drone, and the constants beside them.

Axes are stored drone by drone: axis ``i`` is slot ``i % S`` (the ``S`` axis models
a drone carries, in the scenario's order) of drone ``i // S``; ``N = D S``. Both
records are NamedTuples of arrays so that the compiled tick (:mod:`fleet_sim.kernels`,
:mod:`fleet_sim.fused`) takes each in one argument; they are changed in place, never
rebound. Times in s, states in each axis's own units (eigen-coordinates ``xi``,
``x = P xi``).

Axes of different order share the arrays: ``M`` is the largest order in the fleet,
and an axis of order ``n = order[i]`` uses the first ``n`` entries of its rows (the
rest are zero). A plan is ``K = M`` **segments** of constant control: ``plan_u[i, k]``
(input units) until the instant ``plan_t[i, k]`` (absolute s), ``plan_u[i, k + 1]``
until ``plan_t[i, k + 1]``, and so on; ``u = 0`` from the last instant
``plan_t[i, K - 1]`` (the planned arrival) on. An n-state bang-bang plan has ``n``
arcs, ``u = ±umax`` alternating; a plan of fewer arcs repeats its arrival instant
(empty segments, ``u = 0``).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from policies.link import LinkRule

from .dynamics import AxisBatch, psi

__all__ = ["AxisTable", "FleetState", "Recording", "NED"]

NED = {"north": 0, "east": 1, "down": 2}
"""Index of each wind component (and LOCAL_POSITION_NED field) in the NED frame."""


class AxisTable(NamedTuple):
    """Constants of every axis of the fleet (arrays over the ``N`` axes).

    Attributes
    ----------
    drone_of, slot_of : int64 (N,)
        The drone and the axis model (slot) of each axis.
    model_of : int64 (N,)
        Row of the axis model in the planner's tables.
    order : int64 (N,)
        Order ``n`` of each axis (states), at most ``M``.
    lam, E, F : (N, M)
        Eigenvalues (1/s), ``e^{lam dt}``, ``psi(lam, dt)`` (0, 1, ``dt`` beyond ``n``).
    P, P_inv : (N, M, M)
        ``x = P xi``, ``xi = P_inv x`` (zero beyond ``n``).
    umax, dmax, t_max_used, off_time : (N,)
        Bounds (input units), the design's on-phase target ``S*_used = R(t_max_used)``
        and the policy's off-time (s).
    final_span : (N,)
        A plan that arrives within this long of acting is final (s): the design's
        ``arrival_samples`` ticks.
    inv_scale : (N, M), box : bool (N,)
        The ``W``-gauge: ``||x * inv_scale||`` (ellipse) or its max-norm (box), over the
        first ``n`` components.
    threshold : (N,)
        Onboard trigger level of the ``W``-gauge (``inf``: none).
    wc_sign0 : (N,), wc_flip : (N, max(M - 1, 1))
        The off-phase worst-case adversary: its sign at the start of the off-phase, and
        the instants (s after the start, ascending, ``inf`` padded) where it flips, at
        most ``n - 1``.
    wind_comp : int64 (N,), wind_gain : (N,)
        The wind component (0, 1, 2 of NED) that drives each axis and its gain
        (drag, 1/s: ``d = wind_gain * wind``; 0 for an axis no wind drives).
    e_Ts, psi_Ts : (N, M), psi_Ts_sq : (N,)
        ``e^{lam Ts}``, ``psi(lam, Ts)`` (0 beyond ``n``) and ``|psi(lam, Ts)|^2`` for the
        ground station.
    """

    drone_of: np.ndarray
    slot_of: np.ndarray
    model_of: np.ndarray
    order: np.ndarray
    lam: np.ndarray
    E: np.ndarray
    F: np.ndarray
    P: np.ndarray
    P_inv: np.ndarray
    umax: np.ndarray
    dmax: np.ndarray
    t_max_used: np.ndarray
    off_time: np.ndarray
    final_span: np.ndarray
    inv_scale: np.ndarray
    box: np.ndarray
    threshold: np.ndarray
    wc_sign0: np.ndarray
    wc_flip: np.ndarray
    wind_comp: np.ndarray
    wind_gain: np.ndarray
    e_Ts: np.ndarray
    psi_Ts: np.ndarray
    psi_Ts_sq: np.ndarray


class FleetState(NamedTuple):
    """Every changing array of a run (over the ``N`` axes unless said).

    Attributes
    ----------
    xi : (N, M)
        Eigen-coordinates of each axis's state (zero beyond its order).
    plan_u, plan_t : (N, K)
        The running plans as segments (``K = M``): control levels (input units) and
        the instants each segment ends (absolute s; see the module docstring).
    on : bool (N,)
        Feedback phase of each axis (its link is wanted on).
    phase_start, off_until, trigger : (N,)
        When the current phase began; when the off-time ends (``inf``: not timed);
        when the onboard trigger fired (``inf``: not yet).
    on_from : (N,)
        The start (s) of an on-phase not yet recorded (``nan``: none): one whose final
        plan still runs open loop (the axis is off until its arrival), or one that an
        early wake-up during that plan continued (``phase_start`` is then the wake-up).
    final_open : (N,)
        The switches and arrival of the running final plan after this instant (s) are
        sent in the ticks where they fall (``-inf``: not a final plan).
    entered : bool (N,)
        The axis has entered ``S*`` (safety violations count from then).
    gone : bool (N,)
        A sample found the axis outside ``X_0``.
    gauge : (N,)
        ``W``-gauge of the state now.
    gs_xi, gs_t : (N, M), (N,)
        The ground station's last fresh sample (eigen-coordinates) and its time.
    pend, pend_final : (N,), pend_u, pend_t : (N, K)
        Plans made at the last tick that take effect at this one (a command delay).
    beyond, effort, max_gauge, excursions, time_outside, worst_excess, outside_prev : (N,)
        Per-axis metrics: steps with the wind beyond ``dmax``, ``int |u| dt``, the
        largest gauge, excursions out of ``W`` and time outside, the largest excess,
        and whether the last step was outside.
    link_on, link_start, last_ok, miss_from : (D,)
        Per drone: link on, since when (while off: when it stopped), the last good
        sample, and the deadline of a running deadline miss (``nan``: none).
    stopping, stop_since : bool (D,), (D,)
        Per drone: a link stop that lies ahead of the tick, recorded at the tick's end
        (:func:`fleet_sim.phases.update_links`), and the start (s) of that link phase.
    """

    xi: np.ndarray
    plan_u: np.ndarray
    plan_t: np.ndarray
    on: np.ndarray
    phase_start: np.ndarray
    off_until: np.ndarray
    trigger: np.ndarray
    on_from: np.ndarray
    final_open: np.ndarray
    entered: np.ndarray
    gone: np.ndarray
    gauge: np.ndarray
    gs_xi: np.ndarray
    gs_t: np.ndarray
    pend: np.ndarray
    pend_u: np.ndarray
    pend_t: np.ndarray
    pend_final: np.ndarray
    beyond: np.ndarray
    effort: np.ndarray
    max_gauge: np.ndarray
    excursions: np.ndarray
    time_outside: np.ndarray
    worst_excess: np.ndarray
    outside_prev: np.ndarray
    link_on: np.ndarray
    link_start: np.ndarray
    last_ok: np.ndarray
    miss_from: np.ndarray
    stopping: np.ndarray
    stop_since: np.ndarray

    @classmethod
    def initial(cls, xi0: np.ndarray, drones: int) -> "FleetState":
        """Every axis at ``xi0`` (N, M) with its link wanted on at ``t = 0``; no plan yet
        (plans of ``K = M`` segments)."""
        N, M = xi0.shape

        def full(value, dtype=float, size=N):
            return np.full(size, value, dtype=dtype)

        return cls(
            xi=np.ascontiguousarray(xi0, dtype=float), plan_u=np.zeros((N, M)), plan_t=np.zeros((N, M)),
            on=full(True, bool), phase_start=full(0.0), off_until=full(math.inf), trigger=full(math.inf),
            on_from=full(math.nan), final_open=full(-math.inf),
            entered=full(False, bool), gone=full(False, bool), gauge=full(0.0),
            gs_xi=np.zeros((N, M)), gs_t=full(-math.inf),
            pend=full(False, bool), pend_u=np.zeros((N, M)), pend_t=np.zeros((N, M)),
            pend_final=full(False, bool),
            beyond=full(0, np.int64), effort=full(0.0), max_gauge=full(0.0), excursions=full(0, np.int64),
            time_outside=full(0.0), worst_excess=full(0.0), outside_prev=full(False, bool),
            link_on=full(False, bool, drones), link_start=full(0.0, size=drones),
            last_ok=full(-math.inf, size=drones), miss_from=full(math.nan, size=drones),
            stopping=full(False, bool, drones), stop_since=full(0.0, size=drones),
        )


def start_off(st: "FleetState", rows: np.ndarray, ends: np.ndarray) -> None:
    """The axes ``rows`` start in an off-phase from the origin (their state at ``t = 0``),
    ending at ``ends`` (s): as if their plans had arrived at ``t = 0`` (no on-phase to
    record; the origin is in ``S*``)."""
    st.on[rows] = False
    st.phase_start[rows] = 0.0
    st.off_until[rows] = ends
    st.entered[rows] = True


class Recording(NamedTuple):
    """Recorded time series of some axes (see :class:`fleet_sim.records.Recorder`).

    Attributes
    ----------
    slot : int64 (N,)
        Column of each axis in the buffers (-1: not recorded).
    index : int64 (steps of the current block,)
        Row of the buffers for the state after each step (-1: not recorded).
    x : (rows, columns, M), u, d : (rows, columns), on : bool (rows, columns)
        The state after a step (``nan`` beyond the axis's order), the control and the
        disturbance applied over it (their values at its start) and whether the axis's
        feedback was on.
    """

    slot: np.ndarray
    index: np.ndarray
    x: np.ndarray
    u: np.ndarray
    d: np.ndarray
    on: np.ndarray


def axis_table(scenario, names, feedbacks_model_of, rule: LinkRule, Ts: float, worst_case) -> tuple[AxisTable, AxisBatch]:
    """The :class:`AxisTable` of a scenario's fleet, with its :class:`AxisBatch`.

    ``worst_case``: per axis model, the (sign at the start, flip instants) of the
    off-phase adversary; ``rule``: the link policy's rule over all axes. Rows of
    every per-axis array have ``M`` (the largest order) entries, zero beyond an
    axis's own order.
    """
    fleet = scenario.fleet
    specs = [scenario.axes[a] for a in names]
    D, S = fleet.drones, len(specs)
    drone_of = np.repeat(np.arange(D), S)
    slot_of = np.tile(np.arange(S), D)
    orders = [s.model.n for s in specs]
    M = max(orders)

    def per_axis(values, dtype=float):
        return np.ascontiguousarray(np.asarray(values, dtype=dtype)[slot_of])

    def padded(values, shape, fill=0.0):  # per axis model, zero beyond its order
        out = np.full((len(values),) + shape, fill)
        for k, v in enumerate(values):
            v = np.asarray(v, dtype=float)
            out[(k,) + tuple(slice(0, m) for m in v.shape)] = v
        return per_axis(out)

    batch = AxisBatch(padded([s.model.lam for s in specs], (M,)), padded([s.model.P for s in specs], (M, M)),
                      padded([s.model.P_inv for s in specs], (M, M)), scenario.dt)
    inv = [1.0 / (s.model.region.limits if s.model.region.kind == "box" else s.model.region.scales) for s in specs]
    comp = np.array([NED.get(s.component, -1) for s in specs])
    beyond = np.arange(M)[None, :] >= per_axis(orders, np.int64)[:, None]  # entries past each axis's order
    e_Ts = np.exp(batch.lam * Ts)
    psi_Ts = np.where(beyond, 0.0, psi(batch.lam, Ts))
    flips = max(M - 1, 1)
    table = AxisTable(
        drone_of=drone_of, slot_of=slot_of, model_of=per_axis(feedbacks_model_of, np.int64),
        order=per_axis(orders, np.int64), lam=batch.lam, E=batch.E, F=batch.F, P=batch.P, P_inv=batch.P_inv,
        umax=per_axis([s.model.umax for s in specs]), dmax=per_axis([s.model.dmax for s in specs]),
        t_max_used=per_axis([s.design.t_max_used for s in specs]),
        off_time=np.ascontiguousarray(rule.off_time, dtype=float),
        final_span=per_axis([s.design.sampling.arrival_samples * Ts for s in specs]),
        inv_scale=padded(inv, (M,)), box=per_axis([s.model.region.kind == "box" for s in specs], bool),
        threshold=np.ascontiguousarray(rule.threshold, dtype=float),
        wc_sign0=per_axis([w[0] for w in worst_case]),
        wc_flip=padded([np.sort(np.asarray(w[1], dtype=float)) for w in worst_case], (flips,), math.inf),
        wind_comp=per_axis(np.maximum(comp, 0), np.int64),
        wind_gain=per_axis(np.where(comp >= 0, [s.drag for s in specs], 0.0)),
        e_Ts=e_Ts, psi_Ts=psi_Ts, psi_Ts_sq=np.sum(psi_Ts * psi_Ts, 1),
    )
    return table, batch
