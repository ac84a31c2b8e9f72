"""Support functions of the paper's sets and the offline design.

Everything here is computed once, offline, per axis model.

In eigen-coordinates (``P^-1 B = 1``, see :mod:`policies.model`) the switching
function of a direction ``eta`` is a sum of exponentials,

    eta' e^{-A tau} B = sum_i c_i e^{-lam_i tau},     c = P' eta,

so the support functions

    h_R(t)(eta)   = v_max int_0^t |eta' e^{-A tau} B| dtau      (reachable set R(t))
    h_A_D(t)(eta) = dmax  int_0^t |eta' e^{A s} B| ds           (attainable set A_D(t))

are integrals of ``|sum_i c_i e^{-r_i tau}|`` (``r = lam`` or ``r = -lam``). Between
the zeros of the switching function (at most ``n - 1``; in closed form for
``n = 2``, isolated exactly for larger ``n``: :mod:`policies._expsum`) every piece
integrates exactly, so no quadrature is involved. The gradient of a support function
in ``eta`` is its boundary point and its Hessian is a sum over the zeros, both in
closed form too.

Containment of convex symmetric sets, ``P ⊆ Q``, holds iff ``h_P <= h_Q`` on the
unit sphere; the worst direction is found by a dense search refined around its
peaks: for ``n = 2`` a grid of angles zoomed in, for ``n = 3, 4`` a cover of the
sphere with a known covering radius and Newton's method on the sphere
(:func:`max_over_directions`), whose accuracy the design reports.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from scipy.special import exprel

from . import _expsum
from .model import AxisModel, ModelError

__all__ = [
    "abs_exp_integral",
    "support_R",
    "support_AD",
    "boundary_point_R",
    "boundary_point_AD",
    "max_over_directions",
    "Sampling",
    "Design",
    "design",
]


def brentq(*args, **kwargs):
    """:func:`scipy.optimize.brentq`, imported on first use: a run whose designs come
    from the design cache never loads ``scipy.optimize`` (a fifth of a second)."""
    from scipy.optimize import brentq as root

    return root(*args, **kwargs)


def minimize(*args, **kwargs):
    """:func:`scipy.optimize.minimize`, imported on first use (see :func:`brentq`)."""
    from scipy.optimize import minimize as least

    return least(*args, **kwargs)


# ----------------------------------------------------------------------------
# Exact integrals of |sum_i c_i exp(-r_i tau)|
# ----------------------------------------------------------------------------
def _exp_integral(r: np.ndarray, a: np.ndarray, b) -> np.ndarray:
    """``int_a^b exp(-r tau) dtau``, elementwise; ``b`` may be ``inf`` when ``r > 0``."""
    if np.isscalar(b) and np.isinf(b):
        return np.exp(-r * a) / r
    width = b - a
    return np.exp(-r * a) * width * exprel(-r * width)


def _zeros(c: np.ndarray, r: np.ndarray, t: float) -> np.ndarray:
    """Zeros in ``(0, t)`` of ``g(tau) = sum_i c_i exp(-r_i tau)`` for n <= 2, in closed form.

    Shape (..., n) -> (..., n - 1), unused slots are ``nan``. (For larger ``n`` see
    :func:`_abs_exp_slopes`.)
    """
    n = c.shape[-1]
    if n == 1:
        return np.empty(c.shape[:-1] + (0,))
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = -c[..., 1] / c[..., 0]
        tz = np.log(ratio) / (r[1] - r[0])
    ok = (ratio > 0) & (tz > 0) & (tz < t)
    return np.where(ok, tz, np.nan)[..., None]


def abs_exp_integral(c: np.ndarray, r: np.ndarray, t: float) -> np.ndarray:
    """``J_i = int_0^t sign(g(tau)) exp(-r_i tau) dtau`` with ``g = sum_i c_i e^{-r_i tau}``.

    Then ``int_0^t |g| dtau = sum_i c_i J_i`` and ``J`` is, up to the bound, the
    eigen-coordinates of the boundary point in direction ``eta``.

    Parameters
    ----------
    c : ndarray, shape (..., n)
    r : ndarray, shape (n,)
        Rates (1/s); ``t = inf`` needs ``r > 0``.
    t : float
        Horizon (s), ``>= 0`` or ``inf``.

    Returns
    -------
    ndarray, shape (..., n)
    """
    return _abs_exp_parts(c, r, t)[0]


def _abs_exp_parts(c, r, t) -> tuple[np.ndarray, np.ndarray]:
    """:func:`abs_exp_integral` and the zeros of ``g`` it used, shape (..., n - 1) (``nan``
    in unused slots)."""
    return _abs_exp_slopes(c, r, t)[:2]


def _abs_exp_slopes(c, r, t) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """:func:`_abs_exp_parts` and ``g'`` at the zeros (n >= 3; ``None`` for n <= 2, whose
    callers compute it). For n >= 3 compiled, with the zeros isolated exactly
    (:func:`policies._expsum.abs_exp_rows`: a sum of ``n`` exponentials has at most
    ``n - 1`` zeros, separated by those of a sum of ``n - 1``); numpy for n <= 2."""
    c = np.asarray(c, dtype=float)
    r = np.asarray(r, dtype=float)
    n = c.shape[-1]
    if t == 0:
        return np.zeros_like(c), np.full(c.shape[:-1] + (n - 1,), np.nan), None
    if n >= 3:
        flat = np.ascontiguousarray(c.reshape(-1, n))
        J, Z, slope = np.empty_like(flat), np.empty((flat.shape[0], n - 1)), np.empty((flat.shape[0], n - 1))
        _expsum.abs_exp_rows(flat, np.ascontiguousarray(r), float(t), J, Z, slope)
        shape = c.shape[:-1]
        return J.reshape(c.shape), Z.reshape(shape + (n - 1,)), slope.reshape(shape + (n - 1,))
    zeros = _zeros(c, r, t)
    z = np.sort(np.where(np.isnan(zeros), t, zeros), axis=-1)  # unused zeros become empty pieces at t
    starts = np.concatenate([np.zeros(c.shape[:-1] + (1,)), z], axis=-1)  # (..., n)
    ends = np.concatenate([z, np.full(c.shape[:-1] + (1,), t)], axis=-1)
    # Sign of g on each piece, at a point inside it (the last piece may be infinite).
    probe = np.where(np.isfinite(ends), 0.5 * (starts + ends), starts + 1.0)
    g_probe = np.einsum("...i,...pi->...p", c, np.exp(-probe[..., None] * r))
    sign = np.sign(g_probe)
    J = np.zeros_like(c)
    for p in range(starts.shape[-1]):
        a = starts[..., p, None]
        b = ends[..., p, None]
        finite_a = np.where(np.isfinite(a), a, 0.0)
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            bounded = _exp_integral(r, finite_a, np.where(np.isfinite(b), b, finite_a))
            to_inf = np.exp(-r * finite_a) / r  # only used where b = inf (then r > 0)
        piece = np.where(np.isinf(b), np.where(np.isinf(a), 0.0, to_inf), bounded)
        J += sign[..., p, None] * piece
    return J, zeros, None


def _coefficients(model: AxisModel, eta: np.ndarray) -> np.ndarray:
    """``c = P' eta`` for directions ``eta`` of shape (..., n)."""
    return np.asarray(eta, dtype=float) @ model.P


def support_R(model: AxisModel, eta: np.ndarray, t: float) -> np.ndarray:
    """Support function of ``R(t)`` (v-system reachable set), shape (..., n) -> (...)."""
    c = _coefficients(model, eta)
    return model.v_max * np.sum(c * abs_exp_integral(c, model.lam, t), axis=-1)


def support_AD(model: AxisModel, eta: np.ndarray, t: float, bound: float | None = None) -> np.ndarray:
    """Support function of ``A_D(t)`` (attainable set of the disturbance with u = 0).

    ``bound`` replaces ``dmax`` (e.g. ``2 dmax`` for a deviation set).
    """
    c = _coefficients(model, eta)
    scale = model.dmax if bound is None else bound
    return scale * np.sum(c * abs_exp_integral(c, -model.lam, t), axis=-1)


def boundary_point_R(model: AxisModel, eta: np.ndarray, t: float) -> np.ndarray:
    """Point of ``∂R(t)`` where the outward normal is ``eta``; shape (..., n)."""
    c = _coefficients(model, eta)
    return model.v_max * model.from_eigen(abs_exp_integral(c, model.lam, t))


def boundary_point_AD(model: AxisModel, eta: np.ndarray, t: float) -> np.ndarray:
    """Point of ``∂A_D(t)`` with outward normal ``eta``; shape (..., n)."""
    c = _coefficients(model, eta)
    J = abs_exp_integral(c, -model.lam, t)  # int_0^t sign(.) e^{lam s} ds
    return model.dmax * model.from_eigen(J)


# ----------------------------------------------------------------------------
# Objectives over directions, with exact derivatives
# ----------------------------------------------------------------------------
class _Node:
    """A function ``F(eta)`` of directions ``eta`` (k, n) -> (k,), even in ``eta``.

    Calling it gives the value (the arithmetic of the design's comparisons);
    ``derivs(eta, hess)`` gives the value, the gradient (k, n) and, if ``hess``, the
    Hessian (k, n, n), all in closed form: the gradient of a support function is its
    boundary point, its Hessian ``2 bound sum_z v_z v_z' / |g'(tau_z)|`` over the zeros
    ``tau_z`` of the switching function ``g`` (``v_z`` the input direction there).
    """

    def __call__(self, eta):
        raise NotImplementedError

    def derivs(self, eta, hess: bool):
        raise NotImplementedError


class _Support(_Node):
    """``h_R(t)`` (``forward=False``) or ``h_A_D(t)`` with bound ``bound`` (default dmax)."""

    def __init__(self, model: AxisModel, t: float, forward: bool, bound: float | None = None):
        self.model, self.t, self.forward, self.bound = model, t, forward, bound

    def __call__(self, eta):
        if self.forward:
            return support_AD(self.model, eta, self.t, bound=self.bound)
        return support_R(self.model, eta, self.t)

    def derivs(self, eta, hess):
        m = self.model
        c = _coefficients(m, eta)
        r = -m.lam if self.forward else m.lam
        scale = (m.dmax if self.bound is None else self.bound) if self.forward else m.v_max
        J, z, rate = _abs_exp_slopes(c, r, self.t)
        value = scale * np.sum(c * J, axis=-1)
        grad = scale * (J @ m.P.T)
        if not hess:
            return value, grad, None
        ok = np.isfinite(z)
        E = np.exp(-np.where(ok, z, 0.0)[..., None] * r)  # (k, n-1, n): e^{-r tau_z}
        if rate is None:
            rate = -np.einsum("...i,...zi->...z", c * r, E)  # g'(tau_z)
        weight = np.where(ok, 2.0 * scale / np.maximum(np.abs(rate), 1e-300), 0.0)
        V = E @ m.P.T  # the input direction at each zero, in state coordinates
        return value, grad, np.einsum("...z,...zi,...zj->...ij", weight, V, V)


class _Linear(_Node):
    """``F(eta @ K)``: a node seen through a linear map of the directions."""

    def __init__(self, node: _Node, K: np.ndarray):
        self.node, self.K = node, K

    def _map(self, eta):
        return np.asarray(eta) @ self.K

    def __call__(self, eta):
        return self.node(self._map(eta))

    def derivs(self, eta, hess):
        value, g, H = self.node.derivs(self._map(eta), hess)
        K = self.K
        return value, g @ K.T, None if H is None else np.einsum("ab,...bc,dc->...ad", K, H, K)


class _Turned(_Linear):
    """``F(e^{A's} eta)``: a node seen through the off-phase's flow (``s`` in s)."""

    def __init__(self, node: _Node, model: AxisModel, s: float):
        super().__init__(node, (model.P * np.exp(model.lam * s)) @ model.P_inv)  # e^{A's} eta = eta @ K
        self.model, self.s = model, s

    def _map(self, eta):
        return _expAT(self.model, self.s, eta)


class _Norm(_Node):
    """``|eta * scales|`` (``scales`` (n,) or 1): an ellipsoid's support, or ``|eta|``."""

    def __init__(self, scales=None, region=None):
        self.scales, self.region = (1.0 if scales is None else np.asarray(scales)), region

    def __call__(self, eta):
        if self.region is not None:
            return self.region.support(eta)
        return np.linalg.norm(eta, axis=-1)

    def derivs(self, eta, hess):
        u = np.asarray(eta) * self.scales
        value = np.linalg.norm(u, axis=-1)
        unit_u = u / value[..., None]
        grad = unit_u * self.scales
        if not hess:
            return value, grad, None
        n = u.shape[-1]
        S = np.eye(n) * self.scales
        inner = (np.eye(n) - unit_u[..., :, None] * unit_u[..., None, :]) / value[..., None, None]
        return value, grad, S @ inner @ S


class _Combine(_Node):
    """``a + b``, ``a - b``, ``k a`` (``b`` None), ``a / b`` or ``a - k`` (``op``)."""

    def __init__(self, op: str, a: _Node, b: _Node | None = None, k: float = 0.0):
        self.op, self.a, self.b, self.k = op, a, b, k

    def __call__(self, eta):
        a = self.a(eta)
        if self.op == "+":
            return a + self.b(eta)
        if self.op == "-":
            return a - self.b(eta)
        if self.op == "/":
            return a / self.b(eta)
        if self.op == "*":
            return self.k * a
        return a - self.k  # "shift"

    def derivs(self, eta, hess):
        va, ga, Ha = self.a.derivs(eta, hess)
        if self.op in ("*", "shift"):
            if self.op == "shift":
                return va - self.k, ga, Ha
            return self.k * va, self.k * ga, None if Ha is None else self.k * Ha
        vb, gb, Hb = self.b.derivs(eta, hess)
        if self.op == "+":
            return va + vb, ga + gb, None if Ha is None else Ha + Hb
        if self.op == "-":
            return va - vb, ga - gb, None if Ha is None else Ha - Hb
        value = va / vb
        grad = (ga - value[..., None] * gb) / vb[..., None]
        if Ha is None:
            return value, grad, None
        outer = grad[..., :, None] * gb[..., None, :]
        H = (Ha - value[..., None, None] * Hb - outer - np.swapaxes(outer, -1, -2)) / vb[..., None, None]
        return value, grad, H


def _ratio(num: _Node, region) -> _Node:
    """``num / h_W - 1``: positive where the set of support ``num`` leaves ``W``."""
    den = _Norm(getattr(region, "scales", None), region)
    return _Combine("shift", _Combine("/", num, den), k=1.0)


# ----------------------------------------------------------------------------
# Search over directions
# ----------------------------------------------------------------------------
@dataclass(frozen=True)
class _Cover:
    """Unit directions covering half the sphere S^{n-1} (the objectives are even).

    The cubed sphere with equal angles: on each face ``x_i = 1`` of the cube, the
    centres of ``q^(n-1)`` cells of equal angular width ``pi / (2 q)``. A unit vector
    lies within half a cell of a centre in every face angle, and a face angle moves
    the direction by at most as much, so the covering radius is at most
    ``radius = (n - 1) pi / (4 q)`` rad (measured: 0.0307 rad for n = 3, q = 36,
    against the bound 0.0436).
    """

    points: np.ndarray  # (N, n)
    neighbours: np.ndarray  # (N, k): indices of the nearest points (up to sign)
    radius: float


@functools.lru_cache(maxsize=None)
def _cover(n: int, q: int) -> _Cover:
    from scipy.spatial import cKDTree

    angles = (np.arange(q) + 0.5) * (np.pi / (2 * q)) - np.pi / 4
    grid = np.stack(np.meshgrid(*([np.tan(angles)] * (n - 1)), indexing="ij"), axis=-1).reshape(-1, n - 1)
    pts = np.concatenate([np.insert(grid, i, 1.0, axis=1) for i in range(n)])
    pts /= np.linalg.norm(pts, axis=1, keepdims=True)
    k = 3 ** (n - 1)  # itself and the cells around it
    _, idx = cKDTree(np.concatenate([pts, -pts])).query(pts, k=k + 1)
    neighbours = idx[:, 1:] % pts.shape[0]
    for arr in (pts, neighbours):
        arr.setflags(write=False)
    return _Cover(pts, neighbours, (n - 1) * np.pi / (4 * q))


_COVER_SIZE = {3: (12, 36), 4: (6, 16)}  # q of the coarse and of the fine cover, per order


def _sphere_max(F: _Node, n: int, refine: bool = True, starts: np.ndarray | None = None, scale: float = 0.0):
    """Maximise the even objective ``F`` over the unit sphere (n >= 3).

    The fine cover is evaluated with gradients. Its discrete peaks (no neighbour
    higher) within ``L radius`` of its best value are refined, ``L`` being the largest
    gradient seen on the cover: by the first-order bound, a cap of the cover around a
    higher maximum would hold a cover value above that. Each is refined by Newton's
    method on the sphere with the exact Hessian. Without ``refine`` (a quick scan):
    the coarse cover, and only its two best peaks refined; or, given ``starts``
    (maxima of a nearby objective, tracked along a scan), the starts and only the
    cover's peaks above them. Rounding is taken as ``eps`` times the largest ``|F|`` on
    the cover or ``scale`` (the size of the terms ``F`` is computed from), whichever
    is larger.

    Returns
    -------
    value : float
    eta : ndarray (n,)
    info : dict
        ``cover_points``, ``covering_radius`` (rad, a bound), ``cover_best``,
        ``first_order_bound`` (``L radius``: how far above ``cover_best`` a maximum could
        be by the cover alone, with ``L`` estimated on the cover), ``peaks_refined``,
        ``value_error`` (estimated error of the refined maximum: Newton's predicted
        gain from the last iterate, and the spread of the converged refinements that met
        at it).
    """
    cover = _cover(n, _COVER_SIZE[n][1 if refine else 0])
    values, grads, _ = F.derivs(cover.points, hess=False)
    best = int(np.argmax(values))
    L = float(np.max(np.linalg.norm(grads, axis=-1)))  # 0-homogeneous F: the gradient is tangential
    bound = L * cover.radius
    info = {"cover_points": cover.points.shape[0], "covering_radius": cover.radius,
            "cover_best": float(values[best]), "first_order_bound": bound}
    scale = max(float(np.max(np.abs(values))), scale, 1e-300)
    top = float(values[best])
    refined = []  # (eta, value, error) of every refinement
    if starts is not None:  # earlier maxima of a nearby objective: refined first, they may rule out peaks
        refined.append(_refine(F, np.asarray(starts, dtype=float).reshape(-1, n), scale))
        top = max(top, float(np.max(refined[0][1])))
    peak = values >= np.max(values[cover.neighbours], axis=1)
    # A quick search that tracks a maximum only climbs the cover's peaks that stand above it.
    cand = np.flatnonzero(peak & (values >= top - (bound if refine or starts is None else 0.0)))
    if starts is not None:  # a peak of the cover next to a refined start climbs to the same maximum
        near = np.max(np.abs(cover.points[cand] @ refined[0][0].T), axis=1) >= np.cos(2 * cover.radius)
        cand = cand[~near]
    cand = cand[np.argsort(values[cand])[::-1][: 8 if refine else 2]]
    if cand.size:
        refined.append(_refine(F, cover.points[cand], scale))
    eta, val, err = (np.concatenate(parts) for parts in zip(*refined))
    k = int(np.argmax(val))
    if val[k] < values[best]:  # cannot happen (refinement only ascends), but never report less
        eta, val, err, k = cover.points[[best]], values[[best]], np.array([bound]), 0
    rounding = 4 * np.finfo(float).eps * max(abs(float(val[k])), scale)
    # Refinements that met at the same point and converged there (a refinement stopped by
    # its iteration limit next to a kink is only a lower value, not a second estimate).
    met = (np.abs(np.abs(eta @ eta[k]) - 1.0) < 1e-10) & (err <= rounding)
    met[k] = True
    spread = float(np.max(val[k] - val[met]))
    info.update(peaks_refined=int(eta.shape[0]), value_error=float(max(err[k], spread, rounding)))
    return float(val[k]), eta[k], info


def _refine(F: _Node, eta: np.ndarray, scale: float, iters: int = 40):
    """Newton's method on the sphere for local maxima of ``F`` from each row of ``eta``.

    The tangent Hessian's eigenvalues are made negative (a saddle-free Newton step
    climbs everywhere), steps are retracted onto the sphere and halved until ``F``
    does not drop. A point is done when the gain Newton's model predicts is below
    rounding (``scale`` is the size of ``F``'s values). Returns the points, their
    values and the estimated error of each value (that predicted gain).
    """
    eta = eta / np.linalg.norm(eta, axis=-1, keepdims=True)
    val, g, H = F.derivs(eta, hess=True)
    n = eta.shape[-1]
    tiny = 4 * np.finfo(float).eps * scale
    err = np.full(eta.shape[0], np.inf)
    active = np.ones(eta.shape[0], dtype=bool)
    radius = np.full(eta.shape[0], 0.5)  # trust radius (rad)
    for _ in range(iters):
        a = np.flatnonzero(active)
        if a.size == 0:
            break
        e = eta[a]
        proj = np.eye(n) - e[:, :, None] * e[:, None, :]
        gt = np.einsum("kij,kj->ki", proj, g[a])
        w, V = np.linalg.eigh(proj @ H[a] @ proj)
        scale_w = np.maximum(np.max(np.abs(w), axis=-1, keepdims=True), 1e-300)
        curv = np.maximum(np.abs(w), 1e-9 * scale_w)  # |eigenvalue|: a climbing step in every direction
        radial = np.abs(np.einsum("kij,ki->kj", V, e)) > 0.5  # the eigenvector along eta itself
        coef = np.where(radial, 0.0, np.einsum("kij,ki->kj", V, gt) / curv)
        step = np.einsum("kij,kj->ki", V, coef)
        gain = 0.5 * np.einsum("ki,ki->k", gt, step)  # Newton's predicted increase of F
        err[a] = np.abs(gain)
        length = np.linalg.norm(step, axis=-1)
        shrink = np.minimum(1.0, radius[a] / np.maximum(length, 1e-300))
        todo = np.abs(gain) > tiny
        moved = np.zeros(a.size, dtype=bool)
        for _ in range(12):
            rows = np.flatnonzero(todo & ~moved)
            if rows.size == 0:
                break
            trial = e[rows] + shrink[rows, None] * step[rows]
            trial /= np.linalg.norm(trial, axis=-1, keepdims=True)
            tv, tg, tH = F.derivs(trial, hess=True)
            ok = tv >= val[a[rows]]
            take = a[rows[ok]]
            eta[take], val[take], g[take], H[take] = trial[ok], tv[ok], tg[ok], tH[ok]
            moved[rows[ok]] = True
            shrink[rows[~ok]] *= 0.25
        radius[a] = np.where(moved & (shrink >= 1.0), 2 * radius[a], np.where(moved, radius[a], 0.25 * radius[a]))
        active[a[~moved | (shrink * length <= 1e-15)]] = False
    return eta, val, err


def max_over_directions(
    F: Callable[[np.ndarray], np.ndarray], n: int, directions: np.ndarray | None = None,
    refine: bool = True,
) -> tuple[float, np.ndarray]:
    """Maximise ``F(eta)`` over unit ``eta`` (``F`` even in ``eta``, vectorised).

    With ``directions`` given (e.g. a box's faces) only those are tried: exact.
    Otherwise a dense search is refined from its best candidates (``refine``;
    without, the dense search alone, for a quick scan): for n = 2 a grid of 720
    angles zoomed into around its peaks; for n >= 3 a cover of the sphere with Newton
    refinement, which needs ``F.derivs`` (the objectives of :func:`design` have it;
    see :func:`_sphere_max`). A plain callable is refined by Nelder-Mead instead.

    Returns
    -------
    (value, eta) : float, ndarray shape (n,)
    """
    if directions is not None:
        vals = F(directions)
        k = int(np.argmax(vals))
        return float(vals[k]), directions[k]
    if n == 2:
        count = 720
        theta = np.linspace(0.0, np.pi, count, endpoint=False)
        vals = F(np.stack([np.cos(theta), np.sin(theta)], axis=-1))
        step = theta[1] - theta[0]
        best = (float(np.max(vals)), theta[int(np.argmax(vals))])
        if not refine:
            return best[0], np.array([np.cos(best[1]), np.sin(best[1])])
        is_peak = (vals >= np.roll(vals, 1)) & (vals >= np.roll(vals, -1))
        peaks = np.flatnonzero(is_peak)
        peaks = peaks[np.argsort(vals[peaks])[::-1][:4]]
        # Zoom in on every candidate peak at once: each round evaluates a finer grid
        # (one vectorised call) around the current best angle of each peak.
        centre = theta[peaks]
        half = step
        offsets = np.linspace(-1.0, 1.0, 33)
        for _ in range(8):  # the interval shrinks 16x per round: 8 rounds reach ~1e-12 rad
            th = centre[:, None] + half * offsets[None, :]
            v = F(np.stack([np.cos(th), np.sin(th)], axis=-1).reshape(-1, 2)).reshape(th.shape)
            j = np.argmax(v, axis=1)
            centre = th[np.arange(th.shape[0]), j]
            half /= 16.0
            k = int(np.argmax(v[np.arange(th.shape[0]), j]))
            if v[k, j[k]] > best[0]:
                best = (float(v[k, j[k]]), float(centre[k]))
        return best[0], np.array([np.cos(best[1]), np.sin(best[1])])
    if hasattr(F, "derivs"):
        return _sphere_max(F, n, refine)[:2]
    cover = _cover(n, _COVER_SIZE[n][1])
    vals = F(cover.points)
    best_v, best_eta = float(np.max(vals)), cover.points[int(np.argmax(vals))]
    for k in np.argsort(vals)[::-1][:4] if refine else []:
        res = minimize(
            lambda e: -float(F(e / np.linalg.norm(e))), cover.points[k], method="Nelder-Mead",
            options={"xatol": 1e-12, "fatol": 1e-15, "maxiter": 4000},
        )
        if -res.fun > best_v:
            best_v, best_eta = float(-res.fun), res.x / np.linalg.norm(res.x)
    return best_v, best_eta


# ----------------------------------------------------------------------------
# Design
# ----------------------------------------------------------------------------
MEMBER_TOL = float(np.sqrt(np.finfo(float).eps))
"""Relative tolerance of the ``S*`` membership test ``t*(x) <= t_max_used``."""

@dataclass(frozen=True)
class Sampling:
    """How the feedback is implemented, for the robust margins.

    Attributes
    ----------
    period : float
        Feedback sample period while the link is on (s); 0 for ideal continuous feedback.
    latency : float
        One-way latency of a sample or a command (s).
    arrival_tolerance : float
        Extra radius (state units, 2-norm) of the ball around the origin in which
        an on-phase may end, on top of what sampling causes.
    lost_frames : int
        Consecutive lost samples during which the last plan keeps running.
    deferred : bool
        A plan's switch and arrival take effect at the next sample tick instead of at
        their own instants (commands only at the ticks): the control differs from the
        plan's for less than one ``period`` after each, which the margins add as
        :meth:`control_deviation` (docs/theory.md section 5.12).
    arrival_samples : int
        ``k``: a plan is final, and ends its on-phase at its arrival, when it arrives
        within ``k`` periods of acting; it then runs open loop, without samples
        (docs/theory.md Step 5).
    """

    period: float = 0.0
    latency: float = 0.0
    arrival_tolerance: float = 0.0
    lost_frames: int = 0
    deferred: bool = False
    arrival_samples: int = 1

    @property
    def horizon(self) -> float:
        """Longest open-loop stretch of a plan (s): from the sample it was made from
        until the next command acts, ``(1 + lost_frames) period + 2 latency``."""
        return (1 + self.lost_frames) * self.period + 2.0 * self.latency

    @property
    def arrival_horizon(self) -> float:
        """Longest open-loop stretch of the final plan of an on-phase (s): from the sample it
        was made from until its planned arrival, ``arrival_samples period + 2 latency``. A
        plan is final only when it arrives within ``arrival_samples`` periods of acting (the
        nominal plan, ``docs/theory.md`` Step 5), and it is made from a fresh sample, so lost
        frames do not lengthen it."""
        return self.arrival_samples * self.period + 2.0 * self.latency

    @property
    def final_span(self) -> float:
        """The final test's bound on a plan's time to go (s): ``arrival_samples period``."""
        return self.arrival_samples * self.period

    @property
    def reaction(self) -> float:
        """Longest time from the link switching on to the first command acting (s): the
        first good sample may come ``(1 + lost_frames)`` periods after the switch-on
        (a drone's deadline), and its command acts ``2 latency`` later; so it equals
        the :attr:`horizon`."""
        return self.horizon

    def control_deviation(self, model: AxisModel, eta: np.ndarray, arrival: bool = False) -> np.ndarray:
        """Support (state units, shape (...,)) of the set ``C(span)`` holding the deviation
        from the planned path that :attr:`deferred` switches and arrivals cause: the
        control is off the plan's by at most ``2 umax``, and only while the plan runs, so
        ``C(span) = (2 umax / dmax) A_D(span)``. During an on-phase a plan runs up to
        ``span = (1 + lost_frames) period`` after its command acts; at the end of an
        on-phase (``arrival``) the last plan arrives within ``arrival_samples`` periods of
        acting and its arrival takes effect at a tick, ``span = arrival_samples period``.
        0 when not deferred."""
        span = self.control_span(arrival)
        if span == 0:
            return np.zeros(np.shape(eta)[:-1])
        return support_AD(model, eta, span, bound=2 * model.umax)

    def control_span(self, arrival: bool = False) -> float:
        """The ``span`` (s) of :meth:`control_deviation`; 0 when not deferred."""
        if not self.deferred or self.period == 0:
            return 0.0
        return self.final_span if arrival else (1 + self.lost_frames) * self.period

    @property
    def ideal(self) -> bool:
        return self.horizon == 0 and self.reaction == 0 and self.arrival_tolerance == 0


@dataclass(frozen=True, eq=False)
class Design:
    """Offline design of one axis model (paper Sections III-V), plus margins.

    Attributes
    ----------
    t_max : float
        Eq. (12): largest ``t`` with ``R(t) ⊆ W``; ``S* = R(t_max)`` (s).
    t_off_ideal : float or None
        Eq. (14), ``t_off*(0)``: largest ``t`` with ``A_D(t) ⊆ S*`` (s); ``None``
        when feedback is never needed again once at the origin.
    eta_star : ndarray (n,) or None
        Direction in which ``A_D(t_off*)`` touches ``∂S*``.
    t_max_used : float
        The on-phase target ``S*_used = R(t_max_used)``, shrunk so that the
        deviations of a sampled implementation (the set ``2 A_D(horizon)``, with
        deferred switches also ``C``: :meth:`Sampling.control_deviation`)
        around it stay in ``W`` (s), and at most ``25 / lam_u`` with an unstable
        eigenvalue ``lam_u`` (so that ``S*`` keeps clear of the edge of ``X_0`` in
        floating point). Equal to ``t_max`` for ideal feedback otherwise.
    t_off : float or None
        The off-time actually used (s): from anywhere in the arrival set
        ``E = A_D(arrival_horizon) ⊕ C(period) ⊕ ball(arrival_tolerance)`` (``C``:
        deferred arrivals only) the state stays inside
        ``S*_used`` for ``t_off + reaction``. ``None`` if never needed.
    t_contact, eta_contact :
        Length ``t_off + reaction`` (s) of the worst off-phase, from the link
        switching off at the origin to the first command acting, and the
        direction in which ``A_D(t_contact)`` touches ``∂R(t_reach)``.
    arrival_radius : float
        Radius of the smallest ball around the origin holding ``E``.
    t_reach : float or None
        Min-max time (s) of the state the worst off-phase reaches: the longest
        on-phase that follows it. ``t_max`` for ideal feedback; below
        ``t_max_used`` with margins.
    t_off_origin : float or None
        The longest off-phase from the origin itself (s): ``A_D(t_off_origin +
        reaction) ⊆ S*_used``, eq. (14) with ``S*_used`` for ``S*``, less the reaction
        time; at least ``t_off``, which must hold from anywhere in ``E`` (the origin
        included). An axis whose state at ``t = 0`` is the origin may start in such an
        off-phase (``[fleet] start = "staggered"``). ``t_off_ideal`` for ideal feedback;
        ``None`` if never needed.
    accuracy : dict
        How well the maximisations over directions behind ``t_max``, ``t_off`` (and,
        with margins, ``t_max_used``, ``t_off_used``) were resolved. For n >= 3, per
        quantity: ``max`` (the maximum at the computed time: 0 when the sets touch),
        the cover's ``cover_points``, ``covering_radius`` (rad, a bound) and
        ``cover_best``, ``first_order_bound`` (how much higher than ``cover_best`` a
        maximum could be by the cover alone, gradient bound estimated on the cover),
        ``peaks_refined``, ``value_error`` (estimated error of the refined maximum:
        Newton's predicted gain and the spread of refinements that met) and
        ``t_error`` (s: ``value_error`` over the maximum's rate of change in time).
        A box ``W`` is tested on its faces' normals, exactly (``exact_directions``); for a
        weighted ball the cover behind ``t_max`` and ``t_max_used`` is one of the directions
        ``eta * scales`` (:func:`_W_frame`).
        For n = 2 only the method.
    """

    model: AxisModel
    sampling: Sampling
    t_max: float
    t_off_ideal: float | None
    eta_star: np.ndarray | None
    t_max_used: float
    t_off: float | None
    t_contact: float | None
    eta_contact: np.ndarray | None
    arrival_radius: float
    t_reach: float | None
    accuracy: dict = field(default_factory=dict)
    t_off_origin: float | None = None

    @property
    def feedback_needed(self) -> bool:
        return self.t_off is not None

    @property
    def duty(self) -> float:
        """Worst-case fraction of time the link is on, ``t_max / (t_max + t_off)``."""
        if self.t_off is None:
            return 0.0
        return self.t_max_used / (self.t_max_used + self.t_off)

    def support_S_star(self, eta: np.ndarray) -> np.ndarray:
        """Support function of ``S*_used = R(t_max_used)``."""
        return support_R(self.model, eta, self.t_max_used)

    def in_S_star(self, x: np.ndarray, feedback=None) -> np.ndarray:
        """Membership of states ``x`` (shape (..., n)) in ``S*_used``: ``t*(x) <= t_max_used``."""
        from .time_optimal import MinMaxFeedback

        fb = feedback or MinMaxFeedback(self.model)
        # A state on ∂S* carries rounding of order eps; t*, only square-root continuous
        # across the switching curve, turns that into errors of order sqrt(eps) (seen: 1.3e-9
        # with two close unstable modes and a tiny W).
        return fb.min_time(x) <= self.t_max_used * (1 + MEMBER_TOL)

    def worst_off_disturbance(self, s: np.ndarray) -> np.ndarray:
        """The tight off-phase disturbance ``d(s) = dmax sign(eta' e^{A (t_c - s)} B)``.

        Starting at the origin with ``u = 0`` it drives the state onto ``∂R(t_reach)``
        (``∂S*`` for ideal feedback) at ``s = t_contact``. ``s`` in s, any shape; returns the same shape
        (disturbance units). Zero when feedback is never needed.
        """
        s = np.asarray(s, dtype=float)
        if self.t_contact is None:
            return np.zeros_like(s)
        c = self.eta_contact @ self.model.P
        g = np.exp(np.multiply.outer(np.clip(self.t_contact - s, 0, None), self.model.lam)) @ c
        return self.model.dmax * np.where(g >= 0, 1.0, -1.0)

    def summary(self) -> dict:
        """Plain values for reports and ``fleet-sim design --json``."""
        return {
            "n": self.model.n,
            "v_max": self.model.v_max,
            "t_max": self.t_max,
            "t_off": self.t_off_ideal,
            "feedback_needed": self.feedback_needed,
            "duty": self.duty,
            "eigenvalues": self.model.lam.tolist(),
            "region": self.model.region.describe(),
            "margins": {
                "sample_period": self.sampling.period,
                "latency": self.sampling.latency,
                "lost_frames": self.sampling.lost_frames,
                "arrival_tolerance": self.sampling.arrival_tolerance,
                "deferred": self.sampling.deferred,
                "arrival_samples": self.sampling.arrival_samples,
                "arrival_horizon": self.sampling.arrival_horizon,
                "arrival_radius": self.arrival_radius,
                "t_max_used": self.t_max_used,
                "t_off_used": self.t_off,
                "worst_on_after_off": self.t_reach,
                "t_off_ratio": (self.t_off / self.t_off_ideal) if self.t_off is not None else None,
            },
            "accuracy": self.accuracy,
        }


def _first_crossing(F: Callable[[float], float], t_lo: float, t_guess: float, t_limit: float) -> float | None:
    """Smallest ``t > t_lo`` with ``F(t) = 0`` for ``F`` increasing, ``F(t_lo) < 0``.

    Expands ``t_guess`` geometrically up to ``t_limit``; ``None`` if ``F`` stays
    negative.
    """
    hi = max(t_guess, 1e-12)
    lo = t_lo
    while F(hi) < 0:
        lo = hi
        if hi >= t_limit:
            return None
        hi = min(2.0 * hi, t_limit)
    return brentq(F, lo, hi, xtol=1e-15, rtol=4 * np.finfo(float).eps, maxiter=200)


def _time_scale(model: AxisModel) -> float:
    nz = np.abs(model.lam[model.lam != 0])
    return 1.0 / np.max(nz) if nz.size else 1.0


def _t_limit(model: AxisModel) -> float:
    """A horizon beyond which exponentials of the model overflow (s)."""
    return 600.0 / max(np.max(np.abs(model.lam)), 1e-3)


def design(model: AxisModel, sampling: Sampling = Sampling()) -> Design:
    """Offline design: ``t_max``, ``S*``, ``t_off*(0)``, and the margins of ``sampling``.

    Every containment test is a maximisation over unit directions (see
    :func:`max_over_directions`); for n >= 3 the accuracy achieved is in
    ``Design.accuracy``.

    Raises
    ------
    ModelError
        When ``W`` holds the whole null-controllable region (no finite ``t_max``),
        or the sampled implementation leaves no room (margins swallow ``S*``).
    """
    region = model.region
    n = model.n
    dirs = region.directions()
    w_frame = _W_frame(region) if n > 2 else None

    def search(F: _Node, refine=True, directions=None, starts=None, frame=None):
        """``(max_eta F, eta, info)``; ``info`` (accuracy of the maximum) for n >= 3 only,
        which also refines from ``starts`` (earlier maxima of a nearby ``F``). With a
        ``frame`` ``K`` the search runs over ``mu``, ``eta = mu @ K``: for an objective
        relative to ``W`` :func:`_W_frame`, for one relative to ``S*`` :func:`_S_frame`."""
        if n == 2 or directions is not None:
            return (*max_over_directions(F, n, directions, refine), None)
        if frame is not None:
            mu_starts = None if starts is None else np.asarray(starts) @ np.linalg.inv(frame)
            # The cover over mu may all lie near a few directions eta (S*'s thin ones), where F
            # is far smaller than the terms it is computed from; F along the frame's own
            # directions is of their size.
            terms = float(np.max(np.abs(F(frame / np.linalg.norm(frame, axis=1, keepdims=True)))))
            value, mu, info = _sphere_max(_Linear(F, frame), n, refine, mu_starts, terms)
            eta = mu @ frame
            return value, eta / np.linalg.norm(eta), info
        return _sphere_max(F, n, refine, starts)

    def R(t):
        return _Support(model, t, forward=False)

    def AD(t, bound=None):
        return _Support(model, t, forward=True, bound=bound)

    def ratio(support: _Node, extra: _Node | None = None) -> _Node:
        """``(h + extra) / h_W - 1`` over directions: its maximum is > 0 iff the set leaves W."""
        return _ratio(support if extra is None else _Combine("+", support, extra), region)

    def worst_ratio(support: _Node, extra: _Node | None = None) -> float:
        return search(ratio(support, extra), directions=dirs, frame=w_frame)[0]

    scale = _time_scale(model)
    limit = _t_limit(model)
    accuracy = {} if n > 2 else {"directions": "720 angles, each peak zoomed to 1e-12 rad"}

    def note(name: str, F_of_t: Callable[[float], _Node], t: float, directions=None, frame=None):
        """Record how accurately ``t`` (a root of ``max_eta F_of_t(t)``) is known (n >= 3)."""
        if n == 2:
            return
        value, eta, info = search(F_of_t(t), directions=directions, frame=frame)
        entry = {"max": value}
        if info is not None:
            # d/dt of the maximum = d/dt of F at the maximiser (envelope theorem), by a difference.
            h = 1e-6 * max(t, 1e-9)
            rate = float(F_of_t(t + h)(eta[None])[0] - F_of_t(t - h)(eta[None])[0]) / (2 * h)
            entry.update(info)
            entry["t_error"] = info["value_error"] / abs(rate) if rate != 0 else float("inf")
        else:
            entry.update(exact_directions=int(len(directions)), t_error=0.0)
        accuracy[name] = entry

    # ---- t_max, eq. (12)
    if np.all(model.lam > 0) and worst_ratio(R(np.inf)) <= 0:
        raise ModelError(
            "W holds the whole null-controllable region X_0, so S* = X_0 and t_max is "
            "unbounded; this degenerate design is not supported: shrink W",
            "alpha",
        )
    t_max = _first_crossing(lambda t: worst_ratio(R(t)), 0.0, scale, limit)
    if t_max is None:
        raise ModelError(f"no finite t_max below {limit:g} s: W is too large for this model", "alpha")
    note("t_max", lambda t: ratio(R(t)), t_max, dirs, w_frame)
    if n > 2:  # the widths of S* along its Krylov directions: how thin it is, and the frame of a thin one
        krylov = _krylov_widths(model, t_max)
        _check_resolved(model, t_max, krylov[1])
    # An unstable mode bounds X_0; S* = R(t) approaches its edge like e^{-lam_u t}. Beyond
    # lam_u t = 25 a state on ∂S* can hardly be told from one outside X_0 in floating
    # point, so the S* actually used stops there. The shrink is below 1e-10 only in the
    # fastest unstable mode; along stable, neutral or slower unstable modes S* keeps
    # growing and the cap can shrink it a lot (docs/theory.md section 7.3).
    lam_u = float(np.max(model.lam))
    t_cap = 25.0 / lam_u if lam_u > 0 else np.inf

    # ---- feedback needed at all? (Section II-C)
    if model.hurwitz and worst_ratio(AD(np.inf)) <= 0:
        arrival = _arrival_radius(model, sampling)
        return Design(model, sampling, t_max, None, None, t_max, None, None, None, arrival, None, accuracy)

    # ---- t_off*(0), eq. (14)
    def off_objective(t_star: float, t: float, lift: _Node | None = None) -> _Node:
        """``(h_A_D(t) - h_R(t_star) [+ lift]) / |eta|``: > 0 where A_D(t) leaves R(t_star)."""
        h = _Combine("-", AD(t), R(t_star))
        if lift is not None:
            h = _Combine("+", h, lift)
        return _Combine("/", h, _Norm())

    s_frame = _S_frame(*krylov) if n > 2 else None

    def off_margin(t_star: float, t: float, lift=None, refine=True, starts=None) -> tuple[float, np.ndarray]:
        objective = off_objective(t_star, t, None if lift is None else lift(t))
        return search(objective, refine, starts=starts, frame=s_frame)[:2]

    t_off_ideal = _first_crossing(lambda t: off_margin(t_max, t)[0], 0.0, 0.5 * t_max, limit)
    eta_star = off_margin(t_max, t_off_ideal)[1]
    note("t_off", lambda t: off_objective(t_max, t), t_off_ideal, frame=s_frame)

    if sampling.ideal and t_max <= t_cap:
        return Design(model, sampling, t_max, t_off_ideal, eta_star, t_max, t_off_ideal,
                      t_off_ideal, eta_star, 0.0, t_max, accuracy, t_off_origin=t_off_ideal)

    # ---- margins for a sampled implementation
    horizon = sampling.horizon
    deviation = _deviation_set(model, sampling)  # how far a plan can drift between samples

    if worst_ratio(deviation) >= 0:
        raise ModelError(
            f"sampling too slow: between samples (horizon {horizon:g} s) the state may drift "
            "farther than W allows; raise the sample rate or cut the latency",
            "sample_rate",
        )
    t_max_used = _first_crossing(lambda t: worst_ratio(R(t), deviation), 0.0, t_max, limit)
    if t_max_used <= t_cap:
        note("t_max_used", lambda t: ratio(R(t), deviation), t_max_used, dirs, w_frame)
    t_max_used = min(t_max_used, t_cap)
    if worst_ratio(_final_stretch(model, sampling)) >= 0:
        k = sampling.arrival_samples
        raise ModelError(
            f"sampling too slow: while the final plan of an on-phase runs ({k} period(s), nominal, with "
            f"the full umax) the state may leave W (R_nom({sampling.final_span:g} s) plus the disturbance's "
            f"drift over {sampling.arrival_horizon:g} s); "
            + ("raise the sample rate" if k == 1 else "lower arrival_samples"),
            "sample_rate" if k == 1 else "arrival_samples",
        )

    eps = sampling.arrival_tolerance

    # E = A_D(arrival_horizon) ⊕ C(final_span) ⊕ ball(eps): the final plan of an on-phase is the
    # nominal one and runs at most arrival_samples periods + 2 latency open loop, whatever the
    # lost frames.
    arrival = _Combine("+", _arrival_set(model, sampling), _Combine("*", _Norm(), k=eps))

    def arrival_lift(s: float) -> _Node:
        # Support of e^{A s} E at eta: h_E(e^{A's} eta).
        return _Turned(arrival, model, s)

    def robust_margin(s: float, refine: bool = True, starts=None) -> float:
        return off_margin(t_max_used, s, arrival_lift, refine, starts)[0]

    tracked = []  # the scan's latest maximiser

    def scan(s: float) -> float:
        """The robust margin at ``s`` from a quick search, which for n >= 3 tracks the
        maximiser from one instant of the scan to the next."""
        value, eta = off_margin(t_max_used, s, arrival_lift, False, tracked[-1] if tracked else None)
        tracked.append(eta)
        return value

    if robust_margin(0.0) >= 0:
        raise ModelError(
            "the arrival set (sampling deviations plus arrival tolerance) does not fit inside S*: "
            "raise the sample rate or lower the arrival tolerance",
            "sample_rate",
        )
    # From a set, unlike from the origin, the reachable set need not grow
    # monotonically: scan every s for the first crossing, then refine it.
    t_hi = t_off_ideal * 1.5
    grid = np.linspace(0.0, t_hi, 121)
    vals = np.array([scan(s) for s in grid[1:]])  # dense scan, then refine
    above = np.flatnonzero(vals >= 0)
    if above.size == 0:
        t_robust = t_hi
    else:
        k = above[0] + 1  # grid[k]: first scan point at or past the crossing (refined >= scan)
        while k > 1 and robust_margin(grid[k - 1]) >= 0:  # the scan may see a crossing late
            k -= 1
        t_robust = brentq(robust_margin, grid[k - 1], grid[k], xtol=1e-13)
        note("t_off_used", lambda s: off_objective(t_max_used, s, arrival_lift(s)), t_robust, frame=s_frame)
    t_off = t_robust - sampling.reaction
    if t_off <= 0:
        raise ModelError(
            f"no off-time is left: the reaction time {sampling.reaction:g} s ((1 + lost_frames) samples "
            f"plus twice the latency) exceeds the robust off-time {t_robust:g} s; raise the sample rate",
            "sample_rate",
        )
    # The worst off-phase runs until the first command acts, t_off + reaction; it
    # ends on ∂R(t_reach), the farthest level set of the min-max time it can reach.
    t_contact = t_off + sampling.reaction
    t_reach = _reach(lambda t: off_margin(t, t_contact)[0], t_max_used)
    eta_contact = off_margin(t_reach, t_contact)[1]
    # From the origin itself (E = {0}) the reachable set grows monotonically and leaves
    # S*_used ⊆ S* by t_off*(0): one crossing on (0, t_off_ideal].
    t_origin = brentq(lambda t: off_margin(t_max_used, t)[0], 0.0, t_off_ideal, xtol=1e-13)
    return Design(model, sampling, t_max, t_off_ideal, eta_star, t_max_used, t_off,
                  t_contact, eta_contact, _arrival_radius(model, sampling), t_reach, accuracy,
                  t_off_origin=t_origin - sampling.reaction)


def _W_frame(region) -> np.ndarray | None:
    """``K`` with ``eta = mu @ K`` (``K = diag(min(scales) / scales)``): the directions in
    which a weighted ball ``W`` is a ball, up to size; ``None`` for a ball or a region
    without scales.

    An objective relative to ``W``, such as ``h_R(t) / h_W``, is searched over these
    ``mu``. Over ``eta`` itself a ``W`` much longer along one state than along another
    (scales 1e5 apart) holds its maximum in a band of directions (``eta`` almost normal to
    the long state) far narrower than the cells of the cover, which then misses it.
    """
    scales = getattr(region, "scales", None)
    if scales is None or np.all(scales == scales[0]):
        return None
    return np.diag(np.min(scales) / scales)


_THIN = 1e3
"""Spread of the widths of ``S*`` (along the frame of :func:`_S_frame`) beyond which the
searches relative to ``S*`` run in that frame."""


def _krylov_widths(model: AxisModel, t: float) -> tuple[np.ndarray, np.ndarray]:
    """The orthonormal Krylov directions ``q_k`` of ``B``, ``AB``, ... (rows of ``Q'``) and
    the widths ``h_R(t)(q_k)`` of ``R(t)`` along them."""
    cols = [model.B / np.linalg.norm(model.B)]
    for _ in range(1, model.n):
        v = model.A @ cols[-1]
        cols.append(v / np.linalg.norm(v))
    Q = np.linalg.qr(np.stack(cols, axis=1))[0]
    return Q.T, support_R(model, Q.T, t)


def _S_frame(Qt: np.ndarray, widths: np.ndarray) -> np.ndarray | None:
    """``K`` with ``eta = mu @ K`` in which ``R(t)`` is about as wide in every direction, from
    its Krylov directions ``Qt`` and its ``widths`` along them (:func:`_krylov_widths`);
    ``None`` when the widths are within ``_THIN`` of each other.

    Over a short horizon (``|lam| t`` small) ``R(t)`` is all but the set of
    ``sum_k m_k (-A)^k B`` with moments ``m_k = int_0^t u tau^k / k! dtau`` of order
    ``v_max t^(k+1)``: along the orthonormal Krylov directions ``q_k`` (of ``B``,
    ``AB``, ...) its widths ``w_k = h_R(t)(q_k)`` fall like ``(|lam| t)^k``. The gap
    ``h_A_D - h_S*`` of two such sets peaks in a direction almost normal to ``B``,
    ``AB``, ..., on a ridge whose curvatures across and along differ like ``(w_0 / w_1)^2``
    (seen: 4e-4 long, 7e-13 thin at ``alpha`` 4e-4 and ``lam t`` 1e-3): far narrower than
    a cell of the cover, and beyond the curvature floor of Newton's steps, so the search
    found a lower peak or did not converge. Over ``mu = w * (eta @ Q)`` (``K`` the rows
    ``q_k / w_k``) every width of ``R(t)`` is 1.
    """
    if np.max(widths) <= _THIN * np.min(widths):
        return None
    return Qt / widths[:, None]


THINNEST = {3: 3e-9, 4: 2e-8}
"""Per order: the thinnest ``S*`` whose design is resolved in double precision, as the least
over the greatest width of ``R(t_max)`` along its Krylov directions (:func:`_krylov_widths`).
The widths fall like ``(|lam| t_max)^k``: a ``W`` tiny against how far ``umax`` moves the
state in the model's time constants. Shrinking ``W`` step by step towards such axes, ``t_off``
converges smoothly and its maximum stays within the reported ``value_error`` down to about
2e-9 (order 3) and 1e-8 (order 4); thinner, the maximum at ``t_off`` exceeds that error and
``t_off`` drifts by percents (docs/theory.md section 2.4). Thinner designs are refused."""


def _check_resolved(model: AxisModel, t_max: float, widths: np.ndarray) -> None:
    """Refuse an axis whose ``S* = R(t_max)`` (``widths`` along its Krylov directions) is
    thinner than :data:`THINNEST` allows."""
    thin = float(np.min(widths) / np.max(widths))
    if thin < THINNEST[model.n]:
        spin = float(np.max(np.abs(model.lam))) * t_max
        key = {"ball": "alpha", "box": "limits"}.get(model.region.describe()["kind"], "scales")
        raise ModelError(
            f"W is too small for this axis's dynamics: S* (R(t_max), t_max = {t_max:.3g} s, |lam| t_max = "
            f"{spin:.2g}) is {thin:.1e} of its size thin along A^{model.n - 1} B, thinner than the design "
            f"resolves for order {model.n} ({THINNEST[model.n]:g}); enlarge W or lower umax", key)


def _reach(gap: Callable[[float], float], t_max_used: float) -> float:
    """``t_reach``: the ``t`` at which ``gap(t) = max_eta (h_A_D(t_contact) - h_R(t))``
    crosses zero, in ``(0, t_max_used]`` (s).

    ``gap`` decreases in ``t``, and ``gap(t_max_used) <= 0`` because the worst off-phase
    stays inside ``S*_used``. Without an arrival margin (ideal feedback whose ``S*``
    was only capped at ``25 / lam_u``) ``A_D(t_contact)`` touches ``∂S*_used`` itself,
    so the root is the bracket's upper end, where rounding may give either sign:
    then ``t_reach = t_max_used``.
    """
    if gap(t_max_used) >= -1e-12 * max(abs(gap(0.5 * t_max_used)), 1e-300):
        return t_max_used
    return brentq(gap, 1e-9 * t_max_used, t_max_used, xtol=1e-14)


def _expAT(model: AxisModel, s: float, eta: np.ndarray) -> np.ndarray:
    """``e^{A' s} eta`` for directions of shape (..., n)."""
    # e^{A s} = P e^{lam s} P^-1  =>  e^{A' s} eta = P^-T (e^{lam s} * (P' eta))
    return (np.exp(model.lam * s) * (np.asarray(eta) @ model.P)) @ model.P_inv


def _with_control(node: _Node, model: AxisModel, sampling: Sampling, arrival: bool) -> _Node:
    """``node ⊕ C(span)`` for deferred switches and arrivals (:meth:`Sampling.control_deviation`)."""
    span = sampling.control_span(arrival)
    if span == 0:
        return node
    return _Combine("+", node, _Support(model, span, forward=True, bound=2 * model.umax))


def _deviation_set(model: AxisModel, sampling: Sampling) -> _Node:
    """Support of ``2 A_D(horizon) ⊕ C((1 + lost_frames) period)``: how far a plan can drift
    between samples during an on-phase (``C`` only for deferred switches)."""
    return _with_control(_Support(model, sampling.horizon, forward=True, bound=2 * model.dmax), model, sampling,
                         arrival=False)


def _arrival_set(model: AxisModel, sampling: Sampling) -> _Node:
    """Support of ``A_D(arrival_horizon) ⊕ C(final_span)``, where an on-phase ends (``C`` only
    for deferred arrivals, docs/theory.md Steps 5 and 5.12), without the ball. The final
    plan is the nominal one (``d = 0`` assumed) from the prediction with ``d̂ = 0``, so its
    deviation is the disturbance itself: bound ``dmax``, not ``2 dmax``."""
    return _with_control(_Support(model, sampling.arrival_horizon, forward=True), model, sampling, arrival=True)


def _final_stretch(model: AxisModel, sampling: Sampling) -> _Node:
    """Support of ``R_nom(final_span) ⊕ A_D(arrival_horizon) ⊕ C(final_span)``: where the state
    can be while the final (nominal) plan of an on-phase runs, open loop, for up to
    ``final_span = arrival_samples period``. ``R_nom(t) = (umax / v_max) R(t)`` is the set the
    nominal plans bring to the origin within ``t`` (docs/theory.md Step 5)."""
    nominal = _Combine("*", _Support(model, sampling.final_span, forward=False), k=model.umax / model.v_max)
    return _Combine("+", nominal, _arrival_set(model, sampling))


def _arrival_radius(model: AxisModel, sampling: Sampling) -> float:
    if sampling.arrival_horizon == 0:
        return sampling.arrival_tolerance
    r, _ = max_over_directions(
        _Combine("/", _arrival_set(model, sampling), _Norm()), model.n)
    return r + sampling.arrival_tolerance
