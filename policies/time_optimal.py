"""Min-max time-optimal feedback for axes of order n = 2, 3 and 4 (paper Section III).

By Theorem 11 the min-max feedback of the disturbed axis is the time-optimal
feedback ``f_v*`` of the v-system ``x' = A x + B v``, ``|v| <= v_max``:

    f_u*(x) = umax sign(f_v*(x)),     f_d*(x) = -dmax sign(f_v*(x))      (9), (10)

Work in normalised eigen-coordinates ``zeta = P^-1 x / v_max``, where every mode
obeys ``zeta_i' = lam_i zeta_i + w`` with ``|w| <= 1``, and write
``phi_i(s) = int_0^s e^{-lam_i tau} dtau = (1 - e^{-lam_i s}) / lam_i``.

The time-optimal control is bang-bang with at most ``n - 1`` switches, and every
bang-bang control with at most ``n - 1`` switches that reaches the origin is the
time-optimal one (distinct real eigenvalues: such a control is extremal, and
extremals of this linear problem are optimal and unique). With ``s`` the first
arc's sign, switches ``t_1 <= ... <= t_{n-1}`` and arrival ``T``, ``w = s zeta``
satisfies the ``n`` switching-time equations

    w = (-1)^n phi(T) + 2 sum_{j=1}^{n-1} (-1)^j phi(t_j)                        (*)

(for ``n = 2``: ``w = phi(T) - 2 phi(t_1)``).

Order 2 (:mod:`policies._kernels`):

* Switching curve ``M_1^- = {zeta = phi(s), s >= 0}`` (brought to the origin by
  ``w = -1`` in time ``s``) and ``M_1^+ = -M_1^-``. As ``phi_a`` is increasing, the
  curve is the graph ``zeta_b = Gamma(zeta_a) = sign(zeta_a) phi_b(phi_a^-1(|zeta_a|))``
  over a coordinate ``a`` with ``lam_a != 0``.
* The first arc is ``w = +1`` exactly where ``(lam_a - lam_b)(zeta_b - Gamma(zeta_a)) > 0``;
  on the curve it is the arc's own sign.
* Coordinate ``a`` of (*) gives ``t_1(T)`` explicitly; coordinate ``b`` leaves one scalar
  equation ``H(T) = 0`` with ``dH/dT = e^{-lam_a T} (e^{(lam_a-lam_b) T} - e^{(lam_a-lam_b) t_1})``,
  strictly monotone, so a safeguarded Newton iteration finds ``T`` (the min-max
  time ``t*(x)``) for whole arrays of states at once.
* ``X_0`` (Hu & Lin): the stable and neutral modes are free; an unstable mode needs
  ``|zeta_i| < 1/lam_i``; with two unstable modes also ``H(inf)`` must lie beyond the root.

Orders 3 and 4 (:mod:`policies._kernels_n`, one implementation for both), with the
eigenvalues ascending:

* The switching surface ``M_{n-1}`` (states that at most ``n - 2`` switches bring to
  the origin, paper Section III-C) is the graph ``zeta_0 = G(zeta_1, ..., zeta_{n-1})``:
  the order-(n-1) plan of the other modes, run in mode 0. So ``M_{n-1}`` is evaluated
  online by one lower-order plan (recursively, down to order 2) instead of being
  tabulated: the first arc is ``+1`` where ``(-1)^n (zeta_0 - G) > 0``.
* Newton's method solves (*) from the sub-plan with a short arc added at its end
  (the state lies near ``M_{n-1}^s``) or at its start (near ``M_{n-1}^{-s}``), or from
  a given earlier plan (``start``: warm start along a trajectory). A stable mode's
  equation is multiplied by ``e^{lam_i T}``, which keeps every term bounded, so plans
  may be long.
* If Newton fails, the first arc is followed to where it meets ``M_{n-1}``: the
  surface offset ``zeta_0(t) - G(...)`` along the arc has exactly one root (the plan is
  unique), found by Newton with its exact rate inside a bracket; the sub-plan from
  there completes the plan.
* ``X_0``: the modes are taken out most stable first, so a stable or neutral mode
  taken out leaves ``X_0`` unchanged (it is free); once only unstable modes are left,
  a state is outside ``X_0`` exactly when its first arc leaves the ``X_0`` of the
  remaining modes before it meets the surface. A found plan is its own certificate
  of membership.

The per-state work is compiled; this module holds the model-level data and the
array interface.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import _kernels, _kernels_n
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


ORDERS = (2, 3, 4)  # axis orders with a min-max feedback


@dataclass(frozen=True)
class Plan:
    """Time-optimal plan from each state (arrays of the states' batch shape ``...``).

    The planned control, ``tau`` seconds after the state's sample, is
    ``umax * sign * (-1)^(number of switches <= tau)`` while ``tau < t_go``, then 0
    (:meth:`control_sign`).

    Attributes
    ----------
    sign : ndarray of float, shape (...)
        Sign of the first arc (+1 or -1; 0 at the origin and outside ``X_0``).
    t_switch : ndarray, shape (...)
        Time to the first switch (s), ``0 <= t_switch <= t_go``; ``switches[..., 0]``.
    t_go : ndarray, shape (...)
        Min-max time to the origin ``t*(x)`` (s); ``inf`` outside ``X_0`` (sign 0),
        and also, with ``t_switch = inf``, for a state of ``X_0`` so far away that
        its plan cannot be computed in floating point (longer than ``700 / max|lam|``
        s for order 2, where ``e^{lam T}`` overflows; for orders 3 and 4 when the
        order-2 plan inside it is): then only the first arc's sign is known (for
        orders 3 and 4 not even that: sign 0).
    switches : ndarray, shape (..., n - 1)
        All switch times (s), ascending; a plan with fewer switches is padded with
        ``t_go`` (a switch at ``t_go`` changes nothing). Defaults to
        ``t_switch[..., None]`` (order 2). In a :class:`PlanTable` of several orders
        the last axis has ``n_max - 1`` entries.
    """

    sign: np.ndarray
    t_switch: np.ndarray
    t_go: np.ndarray
    switches: np.ndarray | None = None

    def __post_init__(self):
        if self.switches is None:
            object.__setattr__(self, "switches", np.asarray(self.t_switch)[..., None])

    def control_sign(self, tau: np.ndarray) -> np.ndarray:
        """Sign of the planned control ``tau`` seconds after the plan's sample.

        ``tau`` (s) broadcasts against the plan's batch shape; returns that shape.
        """
        tau = np.asarray(tau)
        passed = np.sum(tau[..., None] >= self.switches, axis=-1)
        return np.where(passed % 2 == 0, self.sign, -self.sign) * (tau < self.t_go)

    def advance(self, dt: float) -> "Plan":
        """The same control as a plan made ``dt`` s later (switches passed are dropped,
        the sign follows them): the warm start of the next sample's plan."""
        left = self.switches - dt
        passed = np.sum(left <= 0.0, axis=-1)
        k = left.shape[-1]
        t_go = np.maximum(self.t_go - dt, 0.0)
        index = np.arange(k) + passed[..., None]
        shifted = np.take_along_axis(left, np.minimum(index, k - 1), axis=-1)
        switches = np.where(index < k, shifted, t_go[..., None])
        sign = np.where(passed % 2 == 0, self.sign, -self.sign) * (t_go > 0)
        return Plan(sign, switches[..., 0], t_go, switches)


class MinMaxFeedback:
    """``f_v*``, ``f_u*``, ``f_d*``, the min-max time and the plan for an axis of order
    n = 2, 3 or 4.

    All methods take states of shape (..., n) in the axis's units and are vectorised
    (no Python loop over states).
    """

    def __init__(self, model: AxisModel):
        if model.n not in ORDERS:
            raise ModelError(
                f"the min-max feedback is implemented for axes of order n = 2, 3 or 4; this axis has "
                f"n = {model.n}",
                "A",
            )
        self.model = model
        lam = model.lam
        self._Z = model.P_inv / model.v_max  # zeta = Z x
        if model.n == 2:
            # Graph coordinate a: a non-zero eigenvalue (at most one is zero).
            self.a = int(np.argmax(np.abs(lam)))
            self.b = 1 - self.a
            self.lam_a = float(lam[self.a])
            self.lam_b = float(lam[self.b])
            self.orient = float(np.sign(self.lam_a - self.lam_b))
            self._Zab = np.ascontiguousarray(self._Z[[self.a, self.b]])  # x -> (zeta_a, zeta_b)
            self._span = 700.0 / max(abs(self.lam_a), abs(self.lam_b))  # e^{lam T} stays finite below (s)
        self._table = PlanTable([self])

    # -- coordinates -------------------------------------------------------
    def zeta(self, x: np.ndarray) -> np.ndarray:
        """Normalised eigen-coordinates ``P^-1 x / v_max``, shape (..., n)."""
        return np.asarray(x, dtype=float) @ self._Z.T

    # -- X_0 ---------------------------------------------------------------
    def in_X0(self, x: np.ndarray) -> np.ndarray:
        """Membership in the null-controllable region ``X_0`` (open), bool (...)."""
        if self.model.n == 2:
            xs = _kernels.as_states(x)
            out = np.empty(xs.shape[0], dtype=bool)
            _kernels.inside_array(xs, self._Zab, self.lam_a, self.lam_b, self.orient, out)
            return out.reshape(np.shape(x)[:-1])
        _, status = self._table.plan_status(self._rows(x), x)
        return (status != _kernels_n.OUTSIDE).reshape(np.shape(x)[:-1])

    # -- feedback laws ---------------------------------------------------------
    def sign(self, x: np.ndarray) -> np.ndarray:
        """``sign(f_v*(x))``: +1, -1, or 0 at the origin and outside ``X_0``."""
        if self.model.n != 2:
            return self.plan(x).sign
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
    def plan(self, x: np.ndarray, start: Plan | None = None) -> Plan:
        """Time-optimal plan (first-arc sign, switch times, min-max time) from ``x``.

        Parameters
        ----------
        x : ndarray, shape (..., n)
            States.
        start : Plan, optional
            Plans of nearby states, of the same batch shape (typically the previous
            sample's plans brought to now by :meth:`Plan.advance`): the start of Newton's
            method for orders 3 and 4. A start that does not converge is replaced by a
            cold start, so it affects speed, never the plan. Ignored for order 2.

        Returns
        -------
        Plan
            Of batch shape ``...``, with ``switches`` of shape (..., n - 1).
        """
        shape = np.shape(x)[:-1]
        if start is not None:
            start = Plan(*(np.reshape(a, (-1,) + np.shape(a)[len(shape):])
                           for a in (start.sign, start.t_switch, start.t_go, start.switches)))
        p = self._table.plan(self._rows(x), x, start)
        return Plan(p.sign.reshape(shape), p.t_switch.reshape(shape), p.t_go.reshape(shape),
                    p.switches.reshape(shape + (self.model.n - 1,)))

    def min_time(self, x: np.ndarray) -> np.ndarray:
        """Min-max time ``t*(x)`` to the origin (s); ``inf`` outside ``X_0``."""
        return self.plan(x).t_go

    def _rows(self, x) -> np.ndarray:
        return np.zeros(int(np.prod(np.shape(x)[:-1])), dtype=np.int64)

    # -- geometry for plots ------------------------------------------------
    def switching_curve(self, s_max: float, num: int = 400) -> np.ndarray:
        """Points of ``M_1 = M_1^+ ∪ M_1^-`` up to time ``s_max`` (s), shape (2*num-1, n).

        ``M_1^-`` holds the states that ``v = -v_max`` brings to the origin in time
        ``s``; ordered from the far end of ``M_1^+`` through the origin to ``M_1^-``.
        For n = 2 this is the switching curve; for n >= 3 it is the curve of
        single-arc states, the edge where ``M_2^+`` and ``M_2^-`` meet.
        """
        s = np.linspace(0.0, s_max, num)
        zeta = np.stack([_phi(lam, s) for lam in self.model.lam], axis=-1)
        minus = self.model.v_max * self.model.from_eigen(zeta)
        return np.concatenate([-minus[::-1], minus[1:]])


class PlanTable:
    """Plans of states of several axis models (orders 2 to 4 mixed), one compiled call
    per order.

    Parameters
    ----------
    feedbacks : sequence of MinMaxFeedback
        Model ``m`` of :meth:`plan` is ``feedbacks[m]``.
    """

    def __init__(self, feedbacks):
        self.orders = np.array([f.model.n for f in feedbacks], dtype=np.int64)
        self.n_max = int(self.orders.max())
        # Order 2 (the compiled n = 2 kernel); placeholders for the other models.
        two = [f if f.model.n == 2 else None for f in feedbacks]
        self._Z = np.ascontiguousarray([f._Zab if f else np.zeros((2, 2)) for f in two])
        self._la, self._lb, self._orient, self._span = (
            np.array([getattr(f, k) if f else 1.0 for f in two], dtype=float)
            for k in ("lam_a", "lam_b", "orient", "_span"))
        # Orders 3 and 4: x -> zeta and the ascending eigenvalues, zero-padded to n_max.
        self._Zn = np.zeros((len(feedbacks), self.n_max, self.n_max))
        self._lam = np.zeros((len(feedbacks), self.n_max))
        for m, f in enumerate(feedbacks):
            n = f.model.n
            self._Zn[m, :n, :n] = f._Z
            self._lam[m, :n] = f.model.lam

    def plan(self, model: np.ndarray, x: np.ndarray, start: Plan | None = None) -> Plan:
        """Plans from states ``x`` of models ``model``, flat arrays (k,).

        Parameters
        ----------
        model : ndarray of int, shape (k,)
            Index of each state's axis model in this table.
        x : ndarray, shape (k, n_max)
            States in the axes' units; a state of an order-n model uses ``x[:, :n]``
            (the rest is ignored: zero-pad).
        start : Plan, optional
            Flat plans (k,) to start Newton from, e.g. ``previous.advance(dt)`` for the
            same rows one sample of ``dt`` s later (see :meth:`MinMaxFeedback.plan`).

        Returns
        -------
        Plan
            ``sign`` (k,) in {-1, 0, +1}; ``switches`` (k, n_max - 1), s after the
            sample, ascending, padded with ``t_go``; ``t_switch = switches[:, 0]``;
            ``t_go`` (k,) s, ``inf`` outside ``X_0``. The control ``tau`` s after the
            sample is ``umax * sign * (-1)^(number of switches <= tau)`` while
            ``tau < t_go``, then 0 (:meth:`Plan.control_sign`); the worst-case
            disturbance against it is ``-dmax`` times the same sign.
        """
        return self.plan_status(model, x, start)[0]

    def plan_status(self, model, x, start=None) -> tuple[Plan, np.ndarray]:
        """:meth:`plan` and the status per state: ``_kernels_n.OUTSIDE`` (0, outside
        ``X_0``), ``PLANNED`` (1) or ``FAR`` (2, in ``X_0``, plan not computable)."""
        model = np.ascontiguousarray(model, dtype=np.int64)
        x = np.asarray(x, dtype=np.float64)
        x = x.reshape(model.shape[0], x.shape[-1])  # (k, n_max); k may be 0
        if self.n_max == 2:
            sign, t_switch, t_go = self._plan_2(model, x)
            return Plan(sign, t_switch, t_go), np.where(np.isinf(t_go) & (sign == 0), 0, 1)
        k, w = model.shape[0], self.n_max - 1
        sign, t_go = np.empty(k), np.empty(k)
        switches, status = np.empty((k, w)), np.empty(k, dtype=np.int64)
        order = self.orders[model]
        two = np.flatnonzero(order == 2)
        if two.size:
            s2, ts2, tg2 = self._plan_2(model[two], x[two, :2])
            sign[two], t_go[two], switches[two] = s2, tg2, tg2[:, None]
            switches[two, 0] = ts2
            status[two] = np.where(np.isinf(tg2) & (s2 == 0), 0, 1)
        more = np.flatnonzero(order > 2)
        if more.size:
            sign[more], switches[more], t_go[more], status[more] = self._plan_n(
                model[more], x[more], None if start is None else _take(start, more))
        return Plan(sign, switches[:, 0], t_go, switches), status

    def _plan_2(self, model, x):
        xs = _kernels.as_states(x)
        k = xs.shape[0]
        sign, t_switch, t_go = (np.empty(k) for _ in range(3))
        _kernels.plan_array(xs, model, self._Z, self._la, self._lb, self._orient, self._span,
                            sign, t_switch, t_go)
        return sign, t_switch, t_go

    def _plan_n(self, model, x, start):
        k, n_max = model.shape[0], self.n_max
        xs = np.zeros((k, n_max))
        xs[:, : x.shape[1]] = x[:, :n_max]
        if start is None:
            warm, s0, t0 = np.zeros(k, dtype=np.bool_), np.zeros(k), np.zeros((k, n_max))
        else:
            s0 = np.ascontiguousarray(start.sign, dtype=float)
            t0 = np.zeros((k, n_max))
            n_of = self.orders[model]
            sw = np.asarray(start.switches, dtype=float)
            t0[:, : sw.shape[1]] = sw[:, : n_max - 1]
            t0[np.arange(k), n_of - 1] = start.t_go  # switches of order n, then T
            warm = (s0 != 0) & np.isfinite(start.t_go) & (np.asarray(start.t_go) > 0)
        sign, times = np.empty(k), np.empty((k, n_max))
        status = np.empty(k, dtype=np.int64)
        _kernels_n.plan_n_array(xs, model, self._Zn, self._lam, self.orders, warm, s0, t0, sign, times,
                                status)
        n_of = self.orders[model]
        t_go = times[np.arange(k), n_of - 1]
        col = np.arange(n_max - 1)
        switches = np.where(col < (n_of - 1)[:, None], times[:, : n_max - 1], t_go[:, None])
        outside = status == _kernels_n.OUTSIDE
        switches[outside] = 0.0
        return sign, switches, t_go, status


def _take(plan: Plan, rows: np.ndarray) -> Plan:
    return Plan(*(np.asarray(a)[rows] for a in (plan.sign, plan.t_switch, plan.t_go, plan.switches)))
