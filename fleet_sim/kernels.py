"""The compiled primitives of the engine, written once per axis or per drone.

Both ways of running a tick use them: the tick phases of :mod:`fleet_sim.phases`
call their array wrappers (a loop over the rows they are given), and the fused
pass of :mod:`fleet_sim.fused` calls the per-axis and per-drone functions inside
one compiled loop over many ticks. So there is one implementation of each rule.

Between ticks nothing is decided: each axis follows its plan (first-arc sign until
``plan_ts``, the opposite sign until ``plan_te``, ``u = 0`` after), the
disturbance is given per step (or is the worst-case adversary), and the dynamics
are exact. In eigen-coordinates (``P^-1 B = 1``) every mode obeys
``xi' = lam xi + w`` with ``w = u + d``; a stretch of length ``h`` with constant
``w`` maps ``xi -> e^{lam h} xi + psi(lam, h) w``, ``psi = (e^{lam h} - 1)/lam``.
A step is split where the plan switches the control or the adversary switches.

The arrays of every axis and drone are the fields of :class:`fleet_sim.state.FleetState`
(``st``) and :class:`fleet_sim.state.AxisTable` (``tab``, constants); axes are stored
drone by drone (axis ``i`` is slot ``i % S`` of drone ``i // S``). Times in s.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from policies._kernels import _plan_one, serial_and_parallel
from policies.link import wants_off, wants_on

__all__ = ["integrate_tick", "predict", "estimate_d", "link_changes", "PARALLEL_WORK", "GAUGE_TOL", "ENTER_TOL",
           "EXACT", "AT_SAMPLES", "PLAN"]

GAUGE_TOL = 1e-9  # relative tolerance of the W test (floating point)
ENTER_TOL = 1e-12  # relative tolerance of the S* test t* <= t_max (floating point)
FINAL_TOL = 1e-9  # relative tolerance of "the plan arrives before the next command"
WAKE_TOL = 1e-12  # s: an off-time that ends this close after a tick ends at it
PHASE_OFF, PHASE_ON = 0, 1


@njit(cache=True, error_model="numpy")
def _psi(lam, h):
    if lam == 0.0:
        return h
    return math.expm1(lam * h) / lam


@njit(cache=True, error_model="numpy")
def _control(t, sign, ts, te):
    """Planned control sign at absolute time ``t`` (``u = umax`` times it; a linear law's
    level ``u / umax`` in ``[-1, 1]`` with ``ts = te = inf``, held until the next command)."""
    if t >= te:
        return 0.0
    return sign if t < ts else -sign


@njit(cache=True)
def state_of(P, r, xi0, xi1):
    """``x = P[r] xi`` of one 2-state axis (the rounding of :meth:`AxisBatch.rows_state`)."""
    x0 = 0.0
    x0 += P[r, 0, 0] * xi0
    x0 += P[r, 0, 1] * xi1
    x1 = 0.0
    x1 += P[r, 1, 0] * xi0
    x1 += P[r, 1, 1] * xi1
    return x0, x1


# ---------------------------------------------------------------------------- the ground station
@njit(cache=True, error_model="numpy")
def _follow(x, lam, umax, sign, t_sw, t_end, d, t0, t1, e_span, psi_span):
    """Eigen-mode ``x`` (eigenvalue ``lam``, 1/s) carried from ``t0`` to ``t1`` (s) along
    the plan (``sign``, ``t_sw``, ``t_end``: absolute s) with ``|u| = umax``, under a
    constant disturbance ``d``: exact, in up to three stretches of constant input.
    ``e_span``, ``psi_span``: ``e^{lam (t1 - t0)}`` and ``psi(lam, t1 - t0)``."""
    span = t1 - t0
    a = min(max(t_sw - t0, 0.0), span)
    b = min(max(t_end - t0, 0.0), span)
    if b < a:
        a, b = b, a
    if a >= span:  # the control does not change in the span (the usual case)
        return e_span * x + (umax * _control(t0 + 0.5 * span, sign, t_sw, t_end) + d) * psi_span
    out = e_span * x
    lo = 0.0
    for hi in (a, b, span):
        if hi > lo:
            v = umax * _control(t0 + 0.5 * (lo + hi), sign, t_sw, t_end) + d
            out += v * math.exp(lam * (span - hi)) * _psi(lam, hi - lo)
        lo = max(lo, hi)
    return out


@njit(cache=True, error_model="numpy")
def predict_one(r, xi, lam, umax, sign, t_sw, t_end, d, t0, t1, e_span, psi_span):
    """Eigen-state of axis ``r`` at ``t1`` from ``xi[r]`` at ``t0`` along its plan under the
    constant disturbance ``d`` (see :func:`predict`)."""
    p0 = _follow(xi[r, 0], lam[r, 0], umax[r], sign[r], t_sw[r], t_end[r], d, t0, t1, e_span[r, 0],
                 psi_span[r, 0])
    p1 = _follow(xi[r, 1], lam[r, 1], umax[r], sign[r], t_sw[r], t_end[r], d, t0, t1, e_span[r, 1],
                 psi_span[r, 1])
    return p0, p1


@njit(cache=True, error_model="numpy")
def predict(rows, xi, lam, umax, sign, t_sw, t_end, d, t0, t1, e_span, psi_span):
    """Eigen-states (k, 2) at ``t1`` of the axes ``rows`` from ``xi`` at ``t0`` (s) when
    they follow their plans (``sign``, ``t_sw``, ``t_end``: absolute s) with ``|u| = umax``
    under constant disturbances ``d`` ((k,), input units): the ground station's
    prediction. Arrays over all axes but ``d``; ``e_span``, ``psi_span`` (N, 2):
    ``e^{lam (t1 - t0)}`` and ``psi(lam, t1 - t0)``."""
    out = np.empty((rows.size, 2))
    for k in range(rows.size):
        out[k, 0], out[k, 1] = predict_one(rows[k], xi, lam, umax, sign, t_sw, t_end, d[k], t0, t1,
                                           e_span, psi_span)
    return out


@njit(cache=True, error_model="numpy")
def estimate_d_one(r, xi, gs_xi, gs_t, lam, umax, dmax, sign, t_sw, t_end, e_Ts, psi_Ts, psi_sq, t0, Ts):
    """The ground station's disturbance estimate of axis ``r`` (see :func:`estimate_d`)."""
    if abs(gs_t[r] - (t0 - Ts)) < 1e-9 * Ts:
        e = 0.0
        for i in range(2):
            nominal = _follow(gs_xi[r, i], lam[r, i], umax[r], sign[r], t_sw[r], t_end[r], 0.0, t0 - Ts, t0,
                              e_Ts[r, i], psi_Ts[r, i])
            e += psi_Ts[r, i] * (xi[r, i] - nominal)
        return min(max(e / psi_sq[r], -dmax[r]), dmax[r])
    return 0.0


@njit(cache=True, error_model="numpy")
def estimate_d(rows, xi, gs_xi, gs_t, lam, umax, dmax, sign, t_sw, t_end, e_Ts, psi_Ts, psi_sq, t0, Ts):
    """The ground station's estimate of a constant disturbance on the axes ``rows``
    (input units, (k,)): the least-squares ``d``, clipped to ``dmax``, that explains how
    each eigen-state moved from its sample ``gs_xi`` one period ``Ts`` before (at
    ``gs_t``) to ``xi`` now (``t0``, s) under the plan then running (``sign``,
    ``t_sw``, ``t_end``); 0 without such a sample. Arrays over all axes; ``e_Ts``,
    ``psi_Ts`` (N, 2): ``e^{lam Ts}`` and the response to a unit ``d`` over ``Ts``;
    ``psi_sq`` the squared norm of the latter."""
    d = np.zeros(rows.size)
    for k in range(rows.size):
        d[k] = estimate_d_one(rows[k], xi, gs_xi, gs_t, lam, umax, dmax, sign, t_sw, t_end, e_Ts, psi_Ts,
                              psi_sq, t0, Ts)
    return d


@njit(cache=True, error_model="numpy")
def plan_one(model, x0, x1, Z, la, lb, orient, span):
    """(sign, t_switch, t_go) of one state ``(x0, x1)`` of plan model ``model``
    (the arrays of :class:`policies.time_optimal.PlanTable`)."""
    za = Z[model, 0, 0] * x0 + Z[model, 0, 1] * x1
    zb = Z[model, 1, 0] * x0 + Z[model, 1, 1] * x1
    return _plan_one(za, zb, la[model], lb[model], orient[model], span[model])


EXACT, AT_SAMPLES, PLAN = 0, 1, 2
"""How plans travel (``[channel] commands``): a frame at each switch and arrival too;
switch and arrival at the next sample tick; the whole plan in one frame."""


@njit(cache=True)
def _next_tick(t, Ts):
    """``t`` (s after a command acts, >= 0) rounded up to the tick grid: when a switch
    or an arrival at ``t`` takes effect with commands at the sample ticks only."""
    if t <= 0.0:
        return 0.0
    return math.ceil(t / Ts - FINAL_TOL) * Ts


@njit(cache=True)
def settle_one(r, sign, t_switch, t_go, Ts, t_max_used, entered, t_apply, mode):
    """Read a fresh plan of axis ``r`` (see :func:`settle_plans`); returns
    ``(sign, t_switch, t_go, gone, final, switch, arrive)`` with absolute times."""
    gone = False
    far = not math.isfinite(t_go)
    if far:
        if sign != 0.0:
            t_switch = t_go = 1.000001 * Ts
        else:
            gone = True
            sign = t_switch = t_go = 0.0
    if t_go <= t_max_used[r] * (1 + ENTER_TOL):
        entered[r] = True
    final = t_go <= Ts * (1 + FINAL_TOL)
    switch = mode == EXACT and t_switch > 0 and t_switch < t_go and t_switch < Ts
    arrive = mode == EXACT and final and t_go > 0
    if mode == AT_SAMPLES and not far:
        t_switch = _next_tick(t_switch, Ts)
        t_go = _next_tick(t_go, Ts)
    return sign, t_apply + t_switch, t_apply + t_go, gone, final, switch, arrive


@njit(cache=True)
def settle_plans(rows, sign, t_switch, t_go, Ts, t_max_used, entered, t_apply, mode):
    """Read fresh plans of the axes ``rows`` ((k,) arrays, changed in place).

    A plan past the horizon (``t_go = inf`` with a sign: in ``X_0`` but far) keeps
    its first arc until the next sample; outside ``X_0`` (no sign) the control is 0
    (Lemma 12: nothing brings it back). An axis whose min-max time is within
    ``t_max_used`` has entered ``S*`` (``entered`` is set, over all axes). With
    ``mode = AT_SAMPLES`` the switch and the arrival move to the next sample tick
    (multiples of ``Ts`` after ``t_apply``). Then the switch and arrival times become
    absolute (``t_apply`` + relative, s).

    Returns
    -------
    gone, final, switch, arrive : (k,) bool
        Outside ``X_0``; the plan arrives before the next command (``Ts``, s); with
        ``mode = EXACT``, it switches, or arrives with a control to stop, between two
        samples (its own command frame).
    """
    k = rows.size
    gone, final = np.zeros(k, dtype=np.bool_), np.zeros(k, dtype=np.bool_)
    switch, arrive = np.zeros(k, dtype=np.bool_), np.zeros(k, dtype=np.bool_)
    for j in range(k):
        sign[j], t_switch[j], t_go[j], gone[j], final[j], switch[j], arrive[j] = settle_one(
            rows[j], sign[j], t_switch[j], t_go[j], Ts, t_max_used, entered, t_apply, mode)
    return gone, final, switch, arrive


# ---------------------------------------------------------------------------- plans taking effect
@njit(cache=True)
def install_one(r, sign, t_switch, t_end, final, off_time, plan_sign, plan_ts, plan_te, entered, on,
                phase_start, off_until):
    """A plan (absolute times, s) takes effect on axis ``r``; returns True when its
    on-phase ends at the plan's arrival (``final``, with an off-time), the off-time
    starting there (see :func:`install_plans`)."""
    plan_sign[r], plan_ts[r], plan_te[r] = sign, t_switch, t_end
    if final and off_time[r] > 0:
        entered[r] = True
        on[r] = False
        phase_start[r] = t_end
        off_until[r] = t_end + off_time[r]
        return True
    return False


@njit(cache=True)
def install_plans(rows, sign, t_switch, t_end, final, off_time, plan_sign, plan_ts, plan_te, entered, on,
                  phase_start, off_until):
    """Plans (absolute times, s) take effect on the axes ``rows``; an on-phase whose
    plan arrives before the next command (``final``, with an off-time) ends at the
    arrival, and its off-time starts there (arrays over all axes changed in place).

    Returns the rows whose on-phase ended, with its start and end (s).
    """
    ends = np.empty(rows.size, dtype=np.int64)
    starts, stops = np.empty(rows.size), np.empty(rows.size)
    n = 0
    for j in range(rows.size):
        r = rows[j]
        began = phase_start[r]
        if install_one(r, sign[j], t_switch[j], t_end[j], final[j], off_time, plan_sign, plan_ts, plan_te,
                       entered, on, phase_start, off_until):
            ends[n], starts[n], stops[n] = r, began, t_end[j]
            n += 1
    return ends[:n], starts[:n], stops[:n]


# ---------------------------------------------------------------------------- the link policy
@njit(cache=True)
def _due(i, t0, on, off_until, trigger, gauge, rule):
    """Does the off axis ``i`` switch on at the tick ``t0`` (s): its off-time is over, its
    onboard trigger fired, or the policy (``rule``, a :class:`policies.link.LinkRule`) says so?"""
    return not on[i] and (min(off_until[i], trigger[i]) <= t0 + WAKE_TOL or wants_on(
        t0, gauge[i], rule.threshold[i], rule.window_phase[i], rule.window_on, rule.window_period))


@njit(cache=True)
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
    n = 0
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


@njit(cache=True)
def wake_one(r, at, on, phase_start, off_until, trigger):
    """Switch axis ``r`` on at ``at`` (s); returns when its off-phase began (s)."""
    began = phase_start[r]
    on[r] = True
    phase_start[r] = at
    off_until[r] = math.inf
    trigger[r] = math.inf
    return began


@njit(cache=True)
def wake_rows(rows, at, on, phase_start, off_until, trigger):
    """Switch the axes ``rows`` on at the times ``at`` (s); returns when their off-phase began (s)."""
    began = np.empty(rows.size)
    for j in range(rows.size):
        began[j] = wake_one(rows[j], at[j], on, phase_start, off_until, trigger)
    return began


@njit(cache=True)
def link_change(d, S, on, link_on, phase_start, link_start, t0):
    """Does drone ``d``'s link switch? A link is on while any of its ``S`` axes is.

    Returns ``(change, at, since)``: ``+1`` when it starts (at the earliest switch-on of
    its on-axes, not before the last stop, at most ``t0``), ``-1`` when it stops (at
    the latest switch-off of its axes, ``since`` its start), ``0`` (and ``nan``)
    otherwise. ``link_on[d]`` and ``link_start[d]`` (the start while on, the last stop
    while off) are updated. A plan's arrival, where its on-phase ends, can lie up to a
    period ahead, and an axis of the drone can wake before it: its link then starts
    again when the last one stops, not before.
    """
    any_on = False
    lo, hi = math.inf, -math.inf
    for i in range(d * S, (d + 1) * S):
        if on[i]:
            any_on = True
            lo = min(lo, phase_start[i])
        else:
            hi = max(hi, phase_start[i])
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
def link_changes(on, link_on, phase_start, link_start, t0, S):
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
        change, at, begun = link_change(d, S, on, link_on, phase_start, link_start, t0)
        if change > 0:
            started[n_start], first[n_start] = d, at
            n_start += 1
        elif change < 0:
            stopped[n_stop], since[n_stop], last[n_stop] = d, begun, at
            n_stop += 1
    return started[:n_start], first[:n_start], stopped[:n_stop], since[:n_stop], last[:n_stop]


# ---------------------------------------------------------------------------- dynamics
@njit(cache=True, error_model="numpy")
def _adversary(t, sign, ts, te, dmax, flip, sign0):
    """Worst-case disturbance: f_d* along the plan, the tight off signal after it."""
    c = _control(t, sign, ts, te)
    if c != 0.0:  # -dmax sign(u): a linear law's level is a fraction of umax
        return -dmax if c > 0.0 else dmax
    return dmax * (sign0 if t - te < flip else -sign0)


@njit(cache=True, error_model="numpy")
def advance_axis(i, k0, n_steps, j0, dt, worst, clip, wind, tab, st, rec):
    """Advance axis ``i`` ``n_steps`` steps from step ``k0`` (in place), with its metrics.

    ``wind`` (steps, drones, 3): wind velocity (m/s, NED) whose row ``j0 + j`` is step
    ``k0 + j`` (unused when ``worst``); axis ``i`` feels ``d = wind_gain[i] *
    wind[., drone_of[i], wind_comp[i]]``, clipped to ``±dmax`` with ``clip``
    (``st.beyond[i]`` counts the steps where ``|d| > dmax``). ``tab``, ``st``: see the
    module docstring; ``rec``: the recording (:class:`fleet_sim.records.Recording`'s
    arrays) whose ``index[j0 + j]`` is the row of the state after step ``k0 + j`` (-1: none).
    """
    s, ts, te = st.plan_sign[i], st.plan_ts[i], st.plan_te[i]
    a0, a1 = st.xi[i, 0], st.xi[i, 1]
    l0, l1 = tab.lam[i, 0], tab.lam[i, 1]
    E0, E1, F0, F1 = tab.E[i, 0], tab.E[i, 1], tab.F[i, 0], tab.F[i, 1]
    p00, p01, p10, p11 = tab.P[i, 0, 0], tab.P[i, 0, 1], tab.P[i, 1, 0], tab.P[i, 1, 1]
    s0, s1 = tab.inv_scale[i, 0], tab.inv_scale[i, 1]
    um, dm, flip, sign0 = tab.umax[i], tab.dmax[i], tab.wc_flip[i], tab.wc_sign0[i]
    g = st.gauge[i]
    drone, comp, gain = tab.drone_of[i], tab.wind_comp[i], tab.wind_gain[i]
    # per-axis state in locals (written back once)
    is_box, has_entered, is_on, thr, slot = tab.box[i], st.entered[i], st.on[i], tab.threshold[i], rec.slot[i]
    n_beyond, eff, top, n_out, t_out, excess, was_out, trig = (
        st.beyond[i], st.effort[i], st.max_gauge[i], st.excursions[i], st.time_outside[i], st.worst_excess[i],
        st.outside_prev[i], st.trigger[i])
    for j in range(n_steps):
        t = (k0 + j) * dt
        tau_s, tau_e = ts - t, te - t
        tau_w = te + flip - t if worst else -1.0
        d_wind = 0.0
        if not worst:
            d_wind = gain * wind[j0 + j, drone, comp]
            if d_wind > dm:
                n_beyond += 1
                if clip:
                    d_wind = dm
            elif d_wind < -dm:
                n_beyond += 1
                if clip:
                    d_wind = -dm
        if not ((0.0 < tau_s < dt) or (0.0 < tau_e < dt) or (0.0 < tau_w < dt)):
            c = _control(t, s, ts, te)
            d = _adversary(t, s, ts, te, dm, flip, sign0) if worst else d_wind
            w = um * c + d
            a0 = E0 * a0 + F0 * w
            a1 = E1 * a1 + F1 * w
        else:  # split the step where the control or the adversary switches
            c1 = min(max(tau_s, 0.0), dt)
            c2 = min(max(tau_e, 0.0), dt)
            c3 = min(max(tau_w, 0.0), dt) if worst else 0.0
            if c1 > c2:  # sort the three cuts
                c1, c2 = c2, c1
            if c2 > c3:
                c2, c3 = c3, c2
            if c1 > c2:
                c1, c2 = c2, c1
            lo = 0.0
            for hi in (c1, c2, c3, dt):
                h = hi - lo
                if h > 0.0:
                    mid = t + 0.5 * (lo + hi)
                    c = _control(mid, s, ts, te)
                    d = _adversary(mid, s, ts, te, dm, flip, sign0) if worst else d_wind
                    w = um * c + d
                    a0 = math.exp(l0 * h) * a0 + _psi(l0, h) * w
                    a1 = math.exp(l1 * h) * a1 + _psi(l1, h) * w
                lo = hi
        eff += um * abs(s) * min(max(tau_e, 0.0), dt)
        x0 = p00 * a0 + p01 * a1
        x1 = p10 * a0 + p11 * a1
        y0 = abs(x0 * s0)
        y1 = abs(x1 * s1)
        g = max(y0, y1) if is_box else math.sqrt(y0 * y0 + y1 * y1)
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
                t_mid = t
                rec.x[row, slot, 0] = x0
                rec.x[row, slot, 1] = x1
                rec.u[row, slot] = um * _control(t_mid, s, ts, te)
                rec.d[row, slot] = _adversary(t_mid, s, ts, te, dm, flip, sign0) if worst else d_wind
                rec.on[row, slot] = is_on
    st.xi[i, 0], st.xi[i, 1] = a0, a1
    st.gauge[i] = g
    st.beyond[i], st.effort[i], st.max_gauge[i], st.excursions[i] = n_beyond, eff, top, n_out
    st.time_outside[i], st.worst_excess[i], st.outside_prev[i], st.trigger[i] = t_out, excess, was_out, trig


def _integrate_tick(k0, n_steps, dt, worst, clip, wind, tab, st, rec):
    """Advance all axes ``n_steps`` steps from step ``k0`` (in place; see :func:`advance_axis`).

    Axes are independent between ticks, so they run in parallel threads, each axis
    through all the steps; results do not depend on the number of threads.
    """
    for i in prange(st.xi.shape[0]):
        advance_axis(i, k0, n_steps, 0, dt, worst, clip, wind, tab, st, rec)


_serial, _parallel = serial_and_parallel(_integrate_tick)
PARALLEL_WORK = 20000  # axis-steps per tick from which threads pay for their start-up


def integrate_tick(k0, n_steps, dt, worst, clip, wind, tab, st, rec, threads: bool = True):
    """See :func:`_integrate_tick`; large ticks run on all cores (``threads``)."""
    kernel = _parallel if threads and st.xi.shape[0] * n_steps >= PARALLEL_WORK else _serial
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
