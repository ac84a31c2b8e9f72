"""Min-max time-optimal feedback for axes of order n = 2 (paper Section III).

By Theorem 11 the min-max feedback of the disturbed axis is the time-optimal
feedback ``f_v*`` of the v-system ``x' = A x + B v``, ``|v| <= v_max``:

    f_u*(x) = umax sign(f_v*(x)),     f_d*(x) = -dmax sign(f_v*(x))      (9), (10)

Work in normalised eigen-coordinates ``zeta = P^-1 x / v_max``, where every mode
obeys ``zeta_i' = lam_i zeta_i + w`` with ``|w| <= 1``, and write
``phi_i(s) = int_0^s e^{-lam_i tau} dtau = (1 - e^{-lam_i s}) / lam_i``.

* Switching curve ``M_1^- = {zeta = phi(s), s >= 0}`` (brought to the origin by
  ``w = -1`` in time ``s``) and ``M_1^+ = -M_1^-``. As ``phi_a`` is increasing, the
  curve is the graph ``zeta_b = Gamma(zeta_a) = sign(zeta_a) phi_b(phi_a^-1(|zeta_a|))``
  over a coordinate ``a`` with ``lam_a != 0``.
* The first arc is ``w = +1`` exactly where ``(lam_a - lam_b)(zeta_b - Gamma(zeta_a)) > 0``;
  on the curve it is the arc's own sign.
* With ``s = sign of the first arc`` and ``w = s zeta``, the plan "first arc for
  ``t_1``, then the opposite arc until ``T``" satisfies ``w = phi(T) - 2 phi(t_1)``.
  Coordinate ``a`` gives ``t_1(T)`` explicitly; coordinate ``b`` leaves one scalar
  equation ``H(T) = 0`` with ``dH/dT = e^{-lam_a T} (e^{(lam_a-lam_b) T} - e^{(lam_a-lam_b) t_1})``,
  strictly monotone, so a safeguarded Newton iteration finds ``T`` (the min-max
  time ``t*(x)``) for whole arrays of states at once.
* ``X_0`` (Hu & Lin): the stable and neutral modes are free; an unstable mode needs
  ``|zeta_i| < 1/lam_i``; with two unstable modes also ``H(inf)`` must lie beyond the root.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .model import AxisModel, ModelError

__all__ = ["Plan", "MinMaxFeedback"]


def _phi(lam: float, s):
    """``(1 - e^{-lam s}) / lam`` (``s`` when ``lam = 0``), elementwise."""
    if lam == 0:
        return s * 1.0
    return np.expm1(-lam * s) * (-1.0 / lam)


def _phi_inv(lam: float, y):
    """Inverse of :func:`_phi` for ``lam != 0``; ``nan`` outside its range
    (callers silence the floating-point warnings)."""
    return np.log1p(-lam * y) * (-1.0 / lam)


@dataclass(frozen=True)
class Plan:
    """Time-optimal plan from each state (arrays of the states' batch shape).

    Attributes
    ----------
    sign : ndarray of float
        Sign of the first arc (+1 or -1; 0 at the origin and outside ``X_0``):
        the control is ``sign * umax`` until ``t_switch``, then ``-sign * umax``.
    t_switch : ndarray
        Time to the switch (s), ``0 <= t_switch <= t_go``.
    t_go : ndarray
        Min-max time to the origin ``t*(x)`` (s); ``inf`` outside ``X_0``.
    """

    sign: np.ndarray
    t_switch: np.ndarray
    t_go: np.ndarray

    def control_sign(self, tau: np.ndarray) -> np.ndarray:
        """Sign of the planned control ``tau`` seconds after the plan's sample."""
        return np.where(tau < self.t_switch, self.sign, -self.sign) * (tau < self.t_go)


class MinMaxFeedback:
    """``f_v*``, ``f_u*``, ``f_d*``, the min-max time and the plan for an n = 2 axis.

    All methods take states of shape (..., 2) and are vectorised (no Python loop
    over states).
    """

    def __init__(self, model: AxisModel):
        if model.n != 2:
            raise ModelError(
                f"the min-max feedback is implemented for axes of order n = 2; this axis has n = {model.n}",
                "A",
            )
        self.model = model
        lam = model.lam
        # Graph coordinate a: a non-zero eigenvalue (at most one is zero).
        self.a = int(np.argmax(np.abs(lam)))
        self.b = 1 - self.a
        self.lam_a = float(lam[self.a])
        self.lam_b = float(lam[self.b])
        self.orient = float(np.sign(self.lam_a - self.lam_b))
        self._Z = model.P_inv / model.v_max  # zeta = Z x
        self._span = 600.0 / max(abs(self.lam_a), abs(self.lam_b))  # no overflow below this (s)

    # -- coordinates -------------------------------------------------------
    def zeta(self, x: np.ndarray) -> np.ndarray:
        """Normalised eigen-coordinates ``P^-1 x / v_max``, shape (..., 2)."""
        return np.asarray(x, dtype=float) @ self._Z.T

    def _coords(self, x) -> tuple[np.ndarray, np.ndarray]:
        """``(zeta_a, zeta_b)`` from states (..., 2), without a matrix product."""
        x = np.asarray(x, dtype=float)
        x0, x1 = x[..., 0], x[..., 1]
        Z = self._Z
        return Z[self.a, 0] * x0 + Z[self.a, 1] * x1, Z[self.b, 0] * x0 + Z[self.b, 1] * x1

    def _phi_b_of_phi_a_inv(self, y):
        """``phi_b(phi_a^-1(y))`` for ``y >= 0`` (nan past the range of ``phi_a``)."""
        # = -expm1((lam_b/lam_a) log1p(-lam_a y)) / lam_b
        u = np.log1p(-self.lam_a * y)
        if self.lam_b == 0:
            return u * (-1.0 / self.lam_a)
        g = np.expm1((self.lam_b / self.lam_a) * u)
        g *= -1.0 / self.lam_b
        return g

    def _curve(self, z_a):
        """``Gamma(z_a)``: the switching curve as a graph over coordinate a (nan past ``X_0``)."""
        return np.copysign(self._phi_b_of_phi_a_inv(np.abs(z_a)), z_a)

    def _side(self, za, zb):
        """First-arc sign from the normalised coordinates (0 at the origin)."""
        sign = np.sign(self.orient * (zb - self._curve(za)))
        tie = sign == 0
        if tie.any():  # on the curve: the arc's own sign
            sign[tie] = -np.sign(za[tie])
        return sign

    # -- X_0 ---------------------------------------------------------------
    def in_X0(self, x: np.ndarray) -> np.ndarray:
        """Membership in the null-controllable region ``X_0`` (open), bool (...)."""
        with np.errstate(invalid="ignore"):
            za, zb = self._coords(x)
            return self._inside(za, zb, self._side(za, zb) if self._two_unstable else None)

    @property
    def _two_unstable(self) -> bool:
        return self.lam_a > 0 and self.lam_b > 0

    @property
    def _bounded(self) -> bool:
        return self.lam_a > 0 or self.lam_b > 0

    def _inside(self, za, zb, side):
        ok = np.ones(np.shape(za), dtype=bool)
        for lam, zc in ((self.lam_a, za), (self.lam_b, zb)):
            if lam > 0:
                ok &= np.abs(zc) * lam < 1
        if self._two_unstable:
            # H(T -> inf) = 1/lam_b - 2 phi_b(t_1(inf)) - w_b, with phi_a(t_1(inf)) = (1/lam_a - w_a)/2
            wa, wb = side * za, side * zb
            h_inf = 1.0 / self.lam_b - 2.0 * self._phi_b_of_phi_a_inv(0.5 * (1.0 / self.lam_a - wa)) - wb
            ok &= self.orient * h_inf > 0
        return ok

    # -- feedback laws ---------------------------------------------------------
    def sign(self, x: np.ndarray) -> np.ndarray:
        """``sign(f_v*(x))``: +1, -1, or 0 at the origin and outside ``X_0``."""
        with np.errstate(invalid="ignore"):
            za, zb = self._coords(x)
            side = self._side(za, zb)
            if self._bounded:
                side = np.where(self._inside(za, zb, side), side, 0.0)
        return side

    def f_v(self, x):
        """Time-optimal feedback of the v-system, ``±v_max``."""
        return self.model.v_max * self.sign(x)

    def f_u(self, x):
        """Min-max feedback control (9), ``±umax`` (0 outside ``X_0``)."""
        return self.model.umax * self.sign(x)

    def f_d(self, x):
        """Worst-case disturbance against ``f_u*`` (10), ``∓dmax``."""
        return -self.model.dmax * self.sign(x)

    # -- min-max time and plan -------------------------------------------------
    def plan(self, x: np.ndarray, *, max_iter: int = 100) -> Plan:
        """Time-optimal plan (first-arc sign, switch time, min-max time) from ``x``."""
        with np.errstate(invalid="ignore"):
            za, zb = (c.ravel() for c in self._coords(x))
            shape = np.shape(x)[:-1]
            side = self._side(za, zb)
            inside = self._inside(za, zb, side)
            sign = np.where(inside, side, 0.0)
        wa, wb = sign * za, sign * zb
        la, lb, orient = self.lam_a, self.lam_b, self.orient

        def t1_of(T):
            y = np.maximum(0.5 * (_phi(la, T) - wa), 0.0)
            return np.minimum(np.maximum(_phi_inv(la, y), 0.0), T)

        def H(T, t1=None):
            t1 = t1_of(T) if t1 is None else t1
            return orient * (_phi(lb, T) - 2.0 * _phi(lb, t1) - wb)

        with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
            lo = np.where(inside, _phi_inv(la, np.abs(wa)), 0.0)
            lo = np.where(np.isfinite(lo), lo, 0.0)
            h_lo = H(lo)
            active = inside & (sign != 0) & (h_lo < 0)
            # Start near the root. With w_a < 0, t_1(T_lo) = T_lo and dH/dT = 0 there:
            # H ~ h_lo + c (T - T_lo)^2 with c = |lam_a - lam_b| e^{-lam_b T_lo} / 4.
            # Otherwise use the small-time estimate phi_i(T) ~ T - lam_i T^2/2, where
            # s = T - 2 t_1 ~ (w_a + w_b)/2 and T^2 - 2 t_1^2 ~ 2 (w_b - w_a)/(lam_a - lam_b).
            c = abs(la - lb) * np.exp(-lb * lo) / 4.0
            near_curve = lo + np.sqrt(np.maximum(-h_lo, 0.0) / c)
            m = 0.5 * (wa + wb)
            q = 2.0 * (wb - wa) / (la - lb)
            small = -m + np.sqrt(np.maximum(2.0 * m * m + 2.0 * q, 0.0))
            T0 = np.where(wa < 0, near_curve, small)
            T0 = np.where(np.isfinite(T0) & (T0 > lo), T0, 2.0 * lo + 1e-12)
            T0 = np.minimum(T0, self._span)
            h0 = H(T0)
            hi = np.where(h0 >= 0, T0, 2.0 * T0)
            lo = np.where(h0 >= 0, lo, T0)
            for _ in range(80):  # expand geometrically until H(hi) >= 0
                need = active & ~(H(hi) >= 0) & (hi < self._span)
                if not need.any():
                    break
                lo = np.where(need, hi, lo)
                hi = np.where(need, np.minimum(2.0 * hi, self._span), hi)
            bracketed = active & (H(hi) >= 0)
            # Safeguarded Newton on the monotone H.
            T = np.where(bracketed, np.clip(T0, lo, hi), lo)
            todo = bracketed.copy()
            for _ in range(max_iter):
                if not todo.any():
                    break
                t1 = t1_of(T)
                h = H(T, t1)
                dh = orient * np.exp(-la * T) * (np.exp((la - lb) * T) - np.exp((la - lb) * t1))
                lo = np.where(todo & (h < 0), T, lo)
                hi = np.where(todo & (h >= 0), T, hi)
                step = h / np.where(dh > 0, dh, np.nan)
                newton = T - step
                ok = (newton >= lo) & (newton <= hi)
                T_new = np.where(ok, newton, 0.5 * (lo + hi))
                done = (ok & (np.abs(step) <= 1e-9 * np.maximum(T, 1e-300))) | (h == 0)  # next error ~1e-18
                T = np.where(todo, T_new, T)
                todo &= ~done & (hi - lo > 4e-16 * np.maximum(T, 1e-300))
            # States on the curve (h_lo == 0) are already on the last arc.
            on_curve = inside & (sign != 0) & (h_lo >= 0)
            t_go = np.where(bracketed, T, np.where(on_curve, lo, np.where(sign == 0, 0.0, np.inf)))
            t_go = np.where(inside, t_go, np.inf)
            t_switch = np.where(bracketed, t1_of(np.where(bracketed, T, 0.0)), 0.0)
        t_switch = np.where(on_curve & (wa < 0), t_go, t_switch)  # curve of the first arc
        return Plan(sign.reshape(shape), np.minimum(t_switch, t_go).reshape(shape), t_go.reshape(shape))

    def min_time(self, x: np.ndarray) -> np.ndarray:
        """Min-max time ``t*(x)`` to the origin (s); ``inf`` outside ``X_0``."""
        return self.plan(x).t_go

    # -- geometry for plots ------------------------------------------------
    def switching_curve(self, s_max: float, num: int = 400) -> np.ndarray:
        """Points of ``M_1 = M_1^+ ∪ M_1^-`` up to time ``s_max`` (s), shape (2*num-1, 2).

        Ordered from the far end of ``M_1^+`` through the origin to ``M_1^-``.
        """
        s = np.linspace(0.0, s_max, num)
        lam = self.model.lam
        zeta = np.stack([_phi(lam[0], s), _phi(lam[1], s)], axis=-1)
        minus = self.model.v_max * self.model.from_eigen(zeta)
        return np.concatenate([-minus[::-1], minus[1:]])
