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

__all__ = ["integrate_tick", "predict", "link_changes", "PARALLEL_WORK"]

GAUGE_TOL = 1e-9  # relative tolerance of the W test (floating point)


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
def predict(xi, lam, umax, sign, t_sw, t_end, d, t0, t1):
    """Eigen-states (k, 2) at ``t1`` of axes at ``xi`` (k, 2) at ``t0`` (s) that follow
    the plans (``sign``, ``t_sw``, ``t_end``: absolute s) with ``|u| = umax`` under a
    constant disturbance ``d`` (input units); the ground station's prediction."""
    out = np.empty_like(xi)
    span = t1 - t0
    for k in range(xi.shape[0]):
        a = min(max(t_sw[k] - t0, 0.0), span)
        b = min(max(t_end[k] - t0, 0.0), span)
        if b < a:
            a, b = b, a
        for i in range(2):
            lam_i = lam[k, i]
            x = math.exp(lam_i * span) * xi[k, i]
            lo = 0.0
            for hi in (a, b, span):
                if hi > lo:
                    v = umax[k] * _control(t0 + 0.5 * (lo + hi), sign[k], t_sw[k], t_end[k]) + d[k]
                    x += v * math.exp(lam_i * (span - hi)) * _psi(lam_i, hi - lo)
                lo = max(lo, hi)
            out[k, i] = x
    return out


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
