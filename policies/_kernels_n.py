"""Compiled (numba) kernels of the min-max feedback for axes of order n >= 3.

The mathematics is in :mod:`policies.time_optimal`; here it is written once, per
state, for any order, and compiled. States are in normalised eigen-coordinates
``zeta = P^-1 x / v_max`` with the eigenvalues ``lam`` ascending, times in s.

A *level* ``k`` is the subsystem of the modes ``k, ..., n-1`` (order ``m = n - k``);
level 0 is the axis itself and level ``n - 2`` is solved by the order-2 kernel of
:mod:`policies._kernels`. A plan of level ``k`` is a sign ``s`` and ``m`` times
``t_1 <= ... <= t_{m-1} <= t_m = T`` (switches, then the arrival); unused switches
are padded with ``T``. It brings the level's state to its origin when

    s zeta_i = sum_j a_j phi_i(t_j),   a_j = 2 (-1)^j (j < m),   a_m = (-1)^m,

``phi_i(t) = (1 - e^{-lam_i t}) / lam_i``. A stable mode's equation is multiplied by
``e^{lam_i T}`` (then every term is bounded by ``1 / |lam_i|``: the plan may be long).

Cold start: the state is a single arc (``M_1``), or on the switching surface
``M_{m-1}`` of the paper, to rounding: then that plan. Else the surface, the graph over the
modes ``k+1, ...`` of the coordinate ``k`` that the order-(m-1) plan of those modes
produces (evaluated online, one lower-order plan), gives the first arc's sign by its
side, and Newton's method on the ``m`` equations starts from the sub-plan with a short
arc added. Should Newton fail, the first arc is followed to where it meets the surface,
the one root of the vertical offset ``D(t)`` along it (Newton with the surface's exact
slope, in a bracket, bisection as the safeguard). Warm start: Newton from a given plan.
Of two valid plans within the residual accepted, the shorter is the min-max one; near a
face of fewer switches the min-max time is only Hoelder-continuous, which is why a state
on a face (to rounding) takes the face's plan rather than Newton's (see
:func:`_plan_level`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import prange

from ._kernels import _plan_one, njit, serial_and_parallel, with_globals

__all__ = ["plan_n_array", "OUTSIDE", "PLANNED", "FAR"]

OUTSIDE, PLANNED, FAR = 0, 1, 2  # status: outside X_0; planned; in X_0 but beyond the horizon
_SOLVE_TOL = 1e-15  # Newton stops when the largest relative residual is below this (or stalls)
_ACCEPT = 1e-13  # ... and accepts a plan whose residual is below this
_EPS = 2.220446049250313e-16  # double precision


@njit
def _coef(j, m):
    """``a_j`` (``j = 1 .. m``) of a plan of ``m`` arcs."""
    if j == m:
        return 1.0 if m % 2 == 0 else -1.0
    return 2.0 if j % 2 == 0 else -2.0


@njit
def _orient(m):
    """Side of ``M_{m-1}`` on which the first arc is ``+1``: ``sign(zeta_k - G) = _orient(m)``."""
    return 1.0 if m % 2 == 0 else -1.0


@njit
def _term(li, t, T):
    """``phi_i(t)``, times ``e^{lam_i T}`` for a stable mode (then at most ``1 / |lam_i|``)."""
    if li == 0.0:
        return t
    if li < 0.0:
        return math.exp(li * (T - t)) * math.expm1(li * t) / li
    return -math.expm1(-li * t) / li


@njit
def _slope(li, t, T):
    """``d _term / dt`` at fixed ``T``: ``e^{-lam_i t}`` (times ``e^{lam_i T}`` when stable)."""
    if li < 0.0:
        return math.exp(li * (T - t))
    return math.exp(-li * t)


@njit
def _residual(z, lam, k, s, t, F, J, scale):
    """Residual ``F`` (m,), Jacobian ``J`` (m, m) and term sizes ``scale`` of the plan
    ``(s, t)`` of level ``k``; returns the largest relative residual ``|F_r| / scale_r``.

    One or two transcendental calls per term (this is the hot loop of Newton).
    """
    n = lam.shape[0]
    m = n - k
    T = t[m - 1]
    worst = 0.0
    for r in range(m):
        li = lam[k + r]
        if li < 0.0:  # the equation times e^{lam T}: terms e^{lam (T - t_q)} expm1(lam t_q) / lam
            em_T = math.expm1(li * T)
            acc = -s * z[k + r] * math.exp(li * T)  # not 1 + em_T: that is 0 for lam T < -37
            size = abs(acc)
            for q in range(m - 1):
                a = _coef(q + 1, m)
                u = math.exp(li * (T - t[q]))
                term = a * u * math.expm1(li * t[q]) / li
                acc += term
                size += abs(term)
                J[r, q] = a * u
            term = _coef(m, m) * em_T / li
            acc += term
            size += abs(term)
            J[r, m - 1] = _coef(m, m) + li * acc  # d/dT also scales the equation by e^{lam T}
        else:
            acc = -s * z[k + r]
            size = abs(acc)
            for q in range(m):
                a = _coef(q + 1, m)
                if li == 0.0:
                    term, slope = t[q], 1.0
                else:
                    em = math.expm1(-li * t[q])
                    term, slope = -em / li, 1.0 + em
                acc += a * term
                size += abs(a * term)
                J[r, q] = a * slope
        F[r] = acc
        scale[r] = size
        if size > 0.0:
            worst = max(worst, abs(acc) / size)
    return worst


@njit
def _solve(M, B, m, nrhs):
    """Solve ``M y = B[c]`` for ``c < nrhs`` in place (``y`` into ``B[c]``) by Gaussian
    elimination with partial pivoting; ``False`` if ``M`` is singular to working precision."""
    big = 0.0
    for r in range(m):
        for q in range(m):
            big = max(big, abs(M[r, q]))
    if not big > 0.0:
        return False
    for c in range(m):
        p = c
        for r in range(c + 1, m):
            if abs(M[r, c]) > abs(M[p, c]):
                p = r
        if not abs(M[p, c]) > 1e-14 * big:
            return False
        if p != c:
            for q in range(m):
                M[c, q], M[p, q] = M[p, q], M[c, q]
            for h in range(nrhs):
                B[h, c], B[h, p] = B[h, p], B[h, c]
        for r in range(c + 1, m):
            f = M[r, c] / M[c, c]
            for q in range(c, m):
                M[r, q] -= f * M[c, q]
            for h in range(nrhs):
                B[h, r] -= f * B[h, c]
    for h in range(nrhs):
        for c in range(m - 1, -1, -1):
            acc = B[h, c]
            for q in range(c + 1, m):
                acc -= M[c, q] * B[h, q]
            B[h, c] = acc / M[c, c]
    return True


@njit
def _ordered(t, m):
    """Clip rounding-sized disorder; ``False`` if the times are really out of order."""
    T = t[m - 1]
    prev = 0.0
    for q in range(m):
        if t[q] < prev:
            if t[q] < prev - 1e-12 * max(T, 1e-300):
                return False
            t[q] = prev
        prev = t[q]
    return True


@njit
def _newton(z, lam, k, s, t, iters, ws):
    """Newton on the plan equations of level ``k`` from ``t`` (updated in place), with
    backtracking on the largest residual relative to the terms' sizes; ``ws`` is scratch
    (2 n + 6, n).
    ``True`` when it converged to an ordered plan (``0 <= t_1 <= ... <= T``)."""
    n = lam.shape[0]
    m = n - k
    F, J, sc, d, tn = ws[0], ws[1:1 + n], ws[1 + n], ws[2 + n : 3 + n], ws[3 + n]
    F2, J2, sc2 = ws[4 + n], ws[5 + n:5 + 2 * n], ws[5 + 2 * n]
    merit = _residual(z, lam, k, s, t, F, J, sc)
    for _ in range(iters):
        if merit <= _SOLVE_TOL:
            break
        for q in range(m):
            d[0, q] = -F[q]
        if not _solve(J, d, m, 1):
            return False
        T = max(t[m - 1], 1e-300)
        big = 0.0
        for q in range(m):
            big = max(big, abs(d[0, q]))
        alpha = 1.0 if big <= T else T / big  # at most a doubling of the plan per step
        prev, d_prev = 0.0, 0.0  # no arc shrinks by more than 90 % in one step (the times stay ordered)
        for q in range(m):
            arc, d_arc = t[q] - prev, d[0, q] - d_prev
            if d_arc < 0.0 and arc + alpha * d_arc < 0.1 * arc:
                alpha = 0.9 * arc / -d_arc
            prev, d_prev = t[q], d[0, q]
        # Backtrack on the residuals measured against the current iterate's term sizes (a
        # Newton step shrinks every residual for a short enough step; relative to the trial's
        # own sizes it might not).
        accepted = False
        new = merit
        for _ in range(16):
            for q in range(m):
                tn[q] = t[q] + alpha * d[0, q]
            new = _residual(z, lam, k, s, tn, F2, J2, sc2)
            fixed = 0.0
            for r in range(m):
                if sc[r] > 0.0:
                    fixed = max(fixed, abs(F2[r]) / sc[r])
            if fixed < merit:
                accepted = True
                break
            alpha *= 0.5
        if not accepted:
            break
        for q in range(m):
            t[q] = tn[q]
            F[q] = F2[q]
            sc[q] = sc2[q]
            for r in range(m):
                J[r, q] = J2[r, q]
        merit = new
    return merit <= _ACCEPT and _ordered(t, m)


@njit
def _arc_point(z, lam, k, s, t, out):
    """State of the modes ``k ..`` after ``t`` s of ``w = s`` from ``z``, into ``out``."""
    for i in range(k, lam.shape[0]):
        x = lam[i] * t
        out[i] = math.exp(x) * z[i] + s * (t if x == 0.0 else math.expm1(x) / lam[i])


@njit
def _single_arc(z, lam, k, out):
    """If the state of the modes ``k ..`` is reached by one arc (``M_1``) to rounding, its
    sign, with the arc's time in ``out[0:m]``; else 0.

    ``zeta_i = -s phi_i(T)``: ``T`` from mode ``k`` (the most stable: the best
    conditioned), then every mode is checked to 8 ulps. Near ``M_1`` the min-max time is
    only Hoelder-continuous (of order ``1/m``), so a plan found by Newton for a state within
    rounding of ``M_1`` would carry a wiggle of arcs of relative length ``eps^(1/m)``.
    """
    n = lam.shape[0]
    m = n - k
    y = abs(z[k])
    lk = lam[k]
    if y == 0.0 or (lk > 0.0 and not lk * y < 1.0):
        return 0.0
    s = -1.0 if z[k] > 0.0 else 1.0
    T = y if lk == 0.0 else -math.log1p(-lk * y) / lk
    for i in range(k + 1, n):
        li = lam[i]
        phi = T if li == 0.0 else -math.expm1(-li * T) / li
        if abs(z[i] + s * phi) > 8.0 * _EPS * (abs(z[i]) + T * math.exp(-li * T)):
            return 0.0
    for q in range(m):
        out[q] = T
    return s


@njit
def _plan2(z, lam, k, t, ws):
    """Order-2 plan of the modes ``k, k+1`` (the kernel of :mod:`policies._kernels`);
    returns ``(status, sign)``, times into ``t[0:2]`` (``ws`` unused: the signature of
    a level)."""
    single = _single_arc(z, lam, k, t)
    if single != 0.0:
        return PLANNED, single
    la, lb = lam[k], lam[k + 1]
    if abs(la) >= abs(lb):
        ia, ib = k, k + 1
    else:
        ia, ib = k + 1, k
    orient = 1.0 if lam[ia] > lam[ib] else -1.0
    span = 700.0 / max(abs(la), abs(lb))
    side, ts, T = _plan_one(z[ia], z[ib], lam[ia], lam[ib], orient, span)
    if side == 0.0:
        t[0] = t[1] = T
        return (PLANNED if T == 0.0 else OUTSIDE), 0.0
    if not math.isfinite(T):
        t[0] = t[1] = math.inf
        return FAR, side
    if ts <= 0.0 and T > 0.0:  # on the curve, first arc empty: one arc of the other sign
        side, ts = -side, T
    t[0], t[1] = min(ts, T), T
    return PLANNED, side


@njit
def _offset(p, lam, k, sg, sub, ws):
    """Where ``p`` lies against the switching surface ``M_{m-1}`` of level ``k``, given
    the plan ``(sg, sub)`` of its modes ``k+1 ..``.

    Returns ``(D, rate0, rate1, curv, has_rates)``: ``D = p_k - G(p_{k+1..})``, ``rate0 + s
    rate1`` its rate of change along the arc ``w = s``, and ``curv`` the offset's second
    derivative along the surface's fold (``D ~ curv eps^2 / 2`` for a last arc ``eps`` added
    to the sub-plan), all times ``e^{lam_k T'}`` when ``lam_k < 0`` (a positive factor;
    ``T'`` is the sub-plan's time). ``ws`` is scratch (2 n + 6, n).
    """
    n = lam.shape[0]
    m = n - k
    lv = lam[k]
    Tp = sub[m - 2]
    lift = math.exp(lv * Tp) if lv < 0.0 else 1.0
    g = 0.0
    for q in range(m - 1):
        g += _coef(q + 1, m - 1) * _term(lv, sub[q], Tp)
    D = p[k] * lift - sg * g
    # Rate: dD/dt = (lam_k p_k + s) - grad G . (lam_S p_S + s 1), grad G = r J_S^-1, where
    # J_S and r are the sub-plan's Jacobian in the modes k+1.. and in mode k. The fold:
    # phi_k''(T') - grad G . phi_S''(T'), phi'' = -lam e^{-lam T'}.
    M = ws[0:n]
    Y = ws[n:n + 3]
    for r in range(m - 1):
        li = lam[k + 1 + r]
        row_lift = math.exp(li * Tp) if li < 0.0 else 1.0
        Y[0, r] = li * p[k + 1 + r] * row_lift
        Y[1, r] = row_lift
        Y[2, r] = -li * _slope(li, Tp, Tp)
        for q in range(m - 1):
            M[r, q] = _coef(q + 1, m - 1) * _slope(li, sub[q], Tp)
    if not _solve(M, Y, m - 1, 3):
        return D, 0.0, 0.0, 0.0, False
    rate0 = lv * p[k] * lift
    rate1 = lift
    curv = -lv * _slope(lv, Tp, Tp)
    for q in range(m - 1):
        rq = _coef(q + 1, m - 1) * _slope(lv, sub[q], Tp)
        rate0 -= rq * Y[0, q]
        rate1 -= rq * Y[1, q]
        curv -= rq * Y[2, q]
    return D, rate0, rate1, curv, True


@njit
def _join(s, t1, sg, sub, m, out):
    """The plan ``s`` for ``t1``, then the sub-plan ``(sg, sub)`` (m - 1 times), into
    ``out`` (m times); its sign is ``s`` (the arcs merge if ``sg`` is not ``-s``)."""
    if sg == -s:
        out[0] = t1
        for q in range(m - 1):
            out[q + 1] = t1 + sub[q]
    else:
        for q in range(m - 1):
            out[q] = t1 + sub[q]
        out[m - 1] = t1 + sub[m - 2]
    return s


@njit
def _polish(z, lam, k, s, t, tp, ws):
    """A few Newton steps on the plan ``(s, t)`` of level ``k`` (from a copy in ``tp``),
    kept if they converge; returns ``s``."""
    m = lam.shape[0] - k
    for q in range(m):
        tp[q] = t[q]
    if _newton(z, lam, k, s, tp, 3, ws):
        for q in range(m):
            t[q] = tp[q]
    return s


_sub_level = _plan2  # the plan of the level below; rebound per order by _with_sub_level


def _plan_level(z, lam, k, out, ws):
    """Plan of level ``k`` from ``z``: ``(status, sign)``, times into ``out[0:m]``.

    The order-(m-1) plan of the modes ``k+1 ..`` gives the switching surface point
    above ``z``, hence the first arc's sign, and a start for Newton: the sub-plan with
    a short arc added at the end (same sign: ``z`` is near ``M_{m-1}^s``) or at the
    start (opposite sign). Should Newton fail, the first arc is followed to where it
    meets ``M_{m-1}``: the one root of the surface offset ``D(t)`` along it (the plan is
    unique, so the arc meets the surface once), found by Newton with the exact rate of
    ``D``, safeguarded by a bracket.

    ``ws`` is scratch of shape (2 levels, 2 n + 6, n): this level's two blocks, then
    those of the levels below.
    """
    n = lam.shape[0]
    m = n - k
    if m == 2:
        return _plan2(z, lam, k, out, ws)
    zero = True
    scale = 0.0
    for i in range(k, n):
        if z[i] != 0.0:
            zero = False
        scale = max(scale, abs(z[i]))
    if zero:
        for q in range(m):
            out[q] = 0.0
        return PLANNED, 0.0
    single = _single_arc(z, lam, k, out)
    if single != 0.0:
        return PLANNED, single
    w = ws[0]
    sub, p, sub_lo, sub_n = w[2 * n + 2], w[2 * n + 3], w[2 * n + 4], w[2 * n + 5]
    status, sg = _sub_level(z, lam, k + 1, sub, ws[2:])
    if status != PLANNED:
        for q in range(m):
            out[q] = math.inf
        return status, 0.0
    # On the surface M_{m-1} to the accuracy of a plan: the sub-plan, with an empty last arc,
    # is a valid plan of this level. Of all valid plans the shortest is the min-max one;
    # Newton would find one with a wiggle of tiny arcs at its end instead, valid too, but
    # longer by about (residual)^(1/(m - j)) near a face of j switches.
    for q in range(m - 1):
        out[q] = sub[q]
    out[m - 1] = sub[m - 2]
    if _residual(z, lam, k, sg, out, ws[1, 0], ws[1, 1:1 + n], ws[1, 1 + n]) <= _ACCEPT:
        return PLANNED, sg
    D0, r0, r1, curv0, has0 = _offset(z, lam, k, sg, sub, w)
    d_pos = D0 > 0.0
    s = _orient(m) * (1.0 if d_pos else -1.0)
    Tp = sub[m - 2]
    if sg != 0.0 and Tp > 0.0:
        if sg == s:  # a short last arc eps, from the fold D ~ curv eps^2 / 2 (the arc before it
            # grows by eps too, keeping the state's projection on the surface), at most about the
            # vertical mode's time constant (far from the surface the fold's estimate overshoots)
            eps = min(0.7 / max(abs(lam[k]), 1e-300), 0.5 * Tp)
            fold = math.sqrt(2.0 * abs(D0 / curv0)) if has0 and curv0 != 0.0 else math.nan
            if 0.0 < fold < eps:
                eps = fold
            for q in range(m - 2):
                out[q] = sub[q]
            out[m - 2] = Tp + eps
            out[m - 1] = Tp + 2.0 * eps
        else:  # a short first arc delta (the linear estimate of where the arc meets M_{m-1}),
            # then the sub-plan from the arc's end
            rate = r0 + s * r1
            delta = -D0 / rate if has0 and rate != 0.0 else math.nan
            if not 0.0 < delta <= Tp:
                delta = 0.05 * Tp
            _arc_point(z, lam, k, s, delta, p)
            st, sg_d = _sub_level(p, lam, k + 1, sub_n, ws[2:])
            if st != PLANNED:  # past X_0 of the sub-state: the sub-plan from the start instead
                sg_d = sg
                for q in range(m - 1):
                    sub_n[q] = sub[q]
            _join(s, delta, sg_d, sub_n, m, out)
        if _newton(z, lam, k, s, out, 8, ws[1]):
            return PLANNED, s
    fastest = 0.0
    for i in range(k, n):
        fastest = max(fastest, abs(lam[i]))
    horizon = 700.0 / lam[n - 1] if lam[n - 1] > 0.0 else 1e300
    # lo: a time the arc has not yet met the surface (D of the sign of D0, sub-plan in
    # sub_lo); hi: one past it (D of the other sign, or the sub-state outside X_0).
    lo, hi = 0.0, math.inf
    sg_lo = sg
    for q in range(m - 1):
        sub_lo[q] = sub[q]
    # The latest point where D is defined (Newton starts from it), its sub-plan in sub_n.
    t_n, D_n, rate_n, has_n, sg_n = 0.0, D0, r0 + s * r1, has0, sg
    guess = 0.1 * max(sub[m - 2], min(scale, 1.0 / max(fastest, 1e-300)))
    D_prev = math.inf
    flipped = False  # a defined point past the surface was seen (else hi is outside X_0)
    for _ in range(200):
        nxt = t_n - D_n / rate_n if has_n and rate_n != 0.0 else math.nan
        if math.isinf(hi):  # expand: Newton, but at least doubling (D may creep, e^{lam t}-like)
            if lo >= horizon:
                break
            if lo == 0.0:
                cand = nxt if nxt > 0.0 else guess
            else:
                cand = min(max(nxt, 2.0 * lo), 4.0 * lo) if nxt > lo else 2.0 * lo
            cand = min(cand, horizon)
        else:  # bracketed: Newton while it stays inside and halves |D|, else bisection
            cand = nxt if lo < nxt < hi and abs(D_n) <= 0.5 * D_prev else 0.5 * (lo + hi)
            if not lo < cand < hi:
                break
        _arc_point(z, lam, k, s, cand, p)
        st, sg_c = _sub_level(p, lam, k + 1, sub, ws[2:])
        if st != PLANNED:
            hi = cand
            continue
        D_c, c0, c1, _, has_c = _offset(p, lam, k, sg_c, sub, w)
        D_prev = abs(D_n)
        t_n, D_n, rate_n, has_n, sg_n = cand, D_c, c0 + s * c1, has_c, sg_c
        for q in range(m - 1):
            sub_n[q] = sub[q]
        if D_c == 0.0 or (has_c and abs(D_c) <= 1e-14 * cand * abs(rate_n)):
            return PLANNED, _polish(z, lam, k, _join(s, cand, sg_c, sub_n, m, out), out, w[n + 3], ws[1])
        if (D_c > 0.0) == d_pos:
            lo, sg_lo = cand, sg_c
            for q in range(m - 1):
                sub_lo[q] = sub[q]
        else:
            hi, flipped = cand, True
        if not math.isinf(hi) and hi - lo <= 4e-16 * hi:
            break
    if flipped:  # the bracket closed on the root
        return PLANNED, _polish(z, lam, k, _join(s, lo, sg_lo, sub_lo, m, out), out, w[n + 3], ws[1])
    for q in range(m):
        out[q] = math.inf
    if math.isinf(hi) and lam[k] <= 0.0:
        return FAR, s  # the mode k is free, so this is X_0; only the plan is too long
    return OUTSIDE, 0.0  # the arc leaves X_0 of the modes k+1.. before it meets the surface


def _with_sub_level(fn, order, sub_level):
    """``fn`` compiled for order ``order`` as ``_plan_level<order>``, its sub-level plan
    ``_sub_level`` bound to ``sub_level``.

    numba's on-disk cache cannot hold a recursive function (a cached one crashed when
    loaded), so each order gets its own build of the one source: ``_plan_level3``
    plans through the order-2 kernel, ``_plan_level4`` through ``_plan_level3``.
    """
    return njit(with_globals(fn, str(order), _sub_level=sub_level))


_plan_level3 = _with_sub_level(_plan_level, 3, _plan2)
_plan_level4 = _with_sub_level(_plan_level, 4, _plan_level3)


_WARM_SHORTEST = 1e-5
"""A warm plan with an arc shorter than this share of its ``T``, but not empty, is planned
cold instead (an empty arc, a padded switch, is a face's plan as it stands).

Where two switches (or a switch and the start or the arrival) nearly meet, the state is
near a face of fewer switches: the plan equations are singular there and Newton's answer
is fixed only to about ``sqrt(_ACCEPT) T`` (a kept counterexample: a last arc of 3.6e-7
``T`` where the plan has none, and ``T`` 7e-7 of itself too long). The cold plan resolves such states face
by face, so a warm start changes the speed of planning, never the plan."""


@njit
def _shortest_arc(t, n):
    """The shortest non-empty arc of the plan times ``t`` (s), the first one and the last
    included (``inf`` if none)."""
    prev, short = 0.0, math.inf
    for q in range(n):
        if t[q] > prev:
            short = min(short, t[q] - prev)
        prev = t[q]
    return short


@njit
def _plan_state(z, lam, s0, t0, warm, out, ws):
    """Plan of the whole axis (level 0): Newton from ``(s0, t0)`` when ``warm``, else
    (or if it fails, or its plan has a non-empty arc shorter than :data:`_WARM_SHORTEST`
    of its length) the cold plan of :func:`_plan_level`. ``(status, sign)``."""
    n = lam.shape[0]
    if warm and s0 != 0.0:
        for q in range(n):
            out[q] = t0[q]
        if _newton(z, lam, 0, s0, out, 8, ws[1]) and _shortest_arc(out, n) > _WARM_SHORTEST * out[n - 1]:
            return PLANNED, s0
    if n == 3:
        return _plan_level3(z, lam, 0, out, ws)
    return _plan_level4(z, lam, 0, out, ws)


@njit
def _normalise(s, t, n):
    """Drop arcs shorter than rounding (``1e-13 T``) from the plan ``(s, t)`` in place:
    an empty first arc flips the sign, an empty middle arc merges its neighbours;
    unused switches are padded with ``T``. Returns the sign."""
    T = t[n - 1]
    if not (T > 0.0 and math.isfinite(T)):
        return s
    tol = 1e-13 * T
    q = 0
    while q < n - 1:
        prev = t[q - 1] if q > 0 else 0.0
        if t[q] - prev <= tol and t[q] < T - tol:  # arc q (before switch q) is empty
            if q == 0:
                s = -s
                for j in range(n - 2):
                    t[j] = t[j + 1]
                t[n - 2] = T
            else:  # switches q-1 and q cancel
                for j in range(q - 1, n - 3):
                    t[j] = t[j + 2]
                t[n - 3] = t[n - 2] = T
                q -= 1
            continue
        q += 1
    for j in range(n - 1):
        if t[j] > T - tol:
            t[j] = T
    return s


def _plan_n_array(x, model, Z, lam, order, warm, s0, t0, sign, times, status):
    for i in prange(x.shape[0]):
        mdl = model[i]
        n = order[mdl]
        z = np.empty(n)
        for r in range(n):
            acc = 0.0
            for c in range(n):
                acc += Z[mdl, r, c] * x[i, c]
            z[r] = acc
        ws = np.empty((2 * n, 2 * n + 6, n))
        out = np.empty(n)
        st, sg = _plan_state(z, lam[mdl, :n], s0[i], t0[i], warm[i], out, ws)
        status[i] = st
        sign[i] = _normalise(sg, out, n) if st == PLANNED else sg
        for q in range(n):
            times[i, q] = out[q]


_plan_n_serial, _plan_n_parallel = serial_and_parallel(_plan_n_array)


def plan_n_array(x, model, Z, lam, order, warm, s0, t0, sign, times, status):
    """Plans of many states of axes of order >= 3 (in threads when many).

    State ``i`` (``x[i, :n]``, ``n = order[model[i]]``) is of axis model ``m = model[i]``
    with ``Z[m]`` (n, n) mapping a state to normalised eigen-coordinates and ``lam[m]``
    (n,) ascending. Where ``warm[i]`` the plan ``(s0[i], t0[i, :n])`` starts Newton.
    Out: ``sign`` (k,), ``times`` (k, n_max) (switches then ``T``), ``status`` (k,).
    """
    kernel = _plan_n_parallel if x.shape[0] >= 200 else _plan_n_serial
    kernel(x, model, Z, lam, order, warm, s0, t0, sign, times, status)
