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

The per-state work is compiled (:mod:`policies._kernels`); this module holds the
model-level data and the array interface.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import _kernels
from .model import AxisModel, ModelError

__all__ = ["Plan", "MinMaxFeedback", "PlanTable"]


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
        Min-max time to the origin ``t*(x)`` (s); ``inf`` outside ``X_0`` (sign 0),
        and also, with ``t_switch = inf``, for a state of ``X_0`` so far away that
        its plan is longer than ``700 / max|lam|`` s (where ``e^{lam T}``
        overflows): then only the first arc's sign is known.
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
        self._Zab = np.ascontiguousarray(self._Z[[self.a, self.b]])  # x -> (zeta_a, zeta_b)
        self._span = 700.0 / max(abs(self.lam_a), abs(self.lam_b))  # e^{lam T} stays finite below (s)
        self._table = PlanTable([self])

    # -- coordinates -------------------------------------------------------
    def zeta(self, x: np.ndarray) -> np.ndarray:
        """Normalised eigen-coordinates ``P^-1 x / v_max``, shape (..., 2)."""
        return np.asarray(x, dtype=float) @ self._Z.T

    # -- X_0 ---------------------------------------------------------------
    def in_X0(self, x: np.ndarray) -> np.ndarray:
        """Membership in the null-controllable region ``X_0`` (open), bool (...)."""
        xs = _kernels.as_states(x)
        out = np.empty(xs.shape[0], dtype=bool)
        _kernels.inside_array(xs, self._Zab, self.lam_a, self.lam_b, self.orient, out)
        return out.reshape(np.shape(x)[:-1])

    # -- feedback laws ---------------------------------------------------------
    def sign(self, x: np.ndarray) -> np.ndarray:
        """``sign(f_v*(x))``: +1, -1, or 0 at the origin and outside ``X_0``."""
        xs = _kernels.as_states(x)
        out = np.empty(xs.shape[0])
        bounded = self.lam_a > 0 or self.lam_b > 0
        _kernels.sign_array(xs, self._Zab, self.lam_a, self.lam_b, self.orient, bounded, out)
        return out.reshape(np.shape(x)[:-1])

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
    def plan(self, x: np.ndarray) -> Plan:
        """Time-optimal plan (first-arc sign, switch time, min-max time) from ``x``."""
        shape = np.shape(x)[:-1]
        p = self._table.plan(np.zeros(int(np.prod(shape)), dtype=np.int64), x)
        return Plan(p.sign.reshape(shape), p.t_switch.reshape(shape), p.t_go.reshape(shape))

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


class PlanTable:
    """Plans of states of several axis models, in one compiled call.

    Parameters
    ----------
    feedbacks : sequence of MinMaxFeedback
        Model ``m`` of :meth:`plan` is ``feedbacks[m]``.
    """

    def __init__(self, feedbacks):
        self._Z = np.ascontiguousarray([f._Zab for f in feedbacks])
        self._la, self._lb, self._orient, self._span = (
            np.array([getattr(f, k) for f in feedbacks], dtype=float)
            for k in ("lam_a", "lam_b", "orient", "_span"))

    def plan(self, model: np.ndarray, x: np.ndarray) -> Plan:
        """Plans from states ``x`` (k, 2) of models ``model`` (k,) (see :meth:`MinMaxFeedback.plan`);
        flat arrays (k,)."""
        xs = _kernels.as_states(x)
        k = xs.shape[0]
        sign, t_switch, t_go = (np.empty(k) for _ in range(3))
        _kernels.plan_array(xs, np.ascontiguousarray(model, dtype=np.int64), self._Z, self._la, self._lb,
                            self._orient, self._span, sign, t_switch, t_go)
        return Plan(sign, t_switch, t_go)
