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
``n = 2``) every piece integrates exactly, so no quadrature is involved.

Containment of convex symmetric sets, ``P ⊆ Q``, holds iff ``h_P <= h_Q`` on the
unit sphere; the worst direction is found by a dense search refined with a
bounded scalar optimiser (``n = 2``) or a local optimiser on the sphere.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
from scipy.optimize import brentq, minimize
from scipy.special import exprel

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
    """Zeros in ``(0, t)`` of ``g(tau) = sum_i c_i exp(-r_i tau)``.

    Shape (..., n) -> (..., n - 1), unused slots are ``nan``. Closed form for
    ``n = 2``; for larger ``n`` a dense bracket search refined by bisection to
    machine precision (a sum of ``n`` exponentials has at most ``n - 1`` zeros).
    """
    n = c.shape[-1]
    if n == 1:
        return np.empty(c.shape[:-1] + (0,))
    if n == 2:
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = -c[..., 1] / c[..., 0]
            tz = np.log(ratio) / (r[1] - r[0])
        ok = (ratio > 0) & (tz > 0) & (tz < t)
        return np.where(ok, tz, np.nan)[..., None]
    t_end = t if np.isfinite(t) else 60.0 / np.min(r)
    grid = np.linspace(0.0, t_end, 1025)
    flat = c.reshape(-1, n)  # (M, n)

    def g(tau, rows):  # g at times tau (k,) for coefficient rows (k,)
        return np.einsum("ki,ki->k", np.exp(-np.outer(tau, r)), flat[rows])

    values = np.exp(-np.outer(grid, r)) @ flat.T  # (G, M)
    out = np.full((flat.shape[0], n - 1), np.nan)
    count = np.zeros(flat.shape[0], dtype=int)
    k_cell, rows = np.nonzero(np.signbit(values[:-1]) != np.signbit(values[1:]))
    lo, hi = grid[k_cell], grid[k_cell + 1]
    g_lo = values[k_cell, rows]
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        g_mid = g(mid, rows)
        same = np.signbit(g_mid) == np.signbit(g_lo)
        lo, g_lo, hi = np.where(same, mid, lo), np.where(same, g_mid, g_lo), np.where(same, hi, mid)
    for row, root in zip(rows, 0.5 * (lo + hi)):  # cells come in time order per row
        if count[row] < n - 1 and root < t:
            out[row, count[row]] = root
            count[row] += 1
    return out.reshape(c.shape[:-1] + (n - 1,))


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
    c = np.asarray(c, dtype=float)
    r = np.asarray(r, dtype=float)
    if t == 0:
        return np.zeros_like(c)
    z = _zeros(c, r, t)
    z = np.sort(np.where(np.isnan(z), t, z), axis=-1)  # unused zeros become empty pieces at t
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
    return J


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
# Search over directions
# ----------------------------------------------------------------------------
def _unit_directions(n: int, count: int) -> np.ndarray:
    """Directions covering half the unit sphere (the sets are symmetric)."""
    if n == 1:
        return np.ones((1, 1))
    if n == 2:
        theta = np.linspace(0.0, np.pi, count, endpoint=False)
        return np.stack([np.cos(theta), np.sin(theta)], axis=-1)
    # Fibonacci points on the sphere's upper half (n = 3); random-free and even.
    k = np.arange(count) + 0.5
    z = k / count
    phi = np.pi * (1 + 5**0.5) * k
    rho = np.sqrt(1 - z**2)
    pts = np.stack([rho * np.cos(phi), rho * np.sin(phi), z], axis=-1)
    if n == 3:
        return pts
    gen = np.random.default_rng(0)  # fixed: a deterministic cover for n > 3
    pts = gen.standard_normal((count * 4, n))
    return pts / np.linalg.norm(pts, axis=-1, keepdims=True)


def max_over_directions(
    F: Callable[[np.ndarray], np.ndarray], n: int, directions: np.ndarray | None = None,
    refine: bool = True,
) -> tuple[float, np.ndarray]:
    """Maximise ``F(eta)`` over unit ``eta`` (``F`` even in ``eta``, vectorised).

    With ``directions`` given (e.g. a box's faces) only those are tried: exact.
    Otherwise a dense search is refined from its best candidates (``refine``;
    without, the dense search alone, for a quick scan).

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
    cand = _unit_directions(n, 4000)
    vals = F(cand)
    best_v, best_eta = float(np.max(vals)), cand[int(np.argmax(vals))]
    for k in np.argsort(vals)[::-1][:4]:
        res = minimize(
            lambda e: -float(F(e / np.linalg.norm(e))), cand[k], method="Nelder-Mead",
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
    """

    period: float = 0.0
    latency: float = 0.0
    arrival_tolerance: float = 0.0
    lost_frames: int = 0

    @property
    def horizon(self) -> float:
        """Longest open-loop stretch of a plan (s): from the sample it was made from
        until the next command acts, ``(1 + lost_frames) period + 2 latency``."""
        return (1 + self.lost_frames) * self.period + 2.0 * self.latency

    @property
    def arrival_horizon(self) -> float:
        """Longest open-loop stretch of the final plan of an on-phase (s): from the sample it
        was made from until its planned arrival, ``period + 2 latency``. A plan is final only
        when it arrives within one period of acting, and it is made from a fresh sample, so
        lost frames do not lengthen it (``docs/theory.md`` Step 5)."""
        return self.period + 2.0 * self.latency

    @property
    def reaction(self) -> float:
        """Longest time from the link switching on to the first command acting (s): the
        first good sample may come ``(1 + lost_frames)`` periods after the switch-on
        (a drone's deadline), and its command acts ``2 latency`` later; so it equals
        the :attr:`horizon`."""
        return self.horizon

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
        deviations of a sampled implementation (the set ``2 A_D(horizon)``)
        around it stay in ``W`` (s), and at most ``25 / lam_u`` with an unstable
        eigenvalue ``lam_u`` (so that ``S*`` keeps clear of the edge of ``X_0`` in
        floating point). Equal to ``t_max`` for ideal feedback otherwise.
    t_off : float or None
        The off-time actually used (s): from anywhere in the arrival set
        ``E = 2 A_D(arrival_horizon) ⊕ ball(arrival_tolerance)`` the state stays inside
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
        """Membership of states ``x`` (shape (..., 2)) in ``S*_used``: ``t*(x) <= t_max_used``."""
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
                "arrival_radius": self.arrival_radius,
                "t_max_used": self.t_max_used,
                "t_off_used": self.t_off,
                "worst_on_after_off": self.t_reach,
                "t_off_ratio": (self.t_off / self.t_off_ideal) if self.t_off is not None else None,
            },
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

    Raises
    ------
    ModelError
        When ``W`` holds the whole null-controllable region (no finite ``t_max``),
        or the sampled implementation leaves no room (margins swallow ``S*``).
    """
    region = model.region
    n = model.n
    dirs = region.directions()

    def worst_ratio(support: Callable[[np.ndarray], np.ndarray], extra=None) -> float:
        """``max_eta (h(eta) [+ extra(eta)]) / h_W(eta) - 1``: > 0 iff the set leaves W."""

        def F(eta):
            h = support(eta) + (extra(eta) if extra is not None else 0.0)
            return h / region.support(eta) - 1.0

        return max_over_directions(F, n, dirs)[0]

    scale = _time_scale(model)
    limit = _t_limit(model)
    # ---- t_max, eq. (12)
    if np.all(model.lam > 0) and worst_ratio(lambda e: support_R(model, e, np.inf)) <= 0:
        raise ModelError(
            "W holds the whole null-controllable region X_0, so S* = X_0 and t_max is "
            "unbounded; this degenerate design is not supported: shrink W",
            "alpha",
        )
    t_max = _first_crossing(lambda t: worst_ratio(lambda e: support_R(model, e, t)), 0.0, scale, limit)
    if t_max is None:
        raise ModelError(f"no finite t_max below {limit:g} s: W is too large for this model", "alpha")
    # An unstable mode bounds X_0; S* = R(t) approaches its edge like e^{-lam_u t}. Beyond
    # lam_u t = 25 a state on ∂S* can hardly be told from one outside X_0 in floating
    # point, so the S* actually used stops there. The shrink is below 1e-10 only in the
    # fastest unstable mode; along stable, neutral or slower unstable modes S* keeps
    # growing and the cap can shrink it a lot (docs/theory.md section 7.3).
    lam_u = float(np.max(model.lam))
    t_cap = 25.0 / lam_u if lam_u > 0 else np.inf

    # ---- feedback needed at all? (Section II-C)
    if model.hurwitz and worst_ratio(lambda e: support_AD(model, e, np.inf)) <= 0:
        arrival = _arrival_radius(model, sampling)
        return Design(model, sampling, t_max, None, None, t_max, None, None, None, arrival, None)

    # ---- t_off*(0), eq. (14)
    def off_margin(t_star: float, t: float, lift=None, refine=True) -> tuple[float, np.ndarray]:
        def F(eta):
            h = support_AD(model, eta, t) - support_R(model, eta, t_star)
            if lift is not None:
                h = h + lift(eta, t)
            return h / np.linalg.norm(eta, axis=-1)

        return max_over_directions(F, n, refine=refine)

    t_off_ideal = _first_crossing(lambda t: off_margin(t_max, t)[0], 0.0, 0.5 * t_max, limit)
    eta_star = off_margin(t_max, t_off_ideal)[1]

    if sampling.ideal and t_max <= t_cap:
        return Design(model, sampling, t_max, t_off_ideal, eta_star, t_max, t_off_ideal,
                      t_off_ideal, eta_star, 0.0, t_max)

    # ---- margins for a sampled implementation
    horizon = sampling.horizon

    def deviation(eta):  # support of 2 A_D(horizon): how far a plan can drift between samples
        return support_AD(model, eta, horizon, bound=2 * model.dmax)

    if worst_ratio(deviation) >= 0:
        raise ModelError(
            f"sampling too slow: between samples (horizon {horizon:g} s) the state may drift "
            "farther than W allows; raise the sample rate or cut the latency",
            "sample_rate",
        )
    t_max_used = _first_crossing(
        lambda t: worst_ratio(lambda e: support_R(model, e, t), deviation), 0.0, t_max, limit
    )
    t_max_used = min(t_max_used, t_cap)

    eps = sampling.arrival_tolerance

    arrival = sampling.arrival_horizon

    def arrival_lift(eta, s):
        # Support of e^{A s} E at eta, E = 2 A_D(arrival_horizon) ⊕ ball(eps): h_E(e^{A's} eta). The final
        # plan of an on-phase runs at most period + 2 latency open loop, whatever the lost frames.
        turned = _expAT(model, s, eta)
        return support_AD(model, turned, arrival, bound=2 * model.dmax) + eps * np.linalg.norm(turned, axis=-1)

    def robust_margin(s: float, refine: bool = True) -> float:
        return off_margin(t_max_used, s, arrival_lift, refine)[0]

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
    vals = np.array([robust_margin(s, refine=False) for s in grid[1:]])  # dense scan, then refine
    above = np.flatnonzero(vals >= 0)
    if above.size == 0:
        t_robust = t_hi
    else:
        k = above[0] + 1  # grid[k]: first scan point at or past the crossing (refined >= scan)
        while k > 1 and robust_margin(grid[k - 1]) >= 0:  # the scan may see a crossing late
            k -= 1
        t_robust = brentq(robust_margin, grid[k - 1], grid[k], xtol=1e-13)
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
    return Design(model, sampling, t_max, t_off_ideal, eta_star, t_max_used, t_off,
                  t_contact, eta_contact, _arrival_radius(model, sampling), t_reach)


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


def _arrival_radius(model: AxisModel, sampling: Sampling) -> float:
    if sampling.arrival_horizon == 0:
        return sampling.arrival_tolerance
    r, _ = max_over_directions(
        lambda e: support_AD(model, e, sampling.arrival_horizon, bound=2 * model.dmax) / np.linalg.norm(e, axis=-1),
        model.n,
    )
    return r + sampling.arrival_tolerance
