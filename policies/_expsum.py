"""Compiled (numba) zeros of sums of exponentials, by exact root isolation.

A switching function ``g(tau) = sum_i c_i e^{-r_i tau}`` (distinct rates ``r``) has
at most ``n - 1`` real zeros. With the rates ascending, ``h_1 = e^{r_1 tau} g`` has
the same zeros, and its derivative is ``e^{-(r_2 - r_1) tau} h_2`` with

    h_k(tau) = sum_{i >= k} c^(k)_i e^{-(r_i - r_k) tau},   c^(k+1)_i = -(r_i - r_k) c^(k)_i,

a sum of one exponential fewer (every rate ``r_i - r_k >= 0``: no overflow, and
``h_k(inf) = c^(k)_k``). By Rolle's theorem ``h_k`` is monotone between consecutive
zeros of ``h_{k+1}``, so each such interval holds at most one zero of ``h_k``, and it
is there exactly when ``h_k`` changes sign across it. Working from ``h_n`` (a
constant) up to ``h_1`` isolates every zero: two zeros closer than any grid step
are still told apart (they straddle a zero of ``h_2``). Each isolated zero is
refined by Newton inside its bracket (bisection when Newton leaves it) to rounding.

In floating point the sign of ``h_k`` at a zero of ``h_{k+1}`` is known only above
rounding: a pair of zeros closer than about ``1e-8`` of the time scale (where ``g``
between them stays below ``eps`` times its terms) may be seen or missed. Its weight
is ``O(gap^3)`` in a support function and ``O(gap)`` in a boundary point.
"""

from __future__ import annotations

import math

import numpy as np

from ._kernels import njit

__all__ = ["abs_exp_rows"]


@njit
def _h(ck, rho, k, n, tau):
    """``h_k(tau)`` and ``h_k'(tau)`` (rates ``rho`` ascending, coefficients ``ck``)."""
    value = 0.0
    slope = 0.0
    for i in range(k, n):
        e = math.exp(-(rho[i] - rho[k]) * tau) if i > k else 1.0
        value += ck[i] * e
        slope -= (rho[i] - rho[k]) * ck[i] * e
    return value, slope


@njit
def _root(ck, rho, k, n, a, b, ha):
    """The zero of the monotone ``h_k`` in ``(a, b)`` (``b`` finite), ``h_k(a) = ha``."""
    lo, hi = a, b
    t = 0.5 * (a + b)
    for _ in range(200):
        v, d = _h(ck, rho, k, n, t)
        if v == 0.0:
            return t
        if (v > 0.0) == (ha > 0.0):
            lo = t
        else:
            hi = t
        nxt = t - v / d if d != 0.0 else math.nan
        if lo < nxt < hi:
            if abs(nxt - t) <= 2e-16 * abs(t):
                return nxt
            t = nxt
        else:
            t = 0.5 * (lo + hi)
        if hi - lo <= 4e-16 * hi:
            break
    return 0.5 * (lo + hi)


@njit
def _zeros_one(c, rho, t, ck, crit, out):
    """Zeros in ``(0, t)`` of ``sum_i c_i e^{-rho_i tau}`` (rho ascending) into ``out``;
    returns their number. ``ck`` (n, n) and ``crit`` (n, n) are scratch."""
    n = c.shape[0]
    for i in range(n):
        ck[0, i] = c[i]
    for k in range(n - 1):
        for i in range(k + 1, n):
            ck[k + 1, i] = -(rho[i] - rho[k]) * ck[k, i]
    count = 0  # the zeros of h_{k+1} in (0, t): crit[k + 1, :count], ascending
    for k in range(n - 2, -1, -1):
        found = 0
        a = 0.0
        ha = _h(ck[k], rho, k, n, 0.0)[0]
        for j in range(count + 1):  # the intervals between the zeros of h_{k+1}
            b = crit[k + 1, j] if j < count else t
            hb = ck[k, k] if math.isinf(b) else _h(ck[k], rho, k, n, b)[0]
            if (ha > 0.0 and hb < 0.0) or (ha < 0.0 and hb > 0.0):
                if math.isinf(b):  # a finite end past which h_k has the sign of h_k(inf)
                    step = 1.0 / (rho[k + 1] - rho[k])
                    b = a + step
                    for _ in range(2000):
                        v = _h(ck[k], rho, k, n, b)[0]
                        if (v > 0.0 and hb > 0.0) or (v < 0.0 and hb < 0.0):
                            break
                        step *= 2.0
                        b = a + step
                crit[k, found] = _root(ck[k], rho, k, n, a, b, ha)
                found += 1
            a, ha = b, hb
        count = found
    for j in range(count):
        out[j] = crit[0, j]
    return count


@njit
def _interval(r, a, b):
    """``int_a^b e^{-r tau} dtau`` (``b`` may be ``inf`` when ``r > 0``)."""
    if math.isinf(b):
        return math.exp(-r * a) / r
    x = -r * (b - a)
    rel = 1.0 if x == 0.0 else math.expm1(x) / x
    return math.exp(-r * a) * (b - a) * rel


@njit
def abs_exp_rows(C, r, t, J, Z, slope):
    """``J[m, i] = int_0^t sign(g_m) e^{-r_i tau} dtau`` for ``g_m = sum_i C[m, i] e^{-r_i tau}``.

    Also the zeros of ``g_m`` in ``(0, t)`` into ``Z`` (M, n - 1) (``nan`` in unused
    slots) and ``g_m'`` there into ``slope`` (M, n - 1). ``t`` in s (``inf`` needs
    ``r > 0``), rates ``r`` (n,) distinct, any order. Between zeros every piece is
    integrated in closed form; the sign of ``g`` alternates at each zero (only sign
    changes are zeros here) and is taken in the middle of the longest piece, away from
    every zero. (Taken next to ``tau = 0`` it could be rounding's: ``g(0) = eta'B`` is
    exactly 0 for some directions, but ``sum c_i`` is then of the order of ``eps`` and
    may make a zero at ``1e-17``.)
    """
    n = r.shape[0]
    order = np.argsort(r)
    rho = r[order].copy()
    c = np.empty(n)
    ck = np.empty((n, n))
    crit = np.empty((n, n))
    found = np.empty(n)
    for m in range(C.shape[0]):
        for i in range(n):
            c[i] = C[m, order[i]]
        count = _zeros_one(c, rho, t, ck, crit, found)
        for j in range(n - 1):
            Z[m, j] = found[j] if j < count else math.nan
            slope[m, j] = math.nan
        longest, width, a = 0, -1.0, 0.0  # the longest piece: the infinite one if t = inf
        for p in range(count + 1):
            b = found[p] if p < count else t
            if b - a > width:
                longest, width = p, b - a
            a = b
        g = 0.0
        if math.isfinite(width):
            probe = (found[longest - 1] if longest > 0 else 0.0) + 0.5 * width
            for i in range(n):
                g += C[m, i] * math.exp(-r[i] * probe)
        else:  # the last piece, to infinity: the sign of the slowest term present
            for i in range(n):
                if g == 0.0:
                    g = c[i]
        sign = 1.0 if g > 0.0 else (-1.0 if g < 0.0 else 0.0)
        if longest % 2 == 1:  # the sign on the first piece
            sign = -sign
        for i in range(n):
            J[m, i] = 0.0
        a = 0.0
        for p in range(count + 1):
            b = found[p] if p < count else t
            for i in range(n):
                J[m, i] += sign * _interval(r[i], a, b)
            if p < count:
                d = 0.0
                for i in range(n):
                    d -= C[m, i] * r[i] * math.exp(-r[i] * b)
                slope[m, p] = d
            a = b
            sign = -sign
