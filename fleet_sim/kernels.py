"""The compiled inner loop of the engine: every axis over the steps between two sample ticks.

Between ticks nothing is decided: each axis follows its plan (first-arc sign until
``plan_ts``, the opposite sign until ``plan_te``, ``u = 0`` after), the
disturbance is given per step (or is the worst-case adversary), and the dynamics
are exact. In eigen-coordinates (``P^-1 B = 1``) every mode obeys
``xi' = lam xi + w`` with ``w = u + d``; a stretch of length ``h`` with constant
``w`` maps ``xi -> e^{lam h} xi + psi(lam, h) w``, ``psi = (e^{lam h} - 1)/lam``.
A step is split where the plan switches the control or the adversary switches.

Written per axis and compiled with numba because it runs for every axis at every
step (see ``benchmarks/engine_bench.py``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from policies._kernels import serial_and_parallel

__all__ = ["integrate_tick", "predict", "estimate_d", "link_changes", "PARALLEL_WORK"]

GAUGE_TOL = 1e-9  # relative tolerance of the W test (floating point)
ENTER_TOL = 1e-12  # relative tolerance of the S* test t* <= t_max (floating point)


@njit(cache=True, error_model="numpy")
def _psi(lam, h):
    if lam == 0.0:
        return h
    return math.expm1(lam * h) / lam


@njit(cache=True, error_model="numpy")
def _control(t, sign, ts, te):
    """Planned control sign at absolute time ``t``."""
    if t >= te:
        return 0.0
    return sign if t < ts else -sign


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
def predict(rows, xi, lam, umax, sign, t_sw, t_end, d, t0, t1, e_span, psi_span):
    """Eigen-states (k, 2) at ``t1`` of the axes ``rows`` from ``xi`` at ``t0`` (s) when
    they follow their plans (``sign``, ``t_sw``, ``t_end``: absolute s) with ``|u| = umax``
    under constant disturbances ``d`` ((k,), input units): the ground station's
    prediction. Arrays over all axes but ``d``; ``e_span``, ``psi_span`` (N, 2):
    ``e^{lam (t1 - t0)}`` and ``psi(lam, t1 - t0)``."""
    out = np.empty((rows.size, 2))
    for k in range(rows.size):
        r = rows[k]
        for i in range(2):
            out[k, i] = _follow(xi[r, i], lam[r, i], umax[r], sign[r], t_sw[r], t_end[r], d[k], t0, t1,
                                e_span[r, i], psi_span[r, i])
    return out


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
        r = rows[k]
        if abs(gs_t[r] - (t0 - Ts)) < 1e-9 * Ts:
            e = 0.0
            for i in range(2):
                nominal = _follow(gs_xi[r, i], lam[r, i], umax[r], sign[r], t_sw[r], t_end[r], 0.0, t0 - Ts, t0,
                                  e_Ts[r, i], psi_Ts[r, i])
                e += psi_Ts[r, i] * (xi[r, i] - nominal)
            d[k] = min(max(e / psi_sq[r], -dmax[r]), dmax[r])
    return d


@njit(cache=True, error_model="numpy")
def _adversary(t, sign, ts, te, dmax, flip, sign0):
    """Worst-case disturbance: f_d* along the plan, the tight off signal after it."""
    c = _control(t, sign, ts, te)
    if c != 0.0:
        return -dmax * c
    return dmax * (sign0 if t - te < flip else -sign0)


def _integrate_tick(xi, lam, E, F, P, umax, dmax, plan_sign, plan_ts, plan_te,
                   k0, n_steps, dt, worst, wind, drone_of, wind_comp, wind_gain, clipped, wc_flip, wc_sign0,
                   inv_scale, box, entered, on, trigger, threshold,
                   gauge, max_gauge, excursions, time_outside, worst_excess, effort, outside_prev,
                   rec_slot, rec_index, rec_x):
    """Advance all ``N`` axes ``n_steps`` steps from step ``k0`` (in place).

    Axes are independent between ticks, so they run in parallel threads, each
    axis through all the steps; results do not depend on the number of threads.

    Parameters (arrays over axes have leading dimension ``N``)
    ----------
    xi : (N, 2) eigen-coordinates, updated.
    lam, E, F : (N, 2) eigenvalues (1/s), ``e^{lam dt}``, ``psi(lam, dt)``.
    P : (N, 2, 2) ``x = P xi``.
    umax, dmax : (N,) bounds.
    plan_sign, plan_ts, plan_te : (N,) the plans (absolute times, s).
    wind : (n_steps, drones, 3) wind velocity per step (m/s, NED; unused when ``worst``);
        axis ``i`` feels ``d = wind_gain[i] * wind[j, drone_of[i], wind_comp[i]]``,
        clipped to ``±dmax`` (``clipped[i]`` counts the steps where that happened).
    wc_flip, wc_sign0 : (N,) the off-phase adversary (see ``Engine``).
    inv_scale : (N, 2), box : (N,) the W-gauge (ellipse or box).
    entered : (N,) bool, axis has entered S* (violations count from then).
    on, trigger, threshold : (N,) event-triggered onboard test; ``threshold`` inf
        disables it. ``trigger`` gets the first time the gauge reached it.
    gauge ... outside_prev : metrics, updated.
    rec_slot : (N,) column of the axis in ``rec_x`` (-1: not recorded);
    rec_index : (n_steps,) row of ``rec_x`` for the state after each step (-1: none).
    """
    N = xi.shape[0]
    for i in prange(N):
        s, ts, te = plan_sign[i], plan_ts[i], plan_te[i]
        a0, a1 = xi[i, 0], xi[i, 1]
        l0, l1 = lam[i, 0], lam[i, 1]
        E0, E1, F0, F1 = E[i, 0], E[i, 1], F[i, 0], F[i, 1]
        p00, p01, p10, p11 = P[i, 0, 0], P[i, 0, 1], P[i, 1, 0], P[i, 1, 1]
        s0, s1 = inv_scale[i, 0], inv_scale[i, 1]
        um, dm, flip, sign0 = umax[i], dmax[i], wc_flip[i], wc_sign0[i]
        g = gauge[i]
        drone, comp, gain = drone_of[i], wind_comp[i], wind_gain[i]
        # per-axis state in locals (written back once): the same operations in the same order
        is_box, has_entered, is_on, thr, slot = box[i], entered[i], on[i], threshold[i], rec_slot[i]
        n_clip, eff, top, n_out, t_out, excess, was_out, trig = (
            clipped[i], effort[i], max_gauge[i], excursions[i], time_outside[i], worst_excess[i],
            outside_prev[i], trigger[i])
        for j in range(n_steps):
            t = (k0 + j) * dt
            tau_s, tau_e = ts - t, te - t
            tau_w = te + flip - t if worst else -1.0
            d_wind = 0.0
            if not worst:
                d_wind = gain * wind[j, drone, comp]
                if d_wind > dm:
                    d_wind = dm
                    n_clip += 1
                elif d_wind < -dm:
                    d_wind = -dm
                    n_clip += 1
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
            eff += um * min(max(tau_e, 0.0), dt)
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
            if slot >= 0 and rec_index[j] >= 0:
                rec_x[rec_index[j], slot, 0] = x0
                rec_x[rec_index[j], slot, 1] = x1
        xi[i, 0], xi[i, 1] = a0, a1
        gauge[i] = g
        clipped[i], effort[i], max_gauge[i], excursions[i] = n_clip, eff, top, n_out
        time_outside[i], worst_excess[i], outside_prev[i], trigger[i] = t_out, excess, was_out, trig


_serial, _parallel = serial_and_parallel(_integrate_tick)
PARALLEL_WORK = 20000  # axis-steps per tick from which threads pay for their start-up


def integrate_tick(xi, *args):
    """See :func:`_integrate_tick`; large ticks run on all cores."""
    n_steps = args[10]
    kernel = _parallel if xi.shape[0] * n_steps >= PARALLEL_WORK else _serial
    kernel(xi, *args)


@njit(cache=True)
def link_changes(on, link_on, phase_start, t0, S):
    """Links to switch, from the axes' phases (a drone's link is on while any of its
    ``S`` axes is; axes stored drone by drone).

    Returns ``want`` (D,) the links that should be on; ``started`` (drones whose
    link is off with an axis on) with ``first``, the earliest switch-on of their
    on-axes but at most ``t0`` (s); ``stopped`` (link on, no axis on) with
    ``last``, the latest switch-off of their axes (s).
    """
    D = link_on.size
    want = np.zeros(D, dtype=np.bool_)
    started, stopped = np.empty(D, dtype=np.int64), np.empty(D, dtype=np.int64)
    first, last = np.empty(D), np.empty(D)
    n_start = n_stop = 0
    for d in range(D):
        any_on = False
        lo, hi = math.inf, -math.inf
        for i in range(d * S, (d + 1) * S):
            if on[i]:
                any_on = True
                lo = min(lo, phase_start[i])
            else:
                hi = max(hi, phase_start[i])
        want[d] = any_on
        if any_on and not link_on[d]:
            started[n_start], first[n_start] = d, min(lo, t0)
            n_start += 1
        elif link_on[d] and not any_on:
            stopped[n_stop], last[n_stop] = d, hi
            n_stop += 1
    return want, started[:n_start], first[:n_start], stopped[:n_stop], last[:n_stop]


@njit(cache=True)
def settle_plans(rows, sign, t_switch, t_go, Ts, t_max_used, entered, t_apply):
    """Read fresh plans of the axes ``rows`` ((k,) arrays, changed in place).

    A plan past the horizon (``t_go = inf`` with a sign: in ``X_0`` but far) keeps
    its first arc until the next sample; outside ``X_0`` (no sign) the control is 0
    (Lemma 12: nothing brings it back). An axis whose min-max time is within
    ``t_max_used`` has entered ``S*`` (``entered`` is set, over all axes). Then the
    switch and arrival times become absolute (``t_apply`` + relative, s).

    Returns
    -------
    gone, final, switch, arrive : (k,) bool
        Outside ``X_0``; the plan arrives before the next command (``Ts``, s); it
        switches, or arrives with a control to stop, between two samples.
    """
    k = rows.size
    gone, final = np.zeros(k, dtype=np.bool_), np.zeros(k, dtype=np.bool_)
    switch, arrive = np.zeros(k, dtype=np.bool_), np.zeros(k, dtype=np.bool_)
    for j in range(k):
        if not math.isfinite(t_go[j]):
            if sign[j] != 0.0:
                t_switch[j] = t_go[j] = 1.000001 * Ts
            else:
                gone[j] = True
                sign[j] = t_switch[j] = t_go[j] = 0.0
        if t_go[j] <= t_max_used[rows[j]] * (1 + ENTER_TOL):
            entered[rows[j]] = True
        final[j] = t_go[j] <= Ts * (1 + 1e-9)
        switch[j] = t_switch[j] > 0 and t_switch[j] < t_go[j] and t_switch[j] < Ts
        arrive[j] = final[j] and t_go[j] > 0
        t_switch[j] = t_apply + t_switch[j]
        t_go[j] = t_apply + t_go[j]
    return gone, final, switch, arrive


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
        plan_sign[r], plan_ts[r], plan_te[r] = sign[j], t_switch[j], t_end[j]
        if final[j] and off_time[r] > 0:
            ends[n], starts[n], stops[n] = r, phase_start[r], t_end[j]
            n += 1
            entered[r] = True
            on[r] = False
            phase_start[r] = t_end[j]
            off_until[r] = t_end[j] + off_time[r]
    return ends[:n], starts[:n], stops[:n]


@njit(cache=True)
def waking_axes(on, off_until, trigger, turn_on, link_on, together, t0, S, phase_start):
    """Axes that switch on at the tick ``t0`` (s), and when (s, at most ``t0``): off
    axes whose off-time is over, whose onboard trigger fired or that the policy
    turns on (``turn_on``); with ``together``, all off axes of a drone whose link
    starts now. Arrays over all axes (``link_on`` over drones)."""
    rows = np.empty(on.size, dtype=np.int64)
    at = np.empty(on.size)
    due = np.empty(S, dtype=np.bool_)
    n = 0
    for d in range(link_on.size):
        starting = False
        for s in range(S):
            i = d * S + s
            due[s] = not on[i] and (min(off_until[i], trigger[i]) <= t0 + 1e-12 or turn_on[i])
            starting = starting or due[s]
        starting = starting and together and not link_on[d]
        for s in range(S):
            i = d * S + s
            if due[s] or (starting and not on[i]):
                rows[n] = i
                at[n] = min(max(min(off_until[i], trigger[i]), phase_start[i]), t0)
                n += 1
    return rows[:n], at[:n]


@njit(cache=True)
def wake_rows(rows, at, on, phase_start, off_until, trigger):
    """Switch the axes ``rows`` on at the times ``at`` (s); returns when their off-phase began (s)."""
    began = np.empty(rows.size)
    for j in range(rows.size):
        r = rows[j]
        began[j] = phase_start[r]
        on[r] = True
        phase_start[r] = at[j]
        off_until[r] = math.inf
        trigger[r] = math.inf
    return began


@njit(cache=True)
def count_gauges(gauge, entered, width, hist):
    """Add the W-gauges of the axes that have entered ``S*`` to ``hist`` (bins of
    ``width``; the last bin holds everything beyond)."""
    top = hist.size - 1
    for i in range(gauge.size):
        if entered[i]:
            hist[min(np.int64(gauge[i] / width), top)] += 1
