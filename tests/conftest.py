"""Shared reference numerics and hypothesis strategies for the policies tests.

Everything here is computed from the definitions in docs/theory.md (sections 2-4) with tools
that do not share code with ``policies`` (``scipy.linalg.expm``, ``scipy.integrate.quad``,
an eigen-decomposition the test itself chose), so the tests compare two independent
computations. The test modules import these helpers with ``from conftest import ...``.
"""

from __future__ import annotations

from pathlib import Path

import os
from dataclasses import dataclass

import numpy as np
from hypothesis import HealthCheck, assume, settings
from hypothesis import strategies as st
from scipy.integrate import quad
from scipy.linalg import expm
from scipy.optimize import brentq

from policies.model import AxisModel, ModelError

# ----------------------------------------------------------------------------
# Hypothesis profiles
# ----------------------------------------------------------------------------
# "ci" (the default): the same examples on every run, so that a test's outcome
# never depends on luck. "explore": fresh random examples, and FLEET_SIM_EXAMPLES
# times as many of them (default 10), to hunt for counterexamples; every one found
# is kept as an @example of its test. See the README's development notes.
settings.register_profile("ci", derandomize=True, database=None, print_blob=True)
settings.register_profile("explore", derandomize=False, database=None, print_blob=True,
                          suppress_health_check=[HealthCheck.too_slow])
PROFILE = os.environ.get("FLEET_SIM_HYPOTHESIS", "ci")
settings.load_profile(PROFILE)
SCALE = int(os.environ.get("FLEET_SIM_EXAMPLES", "10")) if PROFILE == "explore" else 1


def examples(n: int) -> int:
    """``n`` examples in CI, ``n x FLEET_SIM_EXAMPLES`` when exploring."""
    return n * SCALE


# ----------------------------------------------------------------------------
# Exact integration with the matrix exponential
# ----------------------------------------------------------------------------


def arc_integral(A, B, a: float, b: float) -> np.ndarray:
    """``int_a^b e^{-A tau} B dtau`` (shape (n,)) from the augmented matrix exponential.

    ``expm([[-A, B], [0, 0]] w)`` holds ``int_0^w e^{-A s} B ds`` in its last column;
    the shift to ``[a, b]`` is a left factor ``e^{-A a}``.
    """
    A = np.asarray(A, float)
    B = np.asarray(B, float)
    n = A.shape[0]
    M = np.zeros((n + 1, n + 1))
    M[:n, :n] = -A
    M[:n, n] = B
    E = expm(M * (b - a))
    return expm(-A * a) @ E[:n, n]


def propagate(A, B, x, w: float, t: float) -> np.ndarray:
    """Exact state after ``t`` s of ``x' = A x + B w`` with constant ``w`` from ``x``."""
    A = np.asarray(A, float)
    n = A.shape[0]
    M = np.zeros((n + 1, n + 1))
    M[:n, :n] = A
    M[:n, n] = np.asarray(B, float) * w
    return (expm(M * t) @ np.append(np.asarray(x, float), 1.0))[:n]


def propagate_piecewise(A, B, x, breaks, values) -> np.ndarray:
    """Exact state after piecewise-constant input ``values[k]`` on ``[breaks[k], breaks[k+1]]``."""
    for k, w in enumerate(values):
        x = propagate(A, B, x, w, breaks[k + 1] - breaks[k])
    return x


def plan_state(A, B, v_max: float, sign: float, t_switch: float, t_go: float) -> np.ndarray:
    """The state that the plan ``(sign, t_switch, t_go)`` brings exactly to the origin.

    From ``0 = e^{AT} x + int_0^T e^{A(T-tau)} B v dtau``:
    ``x = -v_max sign (int_0^{t_switch} e^{-A tau} B dtau - int_{t_switch}^{t_go} e^{-A tau} B dtau)``.
    This integrates backwards from the origin, which is well conditioned.
    """
    return -v_max * sign * (arc_integral(A, B, 0.0, t_switch) - arc_integral(A, B, t_switch, t_go))


# ----------------------------------------------------------------------------
# Quadrature of switching functions
# ----------------------------------------------------------------------------


def sign_changes(g, t0: float, t1: float, num: int = 4001) -> list[float]:
    """Zeros of a scalar function ``g`` in ``(t0, t1)``: dense scan refined by brentq."""
    if not np.isfinite(t1):
        raise ValueError("finite horizon needed")
    grid = np.linspace(t0, t1, num)
    vals = np.asarray(g(grid), float)  # g is vectorised
    out = []
    for k in np.flatnonzero(np.sign(vals[:-1]) * np.sign(vals[1:]) < 0):
        out.append(brentq(lambda s: float(g(s)), grid[k], grid[k + 1], xtol=1e-15, rtol=1e-15))
    return out


def quad_abs(g, t: float, tail: float | None = None) -> float:
    """``int_0^t |g(tau)| dtau`` by adaptive quadrature with the zeros of ``g`` as breakpoints.

    For ``t = inf`` pass ``tail``: zeros are searched on ``[0, tail]`` and the rest is
    integrated on ``[last, inf)``.
    """
    horizon = t if np.isfinite(t) else tail
    zs = sign_changes(g, 0.0, horizon)
    edges = [0.0, *zs, t]
    total = 0.0
    for a, b in zip(edges[:-1], edges[1:]):
        val, _ = quad(lambda s: abs(float(g(s))), a, b, epsabs=0.0, epsrel=1e-13, limit=200)
        total += val
    return total


# ----------------------------------------------------------------------------
# Search over unit directions (independent of policies.sets.max_over_directions)
# ----------------------------------------------------------------------------


def unit(theta) -> np.ndarray:
    theta = np.asarray(theta, float)
    return np.stack([np.cos(theta), np.sin(theta)], axis=-1)


def max_over_angles(F, count: int = 1440, refine: int = 6) -> tuple[float, float]:
    """Max of a vectorised even function ``F(eta)`` over unit ``eta`` in the plane.

    Dense grid (including the coordinate axes), then each of the ``refine`` best local peaks is
    zoomed into (vectorised grids of 41 points, the interval shrinking 20x per round down to
    ~1e-15 rad: the peaks of these functions can be needle-sharp). Returns ``(value, theta)``.
    """
    theta = np.linspace(0.0, np.pi, count, endpoint=False)  # contains 0 and pi/2
    vals = np.asarray(F(unit(theta)), float)
    best_k = int(np.argmax(vals))
    best = (float(vals[best_k]), float(theta[best_k]))
    peaks = np.flatnonzero((vals >= np.roll(vals, 1)) & (vals >= np.roll(vals, -1)))
    for k in peaks[np.argsort(vals[peaks])[::-1][:refine]]:
        centre, half = theta[k], theta[1] - theta[0]
        while half > 1e-15:
            th = centre + half * np.linspace(-1.0, 1.0, 41)
            v = np.asarray(F(unit(th)), float)
            j = int(np.argmax(v))
            centre, half = th[j], half / 20.0
            if v[j] > best[0]:
                best = (float(v[j]), float(th[j]))
    return best


# ----------------------------------------------------------------------------
# Random systems
# ----------------------------------------------------------------------------


@dataclass
class System:
    """A test system built as ``A = V diag(lam) V^-1``, ``B = V b_tilde``."""

    lam: np.ndarray
    V: np.ndarray
    b_tilde: np.ndarray
    umax: float
    dmax: float
    region: dict
    model: AxisModel

    @property
    def A(self):
        return self.model.A

    @property
    def B(self):
        return self.model.B

    @property
    def v_max(self):
        return self.umax - self.dmax

    def g(self, eta):
        """Switching function ``tau -> eta' e^{-A tau} B`` from the test's own eigen-basis.

        Vectorised in ``tau``.
        """
        c = (np.asarray(eta, float) @ self.V) * self.b_tilde
        lam = self.lam
        return lambda tau: np.exp(-np.multiply.outer(tau, lam)) @ c

    def g_forward(self, eta):
        """``s -> eta' e^{A s} B``: the switching function of the disturbance's sets."""
        c = (np.asarray(eta, float) @ self.V) * self.b_tilde
        lam = self.lam
        return lambda s: np.exp(np.multiply.outer(s, lam)) @ c

    def left_eigvec(self, i: int) -> np.ndarray:
        """``w`` with ``w' A = lam_i w'`` (row ``i`` of ``V^-1``)."""
        return np.linalg.inv(self.V)[i]

    def __repr__(self):  # what hypothesis prints for a failing example
        return (f"System(lam={self.lam.tolist()}, V={self.V.tolist()}, b_tilde={self.b_tilde.tolist()}, "
                f"umax={self.umax}, dmax={self.dmax}, region={self.region})")


def x0_inradius(lam, V, b_tilde, v_max: float) -> float:
    """Inradius of ``X_0 = R(inf)`` (both modes unstable): ``min_eta h_R(inf)(eta)``.

    Trapezoid rule on a log-spaced grid, accurate to ~1e-5 relative: plenty for choosing
    a safe region well inside ``X_0``.
    """
    span = 40.0 / np.min(lam)
    tau = np.concatenate([[0.0], np.geomspace(1e-7 * span, span, 4000)])
    eta = unit(np.linspace(0.0, np.pi, 180, endpoint=False))
    c = (eta @ V) * b_tilde  # (k, 2)
    g = np.abs(c @ np.exp(-np.outer(lam, tau)))  # (k, len(tau))
    return float(v_max * np.min(np.trapezoid(g, tau, axis=-1)))


def make_system(lam, V, b_tilde, umax: float, dmax: float, region: dict) -> System:
    """A :class:`System` from explicit parts (for hand-written cases and @example)."""
    lam, V, b_tilde = (np.asarray(a, float) for a in (lam, V, b_tilde))
    A = V @ np.diag(lam) @ np.linalg.inv(V)
    model = AxisModel.build(A, V @ b_tilde, umax, dmax, **region)
    return System(lam, V, b_tilde, umax, dmax, region, model)


KINDS = ("stable", "zero-stable", "zero-unstable", "saddle", "unstable", "any")


def _eigenvalues(draw, kind: str) -> np.ndarray:
    mag = st.floats(0.05, 5.0)
    gap = 0.05
    if kind == "stable":
        a, b = -draw(mag), -draw(mag)
    elif kind == "zero-stable":
        a, b = 0.0, -draw(mag)
    elif kind == "zero-unstable":
        a, b = 0.0, draw(mag)
    elif kind == "saddle":
        a, b = -draw(mag), draw(mag)
    elif kind == "unstable":
        a, b = draw(mag), draw(mag)
    else:
        any_lam = st.one_of(st.just(0.0), mag, mag.map(lambda v: -v))
        a, b = draw(any_lam), draw(any_lam)
    assume(abs(a - b) >= gap)
    return np.sort([a, b])


def built_system(lam, V, b_tilde, umax: float, dmax: float, region_kind: str, alpha: float, factors) -> System:
    """The :class:`System` a strategy drew: ``W`` a ball of radius ``alpha``, or a weighted ball or
    box of half-sizes ``alpha * factors``."""
    if region_kind == "ball":
        region = {"alpha": alpha}
    elif region_kind == "weighted-ball":
        region = {"scales": (alpha * factors).tolist()}
    else:
        region = {"limits": (alpha * factors).tolist()}
    try:
        return make_system(lam, V, b_tilde, umax, dmax, region)
    except ModelError as err:  # pragma: no cover - the strategies are meant to avoid this
        raise AssertionError(f"strategy built a refused model: {err.key}: {err}") from err


@st.composite
def systems(draw, kinds=KINDS, regions=("ball", "weighted-ball", "box")) -> System:
    """Random controllable 2-state axes with distinct real eigenvalues.

    ``V`` has unit columns at an angle in [0.1 pi, 0.9 pi] (condition number < 7),
    ``b_tilde = V^-1 B`` has components of magnitude in [0.3, 3] (controllable),
    ``umax`` in [0.5, 3], ``dmax`` in [0.05, 0.9] umax. For two unstable modes the
    safe region is scaled to fit inside the bounded ``X_0`` (else no finite t_max).
    """
    kind = draw(st.sampled_from(kinds))
    lam = _eigenvalues(draw, kind)
    th = draw(st.floats(0.0, np.pi))
    delta = draw(st.floats(0.1 * np.pi, 0.9 * np.pi))
    V = np.column_stack([unit(th), unit(th + delta)])
    V[np.abs(V) < 1e-12] = 0.0  # no subnormal entries: they would make subnormal eigenvalues
    assert np.linalg.cond(V) < 50
    signs = draw(st.tuples(st.sampled_from([-1.0, 1.0]), st.sampled_from([-1.0, 1.0])))
    b_tilde = np.array(signs) * np.array([draw(st.floats(0.3, 3.0)), draw(st.floats(0.3, 3.0))])
    umax = draw(st.floats(0.5, 3.0))
    dmax = draw(st.floats(0.05, 0.9)) * umax
    alpha = draw(st.floats(0.05, 2.0))
    region_kind = draw(st.sampled_from(regions))
    factors = np.array([draw(st.floats(0.5, 2.0)), draw(st.floats(0.5, 2.0))])
    if np.all(lam > 0):
        # X_0 is bounded: keep W strictly inside it (W lies in the ball of radius 2*sqrt(2)*alpha).
        inside = x0_inradius(lam, V, b_tilde, umax - dmax) / (2 * np.sqrt(2))
        alpha = min(draw(st.floats(0.05, 0.8)) * inside, alpha)
    return built_system(lam, V, b_tilde, umax, dmax, region_kind, alpha, factors)




# ----------------------------------------------------------------------------
# Axes of order n >= 3
# ----------------------------------------------------------------------------


def plan_state_n(A, B, v_max: float, sign: float, switches, t_go: float) -> np.ndarray:
    """The state that the bang-bang plan ``sign``, ``switches`` (ascending), ``t_go`` brings
    exactly to the origin: ``x = -v_max sign sum_k (-1)^k int_{t_k}^{t_{k+1}} e^{-A tau} B dtau``
    (built backwards from the origin, as :func:`plan_state`)."""
    edges = [0.0, *switches, t_go]
    arcs = enumerate(zip(edges[:-1], edges[1:]))
    return -v_max * sign * sum((-1) ** k * arc_integral(A, B, a, b) for k, (a, b) in arcs)


def run_plan_n(A, B, x, v_max: float, sign: float, switches, t_go: float) -> np.ndarray:
    """Exact forward integration from ``x`` of ``v = sign v_max (-1)^(switches passed)`` until ``t_go``."""
    edges = [0.0, *switches, t_go]
    return propagate_piecewise(A, B, x, edges, [sign * v_max * (-1) ** k for k in range(len(edges) - 1)])


def lp_feasible(A, B, v_max: float, x, T: float, steps: int) -> bool:
    """Can ``|v| <= v_max``, constant on ``steps`` equal steps of ``[0, T]``, bring ``x`` to the origin
    at ``T``? A linear program (scipy's HiGHS) on the exact discretisation (``expm``): the least
    largest residual ``s`` of the end-point equations, each scaled to unit size, is at most 1e-12.
    (Asking for the equations as constraints instead leaves the answer to HiGHS's feasibility
    tolerance, 1e-7, which lets close eigenvalues reach the origin 1e-5 early, and near the
    minimum time to its numerical-difficulty status.)"""
    from scipy.optimize import linprog

    A = np.asarray(A, float)
    n = A.shape[0]
    M = np.zeros((n + 1, n + 1))
    M[:n, :n] = A
    M[:n, n] = np.asarray(B, float)
    E = expm(M * (T / steps))
    Ad, Bd = E[:n, :n], E[:n, n]
    cols = np.empty((n, steps))  # x_N = Ad^N x + sum_k Ad^(N-1-k) Bd v_k
    col = Bd.copy()
    for k in range(steps - 1, -1, -1):
        cols[:, k] = col
        col = Ad @ col
    rhs = -np.linalg.matrix_power(Ad, steps) @ np.asarray(x, float)
    size = np.maximum(np.abs(cols).max(axis=1), np.abs(rhs))
    C, d, one = cols / size[:, None], rhs / size, np.ones((n, 1))
    cost = np.zeros(steps + 1)
    cost[-1] = 1.0  # variables (v_0 .. v_{N-1}, s): min s, -s <= C v - d <= s
    res = linprog(cost, A_ub=np.block([[C, -one], [-C, -one]]), b_ub=np.concatenate([d, -d]),
                  bounds=[(-v_max, v_max)] * steps + [(0.0, None)], method="highs",
                  options={"primal_feasibility_tolerance": 1e-10, "dual_feasibility_tolerance": 1e-10})
    assert res.status == 0, f"linear program failed at T = {T}: {res.message}"
    return bool(res.x[-1] <= 1e-12)


def lp_min_time(A, B, v_max: float, x, lo: float, hi: float, steps: int = 200, rtol: float = 1e-9) -> float:
    """The minimum time by linear programming on a time grid: bisection on ``T`` in ``[lo, hi]``
    (widened until it brackets) of :func:`lp_feasible`. Piecewise-constant inputs are admissible,
    so the result is at least the true minimum time; a grid step ``T / steps`` more is always enough
    (a cell holding a switch takes the switch's average), and in practice the excess is about 1 %
    of a step."""
    while lp_feasible(A, B, v_max, x, lo, steps) and lo > 0:
        lo *= 0.5
    while not lp_feasible(A, B, v_max, x, hi, steps):
        lo, hi = hi, 2 * hi
    while hi - lo > rtol * hi:
        mid = 0.5 * (lo + hi)
        if lp_feasible(A, B, v_max, x, mid, steps):
            hi = mid
        else:
            lo = mid
    return hi


def sphere_max_reference(F, n: int, count: int = 20000, seed: int = 0, starts: int = 8) -> tuple[float, np.ndarray]:
    """Max of a vectorised even ``F(eta)`` over unit ``eta`` in ``R^n``, independently of
    ``policies.sets``: ``count`` random directions, then Nelder-Mead (scipy) on ``F(y / |y|)`` from the
    ``starts`` best of them that lie apart (0.1 rad). Returns ``(value, eta)``; the value is a lower
    bound of the maximum, within about 1e-12 of it for a smooth peak."""
    from scipy.optimize import minimize

    eta = np.random.default_rng(seed).standard_normal((count, n))
    eta /= np.linalg.norm(eta, axis=1, keepdims=True)
    vals = np.asarray(F(eta), float)
    picked: list[int] = []
    for k in np.argsort(vals)[::-1]:
        if all(abs(float(eta[k] @ eta[j])) < np.cos(0.1) for j in picked):
            picked.append(int(k))
        if len(picked) == starts:
            break
    best = (float(vals[picked[0]]), eta[picked[0]])
    for k in picked:
        res = minimize(lambda y: -float(F((y / np.linalg.norm(y))[None])[0]), eta[k], method="Nelder-Mead",
                       options={"xatol": 1e-14, "fatol": 1e-17, "maxiter": 20000, "maxfev": 20000})
        if -res.fun > best[0]:
            best = (float(-res.fun), res.x / np.linalg.norm(res.x))
    return best


def design_or_reject(model, *args):
    """``policies.sets.design``, with an axis refused as too thin to resolve (``THINNEST``) rejected
    as an example: such axes lie outside what the design computes, and
    ``test_sets_n.py::test_a_too_thin_S_star_is_refused`` checks the refusal itself."""
    from policies.sets import design

    try:
        return design(model, *args)
    except ModelError as err:
        if "thinner than the design resolves" not in err.message:
            raise
        assume(False)


def krylov_frame(model, t: float) -> np.ndarray:
    """``K`` (rows ``q_k / w_k``): the orthonormal Krylov directions ``q_k`` of ``B``, ``AB``, ...
    over the widths ``w_k`` of ``R(t)`` along them, each by quadrature of ``|q_k' e^{-A tau} B|``
    (scipy, independently of ``policies.sets``; ``e^{-A tau} B`` from the eigen-decomposition
    ``A = P diag(lam) P^-1``). Over ``mu`` with ``eta = mu @ K`` a thin ``R(t)`` is as wide in every
    direction, so a reference search there samples its thin directions too: ``K`` is a change of
    variables of that search, which needs the widths only roughly."""
    n = model.n
    cols = [np.linalg.matrix_power(model.A, k) @ model.B for k in range(n)]
    Q = np.linalg.qr(np.stack([c / np.linalg.norm(c) for c in cols], axis=1))[0]
    b = np.linalg.solve(model.P, model.B)

    def width(q, floor):
        c = (q @ model.P) * b
        return model.v_max * quad(lambda tau: abs(float(c @ np.exp(-model.lam * tau))), 0.0, t,
                                  epsabs=floor, epsrel=1e-10, limit=200)[0]

    first = width(Q[:, 0], 0.0)
    widths = [first] + [width(q, 1e-15 * first) for q in Q.T[1:]]  # thin ones to 1e-15 of the widest
    return Q.T / np.array(widths)[:, None]


def x0_inradius_n(lam, V, b_tilde, v_max: float, count: int = 2000) -> float:
    """Inradius of ``X_0 = R(inf)`` of an axis whose modes are all unstable, any order:
    ``min_eta h_R(inf)(eta)`` over ``count`` fixed random directions (trapezoid rule as
    :func:`x0_inradius`). An overestimate by the directions' spacing: callers keep a margin."""
    span = 40.0 / np.min(lam)
    tau = np.concatenate([[0.0], np.geomspace(1e-7 * span, span, 4000)])
    eta = np.random.default_rng(1).standard_normal((count, len(lam)))
    eta /= np.linalg.norm(eta, axis=1, keepdims=True)
    g = np.abs(((eta @ V) * b_tilde) @ np.exp(-np.outer(lam, tau)))
    return float(v_max * np.min(np.trapezoid(g, tau, axis=-1)))


KINDS_N = ("stable", "zero-stable", "mixed", "unstable", "any")


def _eigenvalues_n(draw, kind: str, n: int, gap: float) -> np.ndarray:
    mag = st.floats(0.1, 5.0)
    if kind == "stable":
        lam = [-draw(mag) for _ in range(n)]
    elif kind == "zero-stable":
        lam = [0.0] + [-draw(mag) for _ in range(n - 1)]
    elif kind == "mixed":  # at least one unstable and one stable or neutral mode
        lam = [draw(mag), draw(st.one_of(st.just(0.0), mag.map(lambda v: -v)))]
        lam += [draw(st.one_of(st.just(0.0), mag, mag.map(lambda v: -v))) for _ in range(n - 2)]
    elif kind == "unstable":
        lam = [draw(mag) for _ in range(n)]
    else:
        lam = [draw(st.one_of(st.just(0.0), mag, mag.map(lambda v: -v))) for _ in range(n)]
    lam = np.sort(lam)
    assume(np.min(np.diff(lam)) >= gap)
    return lam


@st.composite
def systems_n(draw, n: int = 3, kinds=KINDS_N, regions=("ball", "weighted-ball", "box"), gap: float = 0.2) -> System:
    """Random controllable n-state axes (n >= 3) with distinct real eigenvalues (1/s) in
    ``[-5, 5]``, at least ``gap`` apart.

    ``V = I + 0.7 U`` (``U`` uniform in [-1, 1]) with unit columns and condition number < 25,
    ``b_tilde = V^-1 B`` with components of magnitude in [0.3, 3], ``umax`` in [0.5, 3],
    ``dmax`` in [0.05, 0.9] umax, ``W`` a ball, weighted ball or box of size ``alpha`` in
    [0.05, 2] times factors in [0.5, 2] per state. With all modes unstable ``W`` is scaled
    to fit well inside the bounded ``X_0``.
    """
    kind = draw(st.sampled_from(kinds))
    lam = _eigenvalues_n(draw, kind, n, gap)
    U = np.array([[draw(st.floats(-1.0, 1.0)) for _ in range(n)] for _ in range(n)])
    V = np.eye(n) + 0.7 * U
    V /= np.linalg.norm(V, axis=0)
    V[np.abs(V) < 1e-12] = 0.0  # no subnormal entries: they would make subnormal eigenvalues
    assume(np.linalg.cond(V) < 25)
    signs = np.array([draw(st.sampled_from([-1.0, 1.0])) for _ in range(n)])
    b_tilde = signs * np.array([draw(st.floats(0.3, 3.0)) for _ in range(n)])
    umax = draw(st.floats(0.5, 3.0))
    dmax = draw(st.floats(0.05, 0.9)) * umax
    alpha = draw(st.floats(0.05, 2.0))
    region_kind = draw(st.sampled_from(regions))
    factors = np.array([draw(st.floats(0.5, 2.0)) for _ in range(n)])
    if np.all(lam > 0):  # W lies in the ball of radius 2 sqrt(n) alpha
        inside = x0_inradius_n(lam, V, b_tilde, umax - dmax) / (2 * np.sqrt(n))
        alpha = min(draw(st.floats(0.05, 0.7)) * inside, alpha)
    return built_system(lam, V, b_tilde, umax, dmax, region_kind, alpha, factors)


def quadrotor_axis(k: float = 0.4, tau: float = 0.08, umax: float = 5.0, dmax: float = 1.0,
                   region: dict | None = None) -> AxisModel:
    """A quadrotor axis with linear drag ``k`` (1/s) and a first-order actuator lag ``tau`` (s):
    state (position m, velocity m/s, actuator acceleration m/s^2), ``A = [[0, 1, 0], [0, -k, 1],
    [0, 0, -1/tau]]``, ``B = [0, 0, 1/tau]``, ``umax``, ``dmax`` in m/s^2. Default ``W``: the
    weighted ball of 1 m, 1.5 m/s and 20 m/s^2 (the actuator state of ``R(t)`` grows like
    ``v_max e^{t/tau}``, so its limit decides ``t_max`` unless it is wide)."""
    A = [[0.0, 1.0, 0.0], [0.0, -k, 1.0], [0.0, 0.0, -1.0 / tau]]
    return AxisModel.build(A, [0.0, 0.0, 1.0 / tau], umax, dmax, **(region or {"scales": [1.0, 1.5, 20.0]}))


def shared_scenario(default_duration: float, **overrides):
    """``scenarios/fleet-30-shared.toml`` for ``default_duration`` s unless ``duration`` is
    overridden, with dotted overrides given as keywords (``__`` for the dot:
    ``channel__bitrate=1e6``)."""
    from fleet_sim.scenario import load_scenario

    base = {"duration": default_duration}
    base.update({k.replace("__", "."): v for k, v in overrides.items()})
    return load_scenario(Path(__file__).resolve().parents[1] / "scenarios" / "fleet-30-shared.toml", base)


def unconstrained(scenario):
    """``scenario`` (loaded) on an unconstrained channel: its ``[scheduler]`` and the
    channel's ``bitrate`` and ``packet_overhead`` removed, the rest as it was."""
    from fleet_sim.scenario import parse_scenario

    data = dict(scenario.source)
    data.pop("scheduler")
    data["channel"] = {k: v for k, v in data["channel"].items() if k not in ("bitrate", "packet_overhead")}
    return parse_scenario(data, file="free")
