"""Compiled (numba) kernels of the n = 2 min-max feedback; see :mod:`policies.time_optimal`.

The mathematics is documented in :mod:`policies.time_optimal`; here it is written
once, per state, and compiled, because the engine calls it for thousands of
states at every sample tick and numpy's per-call overhead dominated there
(``benchmarks/policies_bench.py``). All times in s, states in normalised
eigen-coordinates ``zeta = P^-1 x / v_max`` (coordinate ``a`` has ``lam_a != 0``).
"""

from __future__ import annotations

import math
import types

import numpy as np
from numba import njit as _njit, prange


def njit(fn):
    """Compile with numpy's floating-point semantics (no Python division checks)."""
    return _njit(cache=True, error_model="numpy")(fn)


NO_REFCOUNT = {"_nrt": False}
"""Options of a compiled function that allocates no array and keeps none: it takes its
arrays from its caller, which holds them for the call, and returns scalars. numba then
counts no references in it. Counted, each array argument (each member of a tuple of
arrays, as the engine's state) costs an atomic increment and decrement per call: about
60 ns a call of :func:`fleet_sim.kernels.predict_one`, and 60 % of the compiled pass's
work per axis and sample tick (``benchmarks/README.md``). With this option (numba's
``_nrt``) an allocation in the function is a compile error."""

INNER = {"no_cpython_wrapper": True, "no_cfunc_wrapper": True, **NO_REFCOUNT}
"""Options of a function that only compiled code calls: numba then builds no wrappers
to call it from Python or C, which a fresh install would otherwise compile for
every such function (the most for tuples of arrays, as the engine's state), and
counts no references in it (:data:`NO_REFCOUNT`)."""


def inner(fn):
    """:func:`njit` for a function that only compiled code calls (see :data:`INNER`)."""
    return _njit(cache=True, error_model="numpy", **INNER)(fn)


def with_globals(fn, suffix: str, **names):
    """A copy of ``fn`` with the globals ``names`` bound to it (compile-time constants
    or the functions it calls), under its own name ``fn.__name__ + suffix`` (numba's
    cache keys a build by name). Without ``names`` the copy shares ``fn``'s module globals
    (functions defined later in the module included); with them, a snapshot taken now."""
    scope = dict(fn.__globals__, **names) if names else fn.__globals__
    twin = types.FunctionType(fn.__code__, scope, fn.__name__ + suffix, fn.__defaults__, fn.__closure__)
    twin.__qualname__ = twin.__name__
    return twin


def serial_and_parallel(fn):
    """``fn`` (a loop over ``prange``) compiled twice: one thread, and all cores.

    numba's on-disk cache is keyed by the function's name, not by ``parallel``, so
    the threaded build is made from a renamed copy; otherwise whichever build ran
    first would be loaded for both.
    """
    return njit(fn), _njit(cache=True, error_model="numpy", parallel=True)(with_globals(fn, "_parallel"))


__all__ = ["sign_array", "inside_array", "plan_array", "INNER", "NO_REFCOUNT", "inner"]


@inner
def _phi_inv(lam, y):
    """Inverse of phi for lam != 0 (nan past its range)."""
    arg = -lam * y
    if arg <= -1.0:
        return math.nan
    return -math.log1p(arg) / lam


@inner
def _phi_b_of_phi_a_inv(la, lb, y):
    """phi_b(phi_a^-1(y)) for y >= 0 (nan past the range of phi_a)."""
    arg = -la * y
    if arg <= -1.0:
        return math.nan
    u = math.log1p(arg)
    if lb == 0.0:
        return -u / la
    return -math.expm1((lb / la) * u) / lb


@inner
def _side(za, zb, la, lb, orient):
    """First-arc sign: +1, -1, 0 at the origin; nan past X_0 in coordinate a."""
    g = _phi_b_of_phi_a_inv(la, lb, abs(za))
    if math.isnan(g):
        return math.nan
    off = orient * (zb - math.copysign(g, za))
    if off > 0:
        return 1.0
    if off < 0:
        return -1.0
    if za > 0:  # on the curve: the arc's own sign
        return -1.0
    if za < 0:
        return 1.0
    return 0.0


@inner
def _inside(za, zb, side, la, lb, orient):
    """Membership in X_0 (Hu & Lin: unstable modes bounded, stable ones free)."""
    if la > 0 and not abs(za) * la < 1.0:
        return False
    if lb > 0 and not abs(zb) * lb < 1.0:
        return False
    if la > 0 and lb > 0:
        wa, wb = side * za, side * zb
        h_inf = 1.0 / lb - 2.0 * _phi_b_of_phi_a_inv(la, lb, 0.5 * (1.0 / la - wa)) - wb
        if not orient * h_inf > 0:
            return False
    return True


@inner
def _t1(T, em_a, wa, la):
    """The switch time ``t_1(T)`` of the plan that arrives at ``T`` (``0 <= t_1 <= T``)
    and ``e^{-lam_a t_1}``, from ``em_a = e^{-lam_a T} - 1``: ``t_1 = phi_a^-1(y)``,
    ``y = (phi_a(T) - w_a) / 2``, so ``e^{-lam_a t_1} = 1 - lam_a y`` (``lam_a != 0``)."""
    y = 0.5 * (-em_a / la - wa)
    if y > 0.0 and -la * y > -1.0:
        t1 = -math.log1p(-la * y) / la
        if t1 > T:
            return T, 1.0 + em_a
        if t1 > 0.0:
            return t1, 1.0 - la * y
    return 0.0, 1.0  # also where phi_a^-1 is undefined (nan)


@inner
def _eval(T, wa, wb, la, lb, orient):
    """``H(T)``, ``dH/dT`` and ``t_1(T)`` with four transcendental calls:
    ``dH/dT = orient (e^{-lam_b T} - e^{-lam_a T} e^{-lam_b t_1} / e^{-lam_a t_1})``
    reuses the exponentials of ``H`` and of :func:`_t1` (``lam_a != 0``).
    """
    em_a = math.expm1(-la * T)  # e^{-lam_a T} - 1
    t1, e_a1 = _t1(T, em_a, wa, la)
    if lb == 0.0:
        phi_bT, e_bT, phi_b1, e_b1 = T, 1.0, t1, 1.0
    else:
        em_b = math.expm1(-lb * T)
        em_b1 = math.expm1(-lb * t1)
        phi_bT, e_bT, phi_b1, e_b1 = -em_b / lb, 1.0 + em_b, -em_b1 / lb, 1.0 + em_b1
    h = orient * (phi_bT - 2.0 * phi_b1 - wb)
    dh = orient * (e_bT - (1.0 + em_a) * e_b1 / e_a1)
    return h, dh, t1


@inner
def _plan_one(za, zb, la, lb, orient, span):
    """(sign, t_switch, t_go) of one state; t_go = inf outside X_0."""
    side = _side(za, zb, la, lb, orient)
    if math.isnan(side) or not _inside(za, zb, side, la, lb, orient):
        return 0.0, 0.0, math.inf
    if side == 0.0:
        return 0.0, 0.0, 0.0
    wa, wb = side * za, side * zb
    if lb == 0.0 and la < 0.0:  # drag: a neutral and a stable mode, the plan in closed form
        T = _neutral_root(wa, wb, la)
        if 0.0 <= T < span and abs(wb) <= T:
            return side, 0.5 * (T - wb), T
    lo = _phi_inv(la, abs(wa))
    if not math.isfinite(lo):
        lo = 0.0
    h_lo = _eval(lo, wa, wb, la, lb, orient)[0]
    if h_lo >= 0.0:  # on the curve: a single arc
        return side, (lo if wa < 0 else 0.0), lo
    return _newton(side, wa, wb, la, lb, orient, span, lo, h_lo)


@inner
def _neutral_root(wa, wb, la):
    """``T`` with ``H(T) = 0`` in closed form for ``lam_b = 0`` and ``lam_a < 0`` (a drag
    axis: a neutral mode beside the velocity's stable one); nan where it has none.

    With ``phi_b(s) = s`` coordinate b gives ``t_1 = (T - w_b) / 2``, and coordinate a
    then reads ``2 phi_a((T - w_b)/2) = phi_a(T) - w_a``. In ``r = e^{-lam_a (T + w_b)/2}``
    that is ``(1 - r)^2 = g``, ``g = 1 - (1 + lam_a w_a) e^{-lam_a w_b}``; the root with
    ``t_1 <= T`` (``T + w_b >= 0``, so ``r >= 1``) is ``r = 1 + sqrt(g)``. A single arc is
    its edge case ``t_1 = 0`` or ``t_1 = T``. (More accurate than the Newton iteration:
    checked against 50-digit arithmetic.)
    """
    g = -math.expm1(-la * wb) - la * wa * math.exp(-la * wb)
    if not g >= 0.0:
        return math.nan
    return -2.0 * math.log1p(math.sqrt(g)) / la - wb


@inner
def _newton(side, wa, wb, la, lb, orient, span, lo, h_lo):
    """(sign, t_switch, t_go) by a safeguarded Newton iteration on ``H(T)`` from the
    bracket's low end ``lo`` (where ``H = h_lo < 0``)."""
    # Start near the root. With w_a < 0, t_1(T_lo) = T_lo and dH/dT = 0 there:
    # H ~ h_lo + c (T - T_lo)^2, c = |lam_a - lam_b| e^{-lam_b T_lo} / 4. Otherwise
    # the small-time estimate phi_i(T) ~ T - lam_i T^2 / 2. (Both start the search
    # better than the time the previous plan has left, which is ~10 % off in a
    # simulation: benchmarks/README.md.)
    if wa < 0:
        c = abs(la - lb) * math.exp(-lb * lo) / 4.0
        T0 = lo + math.sqrt(-h_lo / c)
    else:
        m = 0.5 * (wa + wb)
        q = 2.0 * (wb - wa) / (la - lb)
        T0 = -m + math.sqrt(max(2.0 * m * m + 2.0 * q, 0.0))
        if T0 * max(abs(la), abs(lb)) > 1.0:  # beyond the small-time regime of the estimate
            T0 = 2.0 * lo + 1e-12
    if not (math.isfinite(T0) and T0 > lo):
        T0 = 2.0 * lo + 1e-12
    T = min(T0, span)
    h, dh, t1 = _eval(T, wa, wb, la, lb, orient)
    if h >= 0.0:
        hi = T
    else:  # widen the bracket [lo, hi] to a sign change of H, then start from lo
        lo, h_lo, dh_lo, t1_lo = T, h, dh, t1
        hi = min(2.0 * T, span)
        for _ in range(200):
            h, dh, t1 = _eval(hi, wa, wb, la, lb, orient)
            if h >= 0.0:
                break
            if hi >= span:
                return side, math.inf, math.inf  # beyond the horizon the exponentials allow
            lo, h_lo, dh_lo, t1_lo = hi, h, dh, t1
            hi = min(2.0 * hi, span)
        T, h, dh, t1 = lo, h_lo, dh_lo, t1_lo
    # Safeguarded Newton on the monotone H: a Newton step that leaves the bracket,
    # or that did not halve |H| the step before, gives way to bisection.
    h_prev = math.inf
    for _ in range(400):
        if h == 0.0:
            break
        if h < 0.0:
            lo = T
        else:
            hi = T
        newton = T - h / dh if dh > 0 else math.nan
        if lo <= newton <= hi and abs(h) <= 0.5 * h_prev:
            step = T - newton
            T = newton
            if abs(step) <= 1e-9 * T:  # quadratic convergence: the next error is ~1e-18
                t1 = _t1(T, math.expm1(-la * T), wa, la)[0]
                break
        else:
            T = 0.5 * (lo + hi)
        h_prev = abs(h)
        if hi - lo <= 4e-16 * T:
            t1 = _t1(T, math.expm1(-la * T), wa, la)[0]
            break
        h, dh, t1 = _eval(T, wa, wb, la, lb, orient)
    return side, min(t1, T), T


# Array entry points: ``x`` has shape (k, 2) (states), ``Z`` (2, 2) maps a state to
# (zeta_a, zeta_b).
@njit
def sign_array(x, Z, la, lb, orient, bounded, out):
    """First-arc sign per state into ``out`` (0 outside X_0)."""
    for i in range(x.shape[0]):
        za = Z[0, 0] * x[i, 0] + Z[0, 1] * x[i, 1]
        zb = Z[1, 0] * x[i, 0] + Z[1, 1] * x[i, 1]
        s = _side(za, zb, la, lb, orient)
        if math.isnan(s) or (bounded and not _inside(za, zb, s, la, lb, orient)):
            s = 0.0
        out[i] = s


@njit
def inside_array(x, Z, la, lb, orient, out):
    """X_0 membership per state into ``out``."""
    for i in range(x.shape[0]):
        za = Z[0, 0] * x[i, 0] + Z[0, 1] * x[i, 1]
        zb = Z[1, 0] * x[i, 0] + Z[1, 1] * x[i, 1]
        s = _side(za, zb, la, lb, orient)
        out[i] = (not math.isnan(s)) and _inside(za, zb, s, la, lb, orient)


def _plan_array(x, model, Z, la, lb, orient, span, sign, t_switch, t_go):
    for i in prange(x.shape[0]):
        m = model[i]
        za = Z[m, 0, 0] * x[i, 0] + Z[m, 0, 1] * x[i, 1]
        zb = Z[m, 1, 0] * x[i, 0] + Z[m, 1, 1] * x[i, 1]
        sign[i], t_switch[i], t_go[i] = _plan_one(za, zb, la[m], lb[m], orient[m], span[m])


_plan_serial, _plan_parallel = serial_and_parallel(_plan_array)


def plan_array(x, model, Z, la, lb, orient, span, sign, t_switch, t_go):
    """Plans of many states into ``sign``, ``t_switch``, ``t_go`` (in threads when many).

    State ``i`` is of axis model ``m = model[i]``, with ``Z[m]`` (2, 2) and the scalars
    ``la[m]``, ``lb[m]``, ``orient[m]``, ``span[m]``.
    """
    kernel = _plan_parallel if x.shape[0] >= 500 else _plan_serial
    kernel(x, model, Z, la, lb, orient, span, sign, t_switch, t_go)


def as_states(x: np.ndarray) -> np.ndarray:
    """States as a contiguous float64 array of shape (k, 2)."""
    return np.ascontiguousarray(np.asarray(x, dtype=np.float64).reshape(-1, 2))
