"""The compiled primitives of the engine, written once per axis or per drone.

Both ways of running a tick use them: the tick phases of :mod:`fleet_sim.phases`
call their array wrappers (a loop over the rows they are given), and the fused
pass of :mod:`fleet_sim.fused` calls the per-axis and per-drone functions inside
one compiled loop over many ticks. So there is one implementation of each rule.

Between ticks nothing is decided: each axis follows its plan, a sequence of
segments of constant control (``plan_u[i, k]`` until ``plan_t[i, k]``, absolute s;
``u = 0`` after the last, the planned arrival: :mod:`fleet_sim.state`), the
disturbance is given per step (or is the worst-case adversary), and the dynamics
are exact. In eigen-coordinates (``P^-1 B = 1``) every mode obeys
``xi' = lam xi + w`` with ``w = u + d``; a stretch of length ``h`` with constant
``w`` maps ``xi -> e^{lam h} xi + psi(lam, h) w``, ``psi = (e^{lam h} - 1)/lam``.
A step is split where a segment ends or the adversary switches.

The arrays of every axis and drone are the fields of :class:`fleet_sim.state.FleetState`
(``st``) and :class:`fleet_sim.state.AxisTable` (``tab``, constants); axes are stored
drone by drone (axis ``i`` is slot ``i % S`` of drone ``i // S``), and an axis of
order ``n = tab.order[i]`` uses the first ``n`` entries of its rows. Times in s.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from policies._kernels import INNER, NO_REFCOUNT, _plan_one, serial_and_parallel, with_globals
from policies.link import wants_off, wants_on

__all__ = ["integrate_tick", "predict", "estimate_d", "link_changes", "control_level", "PARALLEL_WORK",
           "GAUGE_TOL", "ENTER_TOL", "EXACT", "AT_SAMPLES", "PLAN"]

GAUGE_TOL = 1e-9  # relative tolerance of the W test (floating point)
ENTER_TOL = 1e-12  # relative tolerance of the S* test t* <= t_max (floating point)
FINAL_TOL = 1e-9  # relative tolerance of "the plan arrives before the next command"
WAKE_TOL = 1e-12  # s: an off-time that ends this close after a tick ends at it
PHASE_OFF, PHASE_ON = 0, 1


@njit(cache=True, error_model="numpy", **INNER)
def _psi(lam, h):
    if lam == 0.0:
        return h
    return math.expm1(lam * h) / lam


MAX_SEGMENTS = 4  # plan segments an axis row holds at most (orders 2 to 4)


@njit(cache=True, error_model="numpy", **NO_REFCOUNT)
def segments(plan_u, plan_t, r):
    """Row ``r`` of the segment plans ``plan_u``, ``plan_t`` ((N, K), input units and
    absolute s; ``K <= MAX_SEGMENTS``) as two 4-tuples ``(u, c)``, the ends padded with
    the arrival ``plan_t[r, K - 1]`` (empty segments; ``c[3]`` is the arrival).

    Compiled code hands plans around as these tuples, with the number of arcs ``n`` (the
    axis's order; only ``u[:n]``, ``c[:n - 1]`` and ``c[3]`` are read): read once, the
    plan's values stay in registers through the dynamics' loop, and a call of a function
    that counts references costs, for every array it takes, more than the step itself
    (:data:`policies._kernels.NO_REFCOUNT`).
    """
    last = plan_t.shape[1] - 1
    u = (plan_u[r, 0], plan_u[r, min(1, last)], plan_u[r, min(2, last)], plan_u[r, min(3, last)])
    c = (plan_t[r, 0], plan_t[r, min(1, last)], plan_t[r, min(2, last)], plan_t[r, min(3, last)])
    return u, c


@njit(cache=True, inline="always")
def write_plan(plan_u, plan_t, r, u, c):
    """Store the plan ``u``, ``c`` (4-tuples, :func:`segments`) in row ``r`` of the
    segment plans ``plan_u``, ``plan_t`` ((N, K)): ``K`` segments, the last ending at the
    arrival ``c[3]``."""
    K = plan_t.shape[1]
    plan_u[r, 0], plan_t[r, 0] = u[0], c[0]
    plan_u[r, 1], plan_t[r, 1] = u[1], c[1] if K > 2 else c[3]
    if K > 2:
        plan_u[r, 2], plan_t[r, 2] = u[2], c[2] if K > 3 else c[3]
    if K > 3:
        plan_u[r, 3], plan_t[r, 3] = u[3], c[3]


@njit(cache=True, error_model="numpy", **INNER)
def _level(t, u, c, n):
    """Planned control at the absolute time ``t`` (s) of the ``n``-arc plan with levels ``u``
    (input units) and segment ends ``c`` (absolute s; 4-tuples, :func:`segments`):
    ``u[k]`` for the first ``k`` with ``t < c[k]`` (the last arc ends at ``c[3]``), and 0
    from the plan's end ``c[3]`` on."""
    if t >= c[3]:
        return 0.0
    if t < c[0]:
        return u[0]
    if n == 2 or t < c[1]:
        return u[1]
    if n == 3 or t < c[2]:
        return u[2]
    return u[3]


@njit(cache=True, error_model="numpy")
def control_level(t, plan_u, plan_t, r, n):
    """Planned control (input units) of row ``r`` of the segment plans ``plan_u``, ``plan_t``
    (an axis of order ``n``) at the absolute time ``t`` (s) (see :func:`_level`)."""
    u, c = segments(plan_u, plan_t, r)
    return _level(t, u, c, n)


@njit(cache=True, error_model="numpy", **INNER)
def _closer(best, lo, cut):
    """``cut`` if it lies in ``(lo, best)``, else ``best``."""
    return cut if lo < cut < best else best


@njit(cache=True, error_model="numpy", **INNER)
def _next_cut(c, t0, lo, span, n):
    """The first instant after ``lo`` (s from ``t0``, at most ``span``) where a segment of
    the ``n``-arc plan with ends ``c`` ends: the smallest ``c[k] - t0``, clamped to
    ``[0, span]``, above ``lo``."""
    best = _closer(span, lo, min(max(c[0] - t0, 0.0), span))
    if n > 2:
        best = _closer(best, lo, min(max(c[1] - t0, 0.0), span))
    if n > 3:
        best = _closer(best, lo, min(max(c[2] - t0, 0.0), span))
    return _closer(best, lo, min(max(c[3] - t0, 0.0), span))


@njit(cache=True, inline="always")
def state_of(P, r, xi, q, n):
    """The first two state components ``x0, x1`` (position and velocity of a translational
    axis) of ``x = P[r] xi[q]`` of an axis of order ``n`` (the rounding of
    :meth:`AxisBatch.rows_state`; unrolled, at most four modes)."""
    x0 = 0.0
    x1 = 0.0
    x0 += P[r, 0, 0] * xi[q, 0]
    x1 += P[r, 1, 0] * xi[q, 0]
    x0 += P[r, 0, 1] * xi[q, 1]
    x1 += P[r, 1, 1] * xi[q, 1]
    if n > 2:
        x0 += P[r, 0, 2] * xi[q, 2]
        x1 += P[r, 1, 2] * xi[q, 2]
    if n > 3:
        x0 += P[r, 0, 3] * xi[q, 3]
        x1 += P[r, 1, 3] * xi[q, 3]
    return x0, x1


@njit(cache=True)
def state_into(P, r, xi, q, n, out):
    """``out[:n] = P[r] xi[q]`` of an axis of order ``n`` (the rounding of :func:`state_of`)."""
    for k in range(n):
        acc = 0.0
        for c in range(n):
            acc += P[r, k, c] * xi[q, c]
        out[k] = acc


# ---------------------------------------------------------------------------- the ground station
@njit(cache=True, error_model="numpy", **INNER)
def _follow(x, lam, u, c, n, d, t0, t1, e_span, psi_span):
    """Eigen-mode ``x`` (eigenvalue ``lam``, 1/s) carried from ``t0`` to ``t1`` (s) along
    the ``n``-arc plan ``u``, ``c`` (:func:`segments`) under a constant disturbance ``d``:
    exact, in stretches of constant input between the segment ends. ``e_span``,
    ``psi_span``: ``e^{lam (t1 - t0)}`` and ``psi(lam, t1 - t0)``."""
    span = t1 - t0
    if _next_cut(c, t0, -1.0, span, n) >= span:  # the control does not change in the span (the usual case)
        return e_span * x + (_level(t0 + 0.5 * span, u, c, n) + d) * psi_span
    out = e_span * x
    lo = 0.0
    while lo < span:
        hi = _next_cut(c, t0, lo, span, n)
        v = _level(t0 + 0.5 * (lo + hi), u, c, n) + d
        out += v * math.exp(lam * (span - hi)) * _psi(lam, hi - lo)
        lo = hi
    return out


@njit(cache=True, error_model="numpy", **INNER)
def predict_one(r, xi, order, lam, u, c, d, t0, t1, e_span, psi_span, out, q):
    """Eigen-state (into row ``q`` of ``out``, (k, M)) of axis ``r`` at ``t1`` from ``xi[r]``
    at ``t0`` along its plan ``u``, ``c`` (:func:`segments`) under the constant disturbance
    ``d`` (see :func:`predict`). (A row and its index, not the row: a view made at every
    call costs reference counting.)"""
    n = order[r]
    for m in range(n):
        out[q, m] = _follow(xi[r, m], lam[r, m], u, c, n, d, t0, t1, e_span[r, m], psi_span[r, m])


@njit(cache=True, error_model="numpy")
def predict(rows, xi, order, lam, plan_u, plan_t, d, t0, t1, e_span, psi_span):
    """Eigen-states (k, M) at ``t1`` of the axes ``rows`` from ``xi`` at ``t0`` (s) when
    they follow their segment plans ``plan_u``, ``plan_t`` ((N, K): input units,
    absolute s) under constant disturbances ``d`` ((k,), input units): the ground
    station's prediction (zero beyond an axis's order). Arrays over all axes but
    ``d``; ``e_span``, ``psi_span`` (N, M): ``e^{lam (t1 - t0)}`` and ``psi(lam, t1 - t0)``."""
    out = np.zeros((rows.size, xi.shape[1]))
    for k in range(rows.size):
        u, c = segments(plan_u, plan_t, rows[k])
        predict_one(rows[k], xi, order, lam, u, c, d[k], t0, t1, e_span, psi_span, out, k)
    return out


@njit(cache=True, error_model="numpy", **INNER)
def estimate_d_one(r, xi, gs_xi, gs_t, order, lam, dmax, u, c, e_Ts, psi_Ts, psi_sq, t0, Ts):
    """The ground station's disturbance estimate of axis ``r``, whose plan over the last
    period was ``u``, ``c`` (:func:`segments`; see :func:`estimate_d`)."""
    if abs(gs_t[r] - (t0 - Ts)) < 1e-9 * Ts:
        n = order[r]
        e = 0.0
        for i in range(n):
            nominal = _follow(gs_xi[r, i], lam[r, i], u, c, n, 0.0, t0 - Ts, t0, e_Ts[r, i], psi_Ts[r, i])
            e += psi_Ts[r, i] * (xi[r, i] - nominal)
        return min(max(e / psi_sq[r], -dmax[r]), dmax[r])
    return 0.0


@njit(cache=True, error_model="numpy")
def estimate_d(rows, xi, gs_xi, gs_t, order, lam, dmax, plan_u, plan_t, e_Ts, psi_Ts, psi_sq, t0, Ts):
    """The ground station's estimate of a constant disturbance on the axes ``rows``
    (input units, (k,)): the least-squares ``d``, clipped to ``dmax``, that explains how
    each eigen-state moved from its sample ``gs_xi`` one period ``Ts`` before (at
    ``gs_t``) to ``xi`` now (``t0``, s) under the segment plan then running
    (``plan_u``, ``plan_t``); 0 without such a sample. Arrays over all axes; ``e_Ts``,
    ``psi_Ts`` (N, M): ``e^{lam Ts}`` and the response to a unit ``d`` over ``Ts``;
    ``psi_sq`` the squared norm of the latter."""
    d = np.zeros(rows.size)
    for k in range(rows.size):
        u, c = segments(plan_u, plan_t, rows[k])
        d[k] = estimate_d_one(rows[k], xi, gs_xi, gs_t, order, lam, dmax, u, c, e_Ts, psi_Ts, psi_sq, t0, Ts)
    return d


@njit(cache=True, error_model="numpy", **NO_REFCOUNT)
def plan_one(model, x0, x1, Z, la, lb, orient, span):
    """(sign, t_switch, t_go) of one state ``(x0, x1)`` of an order-2 plan model ``model``
    (the arrays of :class:`policies.time_optimal.PlanTable`)."""
    za = Z[model, 0, 0] * x0 + Z[model, 0, 1] * x1
    zb = Z[model, 1, 0] * x0 + Z[model, 1, 1] * x1
    return _plan_one(za, zb, la[model], lb[model], orient[model], span[model])


EXACT, AT_SAMPLES, PLAN = 0, 1, 2
"""How plans travel (``[channel] commands``): a frame at each switch and arrival too;
switches and arrival at the next sample tick; the whole plan in one frame."""


@njit(cache=True, **INNER)
def _next_tick(t, Ts):
    """``t`` (s after a command acts, >= 0) rounded up to the tick grid: when a switch
    or an arrival at ``t`` takes effect with commands at the sample ticks only."""
    if t <= 0.0:
        return 0.0
    return math.ceil(t / Ts - FINAL_TOL) * Ts


@njit(cache=True, inline="always")
def settle_one(sign, switches, t_go, nominal, n, umax, Ts, final_span, t_max_used, t_apply, mode):
    """Read the fresh plans of a sample of an axis of order ``n`` (see :func:`settle_plans`):
    the min-max plan, first-arc ``sign``, ``switches`` (a 3-tuple, the first ``n - 1``
    used) and ``t_go`` relative s, and the ``nominal`` plan (the same 3 values of the plan
    that assumes ``d = 0``, made from the prediction with ``d̂ = 0``); ``mode`` how plans
    travel (:data:`EXACT`, :data:`AT_SAMPLES`, :data:`PLAN`).

    The nominal plan is sent when it arrives within ``final_span`` (s, a whole number of
    ticks ``Ts``) of acting, as the final plan of the on-phase; otherwise the min-max plan,
    which is never final (docs/theory.md Step 5).

    Returns ``(u, c, gone, final, entered, switch, arrive)``: the sent plan's segments as
    4-tuples (:func:`segments`: ``n`` arcs of ``umax sign``, alternating, absolute
    ends), outside ``X_0``, final, has entered ``S*`` (the min-max time); ``switch`` (a
    3-tuple of bools) whether each switch, and ``arrive`` whether the arrival (a control to
    stop), is a command frame of its own: with ``mode = EXACT`` those between two samples
    and, of a final plan (no sample follows it), all of them; with ``AT_SAMPLES`` those of
    a final plan past the next tick. (Inlined where it is called: returning this many
    values from a call costs as much as the rest of a sample's bookkeeping.)
    """
    gone = False
    far = not math.isfinite(t_go)
    if far:
        if sign != 0.0:  # past the horizon: the first arc until the next sample
            t_go = 1.000001 * Ts
        else:
            gone = True
            sign = t_go = 0.0
    entered = t_go <= t_max_used * (1 + ENTER_TOL)
    final = nominal[2] <= final_span * (1 + FINAL_TOL)
    if final:  # the final stretch: the nominal plan
        sign, switches, t_go = nominal
        far = False
    r0 = switches[0] if switches[0] < t_go else t_go
    r1 = switches[1] if n > 2 and switches[1] < t_go else t_go
    r2 = switches[2] if n > 3 and switches[2] < t_go else t_go
    exact = mode == EXACT
    switch = (exact and 0.0 < r0 < t_go and (r0 < Ts or final), exact and 0.0 < r1 < t_go and (r1 < Ts or final),
              exact and 0.0 < r2 < t_go and (r2 < Ts or final))
    arrive = exact and t_go > 0 and (final or t_go < Ts)  # a min-max plan may arrive before the next command too
    if mode == AT_SAMPLES and not far:
        r0, r1, r2, t_go = _next_tick(r0, Ts), _next_tick(r1, Ts), _next_tick(r2, Ts), _next_tick(t_go, Ts)
        if final:  # past the next tick no sample of this axis comes to carry them
            late = Ts * (1 + FINAL_TOL)
            switch = (r0 > late and r0 < t_go, n > 2 and r1 > late and r1 < t_go, n > 3 and r2 > late and r2 < t_go)
            arrive = t_go > late
    end = t_apply + t_go
    u = (umax * sign, umax * -sign, umax * sign if n > 2 else 0.0, umax * -sign if n > 3 else 0.0)
    c = (t_apply + r0, t_apply + r1 if n > 2 else end, t_apply + r2 if n > 3 else end, end)
    return u, c, gone, final, entered, switch, arrive


@njit(cache=True, inline="always")
def _switch_tuple(switches, j, W):
    """Row ``j`` of a (k, W) switch array as the 3-tuple of :func:`settle_one` (``inf``-padded)."""
    return switches[j, 0], switches[j, 1] if W > 1 else math.inf, switches[j, 2] if W > 2 else math.inf


@njit(cache=True)
def settle_plans(rows, sign, switches, t_go, nominal, order, umax, Ts, final_span, t_max_used, entered, t_apply, K,
                 mode):
    """Read the fresh plans of the axes ``rows`` into plans of ``K`` segments: the min-max
    plans (``sign``, ``t_go`` (k,), ``switches`` (k, W) relative s, ``W >= n - 1`` per
    axis) and the ``nominal`` ones (the same three arrays for the plans that assume
    ``d = 0``, from the prediction with ``d̂ = 0``). A nominal plan that arrives within
    ``final_span`` (s, over all axes) of acting is sent as the final plan of the on-phase;
    otherwise the min-max plan, which is never final (:func:`settle_one`).

    A plan past the horizon (``t_go = inf`` with a sign: in ``X_0`` but far) keeps
    its first arc until the next sample; outside ``X_0`` (no sign) the control is 0
    (Lemma 12: nothing brings it back). An axis whose min-max time is within
    ``t_max_used`` has entered ``S*`` (``entered`` is set, over all axes). The arcs
    alternate ``umax sign`` (``umax``, ``order`` over all axes; a linear law's
    ``sign`` is its level ``u / umax``); with ``mode = AT_SAMPLES`` the switches and
    the arrival move to the next sample tick (multiples of ``Ts`` after ``t_apply``).
    Then the segment ends become absolute (``t_apply`` + relative, s).

    Returns
    -------
    plan_u, plan_t : (k, K)
        The plans' segments: control levels (input units) and end instants (s).
    gone, final : (k,) bool
        Outside ``X_0``; the plan is final (its arrival ends the on-phase).
    cmd : (k, K) bool
        Column ``j < K - 1``: switch ``j``, column ``K - 1``: the arrival (a control to
        stop) is a command frame of its own (see :func:`settle_one`).
    """
    k, W = rows.size, switches.shape[1]
    sign0, switches0, t_go0 = nominal
    plan_u, plan_t = np.zeros((k, K)), np.zeros((k, K))
    gone, final = np.zeros(k, dtype=np.bool_), np.zeros(k, dtype=np.bool_)
    cmd = np.zeros((k, K), dtype=np.bool_)
    for j in range(k):
        r = rows[j]
        nom = (sign0[j], _switch_tuple(switches0, j, W), t_go0[j])
        u, c, gone[j], final[j], ent, switch, arrive = settle_one(sign[j], _switch_tuple(switches, j, W), t_go[j],
                                                                 nom, order[r], umax[r], Ts, final_span[r],
                                                                 t_max_used[r], t_apply, mode)
        if ent:
            entered[r] = True
        write_plan(plan_u, plan_t, j, u, c)
        for q in range(min(K - 1, 3)):
            cmd[j, q] = switch[q]
        cmd[j, K - 1] = arrive
    return plan_u, plan_t, gone, final, cmd


# ---------------------------------------------------------------------------- plans taking effect
@njit(cache=True, **INNER)
def install_one(r, t_end, final, off_time, entered, on, phase_start, off_until, on_from):
    """The plan just stored for axis ``r`` (:func:`write_plan`), arriving at ``t_end`` (s),
    takes effect; returns True when its on-phase ends at the arrival (``final``, with an
    off-time), the off-time starting there (see :func:`install_plans`).

    The on-phase is recorded when the axis wakes again (:func:`wake_one`): until its
    arrival the final plan runs, and a wake-up before it continues the on-phase
    (docs/theory.md, Section 6.4); ``on_from`` keeps its start meanwhile.

    (Compiled callers store the plan themselves, then call this: a compiled function
    that passes arrays on to another costs reference counting at every call.)"""
    if final and off_time[r] > 0:
        if math.isnan(on_from[r]):  # an on-phase continued by an early wake-up keeps its start
            on_from[r] = phase_start[r]
        entered[r] = True
        on[r] = False
        phase_start[r] = t_end
        off_until[r] = t_end + off_time[r]
        return True
    return False


@njit(cache=True)
def install_plans(rows, u, t, final, off_time, plan_u, plan_t, entered, on, phase_start, off_until, on_from):
    """Plans (segments ``u``, ``t`` (k, K): input units, absolute s) take effect on the
    axes ``rows``; an on-phase whose plan arrives before the next command (``final``,
    with an off-time) ends at the arrival, and its off-time starts there (arrays over
    all axes changed in place; see :func:`install_one`)."""
    for j in range(rows.size):
        r = rows[j]
        pu, pc = segments(u, t, j)
        write_plan(plan_u, plan_t, r, pu, pc)
        install_one(r, pc[3], final[j], off_time, entered, on, phase_start, off_until, on_from)


@njit(cache=True, **NO_REFCOUNT)
def end_on_phase(r, phase_start, on_from):
    """The start (s) of axis ``r``'s on-phase, which ends now (``on_from`` is cleared)."""
    start = on_from[r]
    if math.isnan(start):
        return phase_start[r]
    on_from[r] = math.nan
    return start


# ---------------------------------------------------------------------------- the link policy
@njit(cache=True, **INNER)
def _due(i, t0, on, off_until, trigger, gauge, rule):
    """Does the off axis ``i`` switch on at the tick ``t0`` (s): its off-time is over, its
    onboard trigger fired, or the policy (``rule``, a :class:`policies.link.LinkRule`) says so?"""
    return not on[i] and (min(off_until[i], trigger[i]) <= t0 + WAKE_TOL or wants_on(
        t0, gauge[i], rule.threshold[i], rule.window_phase[i], rule.window_on, rule.window_period))


@njit(cache=True, **INNER)
def wake_drone(d, S, on, off_until, trigger, gauge, rule, link_on, together, t0, phase_start, rows, at, n):
    """Axes of drone ``d`` that switch on at the tick ``t0`` (s), appended to ``rows``
    and ``at`` (when, s, at most ``t0``) from index ``n``; returns the new count.
    With ``together``, all off axes of a drone whose link starts now come along."""
    starting = False
    for i in range(d * S, (d + 1) * S):
        starting = starting or _due(i, t0, on, off_until, trigger, gauge, rule)
    starting = starting and together and not link_on[d]
    for i in range(d * S, (d + 1) * S):
        if (starting and not on[i]) or _due(i, t0, on, off_until, trigger, gauge, rule):
            rows[n] = i
            at[n] = min(max(min(off_until[i], trigger[i]), phase_start[i]), t0)
            n += 1
    return n


@njit(cache=True)
def waking_axes(on, off_until, trigger, gauge, rule, link_on, together, t0, S, phase_start):
    """Axes that switch on at the tick ``t0`` (s), and when (s, at most ``t0``), over all
    drones (see :func:`wake_drone`). Arrays over all axes (``link_on`` over drones)."""
    rows = np.empty(on.size, dtype=np.int64)
    at = np.empty(on.size)
    n = np.int64(0)  # not the literal 0: numba would build wake_drone for it too
    for d in range(link_on.size):
        n = wake_drone(d, S, on, off_until, trigger, gauge, rule, link_on, together, t0, phase_start, rows, at, n)
    return rows[:n], at[:n]


@njit(cache=True)
def closing_axes(on, rule, t0):
    """On axes that the policy switches off at ``t0`` (s), wherever they are (a window closed)."""
    rows = np.empty(on.size, dtype=np.int64)
    n = 0
    if rule.window_period < math.inf:
        for i in range(on.size):
            if on[i] and wants_off(t0, rule.window_phase[i], rule.window_on, rule.window_period):
                rows[n] = i
                n += 1
    return rows[:n]


@njit(cache=True, **INNER)
def wake_one(r, at, on, phase_start, off_until, trigger, on_from):
    """Switch axis ``r`` on at ``at`` (s). Returns the phases that end: ``(on_start,
    off_start)``, the on-phase that a final plan ended at its arrival ``off_start`` (when
    it is still unrecorded, else ``nan``) and the off-phase from ``off_start`` to ``at``.
    Woken before its final plan arrives, the axis continues its on-phase (docs/theory.md,
    Section 6.4): nothing ends (``nan, nan``), and ``phase_start`` becomes ``at``, where
    the drone's link is wanted again."""
    began = phase_start[r]
    on[r] = True
    phase_start[r] = at
    off_until[r] = math.inf
    trigger[r] = math.inf
    on_start = on_from[r]
    if math.isnan(on_start):
        return math.nan, began
    if at < began:
        return math.nan, math.nan
    on_from[r] = math.nan
    return on_start, began


@njit(cache=True)
def wake_rows(rows, at, on, phase_start, off_until, trigger, on_from):
    """Switch the axes ``rows`` on at the times ``at`` (s); returns the phases that end
    (see :func:`wake_one`): the on-phases' starts and the off-phases' starts (s, ``nan``:
    none; an on-phase ends where the off-phase starts)."""
    on_start, off_start = np.empty(rows.size), np.empty(rows.size)
    for j in range(rows.size):
        on_start[j], off_start[j] = wake_one(rows[j], at[j], on, phase_start, off_until, trigger, on_from)
    return on_start, off_start


@njit(cache=True, **INNER)
def link_change(d, S, on, link_on, phase_start, link_start, t0, Ts):
    """Does drone ``d``'s link switch at the tick ``t0`` (s)? A link is on while any of
    its ``S`` axes is, and until the period ``Ts`` (s) of its last sample is over.

    Returns ``(change, at, since)``: ``+1`` when it starts (at the earliest switch-on of
    its on-axes, not before the last stop, at most ``t0``), ``-1`` when it stops (at
    the latest switch-off of its axes, at most ``t0 + Ts``, ``since`` its start), ``0``
    (and ``nan``) otherwise. ``link_on[d]`` and ``link_start[d]`` (the start while on,
    the last stop while off) are updated. A final plan's arrival, where its on-phase
    ends, can lie ahead (up to ``arrival_samples`` periods), and an axis of the drone
    can wake before it: its link then starts again when the last one stops, not before.
    Past the period of its last sample a final plan runs open loop, with the link off.
    """
    any_on = False
    lo, hi = math.inf, -math.inf
    for i in range(d * S, (d + 1) * S):
        if on[i]:
            any_on = True
            lo = min(lo, phase_start[i])
        else:
            hi = max(hi, min(phase_start[i], t0 + Ts))
    if any_on and not link_on[d]:
        link_on[d] = True
        at = max(min(lo, t0), min(link_start[d], t0))
        link_start[d] = at
        return 1, at, math.nan
    if link_on[d] and not any_on:
        link_on[d] = False
        since = link_start[d]
        link_start[d] = hi
        return -1, hi, since
    return 0, math.nan, math.nan


@njit(cache=True)
def link_changes(on, link_on, phase_start, link_start, t0, S, Ts):
    """Links that switch at ``t0``, over all drones (see :func:`link_change`;
    ``link_on`` and ``link_start`` are updated in place).

    Returns ``started`` (drones) with ``first``, their switch-on times (s), and
    ``stopped`` with ``since`` and ``last``, the start and stop times (s) of their links.
    """
    D = link_on.size
    started, stopped = np.empty(D, dtype=np.int64), np.empty(D, dtype=np.int64)
    first, since, last = np.empty(D), np.empty(D), np.empty(D)
    n_start = n_stop = 0
    for d in range(D):
        change, at, begun = link_change(d, S, on, link_on, phase_start, link_start, t0, Ts)
        if change > 0:
            started[n_start], first[n_start] = d, at
            n_start += 1
        elif change < 0:
            stopped[n_stop], since[n_stop], last[n_stop] = d, begun, at
            n_stop += 1
    return started[:n_start], first[:n_start], stopped[:n_stop], since[:n_stop], last[:n_stop]


# ---------------------------------------------------------------------------- dynamics
@njit(cache=True, error_model="numpy", **INNER)
def _adversary(t, u, c, n, dmax, flips, sign0):
    """Worst-case disturbance at ``t`` (s) against the ``n``-arc plan ``u``, ``c``
    (:func:`segments`): ``f_d* = -dmax sign(u)`` along the plan, after its arrival
    ``c[3]`` the tight off signal, ``dmax sign0`` flipped at each of the instants
    ``flips`` (s after the arrival, a 3-tuple, the first ``n - 1`` used) passed."""
    level = _level(t, u, c, n)
    if level != 0.0:
        return -dmax if level > 0.0 else dmax
    since = t - c[3]
    flipped = since >= flips[0]
    if n > 2:
        flipped += since >= flips[1]
    if n > 3:
        flipped += since >= flips[2]
    return dmax * (sign0 if flipped % 2 == 0 else -sign0)


@njit(cache=True, error_model="numpy", **INNER)
def _next_event(c, n, t, lo, dt, flips):
    """The first instant after ``lo`` (s from ``t``, at most ``dt``) where the control (a
    segment end of the ``n``-arc plan with ends ``c``) or the worst-case adversary (the
    arrival ``c[3]`` plus one of its ``flips``) switches."""
    best = _next_cut(c, t, lo, dt, n)
    best = _closer(best, lo, min(max(c[3] + flips[0] - t, 0.0), dt))
    if n > 2:
        best = _closer(best, lo, min(max(c[3] + flips[1] - t, 0.0), dt))
    if n > 3:
        best = _closer(best, lo, min(max(c[3] + flips[2] - t, 0.0), dt))
    return best


@njit(cache=True, error_model="numpy", **INNER)
def _stretch(t, u, c, n, flips):
    """The control of the ``n``-arc plan ``u``, ``c`` at ``t`` (s) and the next instant after
    ``t`` where the control or the worst-case adversary (``flips``) switches (``inf``:
    none): until then the control stays as it is."""
    nxt = _closer(math.inf, t, c[0])
    if n > 2:
        nxt = _closer(nxt, t, c[1])
    if n > 3:
        nxt = _closer(nxt, t, c[2])
    nxt = _closer(nxt, t, c[3])
    nxt = _closer(nxt, t, c[3] + flips[0])
    if n > 2:
        nxt = _closer(nxt, t, c[3] + flips[1])
    if n > 3:
        nxt = _closer(nxt, t, c[3] + flips[2])
    return _level(t, u, c, n), nxt


@njit(cache=True, error_model="numpy", **INNER)
def _bang(u, c, n):
    """Is the ``n``-arc plan ``u``, ``c`` bang-bang (one ``|u|`` on every non-empty arc), and
    that ``|u|`` (input units). Its effort over a step ``[t, t + dt)`` is then
    ``|u| min(max(c[3] - t, 0), dt)``; else :func:`_effort` sums the arcs."""
    level = abs(u[0])
    ends = c[1] if n > 2 else c[3]
    bang = ends <= c[0] or abs(u[1]) == level
    if n > 2:
        bang = bang and ((c[2] if n > 3 else c[3]) <= c[1] or abs(u[2]) == level)
    if n > 3:
        bang = bang and (c[3] <= c[2] or abs(u[3]) == level)
    return bang, level


@njit(cache=True, error_model="numpy", **INNER)
def _effort(u, c, n, t, dt):
    """``int |u|`` (input units x s) of the ``n``-arc plan ``u``, ``c`` over the step
    ``[t, t + dt)``, summed over its arcs."""
    e0 = min(max(c[0] - t, 0.0), dt)  # where each arc ends in the step (s from t)
    e1 = max(min(max((c[1] if n > 2 else c[3]) - t, 0.0), dt), e0)
    total = abs(u[0]) * e0 + abs(u[1]) * (e1 - e0)
    if n > 2:
        e2 = max(min(max((c[2] if n > 3 else c[3]) - t, 0.0), dt), e1)
        total += abs(u[2]) * (e2 - e1)
        if n > 3:
            total += abs(u[3]) * (max(min(max(c[3] - t, 0.0), dt), e2) - e2)
    return total


def _advance(i, k0, n_steps, j0, dt, worst, clip, wind, tab, st, rec):
    """Advance axis ``i`` ``n_steps`` steps from step ``k0`` (in place), with its metrics.

    ``wind`` (steps, drones, 3): wind velocity (m/s, NED) whose row ``j0 + j`` is step
    ``k0 + j`` (unused when ``worst``); axis ``i`` feels ``d = wind_gain[i] *
    wind[., drone_of[i], wind_comp[i]]``, clipped to ``±dmax`` with ``clip``
    (``st.beyond[i]`` counts the steps where ``|d| > dmax``). ``tab``, ``st``: see the
    module docstring; ``rec``: the recording (:class:`fleet_sim.records.Recording`'s
    arrays) whose ``index[j0 + j]`` is the row of the state after step ``k0 + j`` (-1: none).
    A step is split where a segment of the plan ends or the adversary flips.

    Compiled once per axis order ``n = ORDER`` (2 to 4, :func:`_per_order`): the modes
    and the axis's constants are locals (registers; a loop over the modes, or a
    run-time order, would keep them in memory, at several times the cost), the ones
    past ``n`` folded away. The plan does not change during the call: it is read once
    (:func:`segments`), and the control is looked up only where it changes
    (:func:`_stretch`).
    """
    n = ORDER
    xi, lam, E, F, P, inv = st.xi, tab.lam, tab.E, tab.F, tab.P, tab.inv_scale
    a0, a1, a2, a3 = xi[i, 0], xi[i, 1], xi[i, 2] if n > 2 else 0.0, xi[i, 3] if n > 3 else 0.0
    l0, l1, l2, l3 = lam[i, 0], lam[i, 1], lam[i, 2] if n > 2 else 0.0, lam[i, 3] if n > 3 else 0.0
    E0, E1, E2, E3 = E[i, 0], E[i, 1], E[i, 2] if n > 2 else 0.0, E[i, 3] if n > 3 else 0.0
    F0, F1, F2, F3 = F[i, 0], F[i, 1], F[i, 2] if n > 2 else 0.0, F[i, 3] if n > 3 else 0.0
    s0, s1, s2, s3 = inv[i, 0], inv[i, 1], inv[i, 2] if n > 2 else 0.0, inv[i, 3] if n > 3 else 0.0
    p0 = (P[i, 0, 0], P[i, 0, 1], P[i, 0, 2] if n > 2 else 0.0, P[i, 0, 3] if n > 3 else 0.0)  # rows of P
    p1 = (P[i, 1, 0], P[i, 1, 1], P[i, 1, 2] if n > 2 else 0.0, P[i, 1, 3] if n > 3 else 0.0)
    p2 = (P[i, 2, 0], P[i, 2, 1], P[i, 2, 2], P[i, 2, 3] if n > 3 else 0.0) if n > 2 else p0
    p3 = (P[i, 3, 0], P[i, 3, 1], P[i, 3, 2], P[i, 3, 3]) if n > 3 else p0
    # the plan (n arcs, its arrival te = c[3]: :func:`segments`) and the adversary's flips
    pu, pt = st.plan_u, st.plan_t
    te = pt[i, pt.shape[1] - 1]
    u_k = (pu[i, 0], pu[i, 1], pu[i, 2] if n > 2 else 0.0, pu[i, 3] if n > 3 else 0.0)
    c = (pt[i, 0], pt[i, 1] if n > 2 else te, pt[i, 2] if n > 3 else te, te)
    flips = (tab.wc_flip[i, 0] if worst else math.inf, tab.wc_flip[i, 1] if worst and n > 2 else math.inf,
             tab.wc_flip[i, 2] if worst and n > 3 else math.inf)
    dm, sign0 = tab.dmax[i], tab.wc_sign0[i]
    bang, level = _bang(u_k, c, n)
    u, nxt = 0.0, -math.inf
    g = st.gauge[i]
    drone, comp, gain = tab.drone_of[i], tab.wind_comp[i], tab.wind_gain[i]
    # per-axis state in locals (written back once)
    is_box, has_entered, is_on, thr, slot = tab.box[i], st.entered[i], st.on[i], tab.threshold[i], rec.slot[i]
    n_beyond, eff, top, n_out, t_out, excess, was_out, trig = (
        st.beyond[i], st.effort[i], st.max_gauge[i], st.excursions[i], st.time_outside[i], st.worst_excess[i],
        st.outside_prev[i], st.trigger[i])
    for j in range(n_steps):
        t = (k0 + j) * dt
        if t >= nxt:
            u, nxt = _stretch(t, u_k, c, n, flips)
        if worst:
            d = _adversary(t, u_k, c, n, dm, flips, sign0)
        else:
            d = gain * wind[j0 + j, drone, comp]
            if d > dm:
                n_beyond += 1
                if clip:
                    d = dm
            elif d < -dm:
                n_beyond += 1
                if clip:
                    d = -dm
        if not nxt - t < dt:  # nothing switches inside the step (nxt > t)
            w = u + d
            a0 = E0 * a0 + F0 * w
            a1 = E1 * a1 + F1 * w
            if n > 2:
                a2 = E2 * a2 + F2 * w
            if n > 3:
                a3 = E3 * a3 + F3 * w
        else:  # split the step where the control or the adversary switches
            lo = 0.0
            while lo < dt:
                hi = _next_event(c, n, t, lo, dt, flips)
                h = hi - lo
                mid = t + 0.5 * (lo + hi)
                w = _level(mid, u_k, c, n) + (_adversary(mid, u_k, c, n, dm, flips, sign0) if worst else d)
                a0 = math.exp(l0 * h) * a0 + _psi(l0, h) * w
                a1 = math.exp(l1 * h) * a1 + _psi(l1, h) * w
                if n > 2:
                    a2 = math.exp(l2 * h) * a2 + _psi(l2, h) * w
                if n > 3:
                    a3 = math.exp(l3 * h) * a3 + _psi(l3, h) * w
                lo = hi
        eff += level * min(max(te - t, 0.0), dt) if bang else _effort(u_k, c, n, t, dt)
        x0 = _dot(p0, a0, a1, a2, a3, n)  # x = P xi, and its W-gauge
        x1 = _dot(p1, a0, a1, a2, a3, n)
        y0, y1 = abs(x0 * s0), abs(x1 * s1)
        acc = max(y0, y1) if is_box else y0 * y0 + y1 * y1
        x2 = x3 = 0.0
        if n > 2:
            x2 = _dot(p2, a0, a1, a2, a3, n)
            y2 = abs(x2 * s2)
            acc = max(acc, y2) if is_box else acc + y2 * y2
        if n > 3:
            x3 = _dot(p3, a0, a1, a2, a3, n)
            y3 = abs(x3 * s3)
            acc = max(acc, y3) if is_box else acc + y3 * y3
        g = acc if is_box else math.sqrt(acc)
        if has_entered:
            if g > top:
                top = g
            out = g > 1.0 + GAUGE_TOL
            if out:
                if not was_out:
                    n_out += 1
                t_out += dt
                if g - 1.0 > excess:
                    excess = g - 1.0
            was_out = out
        if not is_on and te <= t + dt and trig == math.inf and g >= thr:
            trig = t + dt
        if slot >= 0:
            row = rec.index[j0 + j]
            if row >= 0:
                rec.x[row, slot, 0], rec.x[row, slot, 1] = x0, x1
                if n > 2:
                    rec.x[row, slot, 2] = x2
                if n > 3:
                    rec.x[row, slot, 3] = x3
                rec.u[row, slot] = u
                rec.d[row, slot] = d
                rec.on[row, slot] = is_on
    xi[i, 0], xi[i, 1] = a0, a1
    if n > 2:
        xi[i, 2] = a2
    if n > 3:
        xi[i, 3] = a3
    st.gauge[i] = g
    st.beyond[i], st.effort[i], st.max_gauge[i], st.excursions[i] = n_beyond, eff, top, n_out
    st.time_outside[i], st.worst_excess[i], st.outside_prev[i], st.trigger[i] = t_out, excess, was_out, trig


@njit(cache=True, error_model="numpy", **INNER)
def _dot(p, a0, a1, a2, a3, n):
    """``sum_k p[k] a_k`` over the first ``n`` modes, left to right (a row of ``x = P xi``)."""
    x = p[0] * a0 + p[1] * a1
    if n > 2:
        x += p[2] * a2
    if n > 3:
        x += p[3] * a3
    return x


ORDER = 2  # the axis order of a build of _advance (bound per build by _per_order)


def _per_order(fn, order: int):
    """``fn`` compiled for axes of order ``order``: its global ``ORDER`` bound to it."""
    return njit(cache=True, error_model="numpy", **INNER)(with_globals(fn, f"_{order}", ORDER=order))


advance_2, advance_3, advance_4 = (_per_order(_advance, order) for order in (2, 3, 4))
"""The builds of :func:`_advance` for axes of order 2, 3 and 4. Callers choose by
``tab.order[i]`` at the call: a function in between that passes the fleet's records
on costs reference counting of every array in them."""


def _integrate_tick(k0, n_steps, dt, worst, clip, wind, tab, st, rec):
    """Advance all axes ``n_steps`` steps from step ``k0`` (in place; see :func:`_advance`).

    Axes are independent between ticks, so they run in parallel threads, each axis
    through all the steps; results do not depend on the number of threads.
    """
    for i in prange(st.xi.shape[0]):
        order = tab.order[i]
        if order == 2:
            advance_2(i, k0, n_steps, 0, dt, worst, clip, wind, tab, st, rec)
        elif order == 3:
            advance_3(i, k0, n_steps, 0, dt, worst, clip, wind, tab, st, rec)
        else:
            advance_4(i, k0, n_steps, 0, dt, worst, clip, wind, tab, st, rec)


def _integrate_one_order(k0, n_steps, dt, worst, clip, wind, tab, st, rec):
    """:func:`_integrate_tick` of a fleet whose axes all have the same order: its
    build ``ADVANCE`` of :func:`_advance` (bound per build) is the only one compiled."""
    for i in prange(st.xi.shape[0]):
        ADVANCE(i, k0, n_steps, 0, dt, worst, clip, wind, tab, st, rec)  # noqa: F821


_KERNELS = {0: serial_and_parallel(_integrate_tick)}
"""The builds (one thread, all cores) of the tick's dynamics, by the order of every
axis (0: mixed orders). numba compiles a build at its first call, so a run compiles
only the builds of its own fleet."""
for _order, _build in ((2, advance_2), (3, advance_3), (4, advance_4)):
    _KERNELS[_order] = serial_and_parallel(with_globals(_integrate_one_order, f"_{_order}", ADVANCE=_build))
PARALLEL_WORK = 20000  # axis-steps per tick from which threads pay for their start-up


def fleet_order(tab) -> int:
    """The order of every axis of the fleet of ``tab``, or 0 if the orders differ."""
    order = tab.order
    if tab.lam.shape[1] == 2:  # no axis has more than two states
        return 2
    low = int(order.min())
    return low if low == int(order.max()) else 0


def integrate_tick(k0, n_steps, dt, worst, clip, wind, tab, st, rec, threads: bool = True):
    """See :func:`_integrate_tick`; large ticks run on all cores (``threads``)."""
    serial, parallel = _KERNELS[fleet_order(tab)]
    kernel = parallel if threads and st.xi.shape[0] * n_steps >= PARALLEL_WORK else serial
    kernel(k0, n_steps, dt, worst, clip, wind, tab, st, rec)


@njit(cache=True)
def count_gauges(gauge, entered, width, hist):
    """Add the W-gauges of the axes that have entered ``S*`` to ``hist`` (bins of
    ``width``; the last bin holds everything beyond)."""
    top = hist.size - 1
    for i in range(gauge.size):
        if entered[i]:
            b = gauge[i] / width
            hist[np.int64(b) if b < top else top] += 1  # far out (even inf or nan): the last bin
