"""A saturated linear baseline: ``u = sat(-K x, umax)`` held over each sample period.

This is the controller people fly (a state-feedback gain, clipped to the actuator's
authority, one command per sample), as a baseline for the min-max feedback. It is
designed per axis model and sample period:

* **Gain.** ``K`` is the discrete-time LQR gain of the axis discretised with a
  zero-order hold at the sample period ``Ts`` (``x+ = Ad x + Bd u``,
  ``Ad = e^{A Ts}``, ``Bd = int_0^Ts e^{A s} ds B``), from
  ``scipy.linalg.solve_discrete_are``. Weights by Bryson's rule: ``Q = diag(1 / w_i^2)``
  with ``w_i`` the half-extent of ``W`` along state ``i`` (``scales``, ``limits`` or
  ``alpha``), ``R = 1 / umax^2``: a state at the edge of ``W`` costs as much as the
  full control authority, so the gain uses ``umax`` where ``W`` ends and not long
  before (a faster gain saturates inside ``W``, a slower one lets ``dmax`` push the
  state out).
* **Its own safe set.** Under a persistent ``|d| <= dmax`` the region where the
  saturated loop keeps the state is not ``S*``. The design finds the largest
  sublevel set ``E_c = {x : x' P x <= c}`` of the LQR's Lyapunov function inside
  ``W`` that the sampled saturated loop keeps invariant (:func:`design_linear`); a
  run counts safety violations of an axis from when its state first entered
  ``E_c``. When no such set exists the design is refused.

The invariance check works on the ZOH model at the sample ticks, over the sampled
loop the engine runs: with a command delay the control acting over ``[t_k, t_k +
Ts)`` comes from the ground station's prediction of ``x_k``, off by a point of
``2 A_D(Ts)`` (the disturbance over the last period and the estimate's, each in
``A_D(Ts)``); a command is held for up to ``1 + lost_frames`` periods when samples
are missing; the disturbance over ``j`` periods is a point of ``A_D(j Ts)`` (it may
vary within a period). For every state of ``E_c`` (a grid of levels and directions),
every hold ``j`` and the two ends of the interval of controls the prediction error
allows (the next state is convex in ``u``), it checks

    sqrt(V(Ad^j x + G_j u)) + max_{w in A_D(j Ts)} |P^(1/2) w| <= sqrt(c),    G_j = sum_{i<j} Ad^i Bd,

and that the path between the ticks stays in ``W`` (the ``W``-gauge of the
disturbance-free path on 8 points of each period plus the largest gauge of
``A_D``). Like the direction searches of :mod:`policies.sets` this is a dense
numerical check, not a certificate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import solve_discrete_are, sqrtm

from .model import AxisModel, ModelError
from .sets import max_over_directions, support_AD

__all__ = ["LinearDesign", "design_linear", "zoh"]

LEVEL_RATIO = 0.97
"""Ratio between the levels ``c`` tried, from the largest inside ``W`` down."""
LEVEL_STEPS = 150
"""Most levels tried (down to ``0.97^150 = 1 %`` of the largest)."""


def zoh(model: AxisModel, Ts: float) -> tuple[np.ndarray, np.ndarray]:
    """``(Ad, Bd)``: the axis discretised with a zero-order hold at ``Ts`` (s), exactly
    through eigen-coordinates (``P^-1 B = 1``: ``Bd = P psi(lam, Ts)``)."""
    lam = model.lam
    Ad = (model.P * np.exp(lam * Ts)) @ model.P_inv
    return Ad, model.P @ _psi(lam, Ts)


def _psi(lam: np.ndarray, s) -> np.ndarray:
    """``(e^{lam s} - 1) / lam`` (``s`` where ``lam = 0``), shape (..., n) for ``s`` of shape (...)."""
    s = np.asarray(s, dtype=float)[..., None]
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.expm1(lam * s) / lam
    return np.where(lam == 0, s, out)


@dataclass(frozen=True, eq=False)
class LinearDesign:
    """The saturated linear baseline of one axis model.

    Attributes
    ----------
    model : AxisModel
    period : float
        Sample period ``Ts`` (s); the control is held over it.
    delay : bool
        A command acts one period after its sample (from the predicted state).
    lost_frames : int
        Periods a command may be held beyond its own.
    K : ndarray (n,)
        The gain (input units per state unit): ``u = sat(-K x, umax)``.
    P : ndarray (n, n)
        The LQR's cost-to-go matrix; ``V(x) = x' P x``.
    Q : ndarray (n, n), R : float
        The LQR weights.
    level : float
        ``c`` of the invariant set ``E_c = {x' P x <= c}`` inside ``W``.
    level_in_W : float
        The largest ``c`` with ``E_c`` inside ``W`` (``level <= level_in_W``).
    poles : ndarray (n,)
        Eigenvalues of ``Ad - Bd K`` (the unsaturated closed loop per period).
    """

    model: AxisModel
    period: float
    delay: bool
    lost_frames: int
    K: np.ndarray
    P: np.ndarray
    Q: np.ndarray
    R: float
    level: float
    level_in_W: float
    poles: np.ndarray

    def inside(self, x: np.ndarray) -> np.ndarray:
        """Membership of states ``x`` (..., n) in ``E_c`` (relative tolerance 1e-9)."""
        x = np.asarray(x, dtype=float)
        return np.einsum("...i,ij,...j->...", x, self.P, x) <= self.level * (1 + 1e-9)

    def control(self, x: np.ndarray) -> np.ndarray:
        """``sat(-K x, umax)`` of states ``x`` (..., n) (input units)."""
        return np.clip(-np.asarray(x, dtype=float) @ self.K, -self.model.umax, self.model.umax)

    def summary(self) -> dict:
        """Plain values for ``fleet-sim design --json`` (``poles`` as ``[real, imaginary]`` pairs;
        ``invariant_size``: ``sqrt(level / level_in_W)``, 1 for the largest ellipse inside ``W``)."""
        size = float(np.sqrt(self.level / self.level_in_W))
        return {"gain": self.K.tolist(), "Q": np.diag(self.Q).tolist(), "R": self.R,
                "poles": [[float(p.real), float(p.imag)] for p in self.poles], "level": self.level, "level_in_W": self.level_in_W,
                "invariant_size": size, "lyapunov_P": self.P.tolist()}


def _half_extents(model: AxisModel) -> np.ndarray:
    """Half-extent of ``W`` along each state axis (state units)."""
    return model.region.support(np.eye(model.n))


def design_linear(model: AxisModel, period: float, delay: bool = False, lost_frames: int = 0) -> LinearDesign:
    """The LQR gain and the invariant sublevel set of the saturated sampled loop.

    Parameters
    ----------
    model : AxisModel
    period : float
        Sample period (s), > 0.
    delay : bool
        Commands act one period after their sample (a latency or a shared channel).
    lost_frames : int
        Consecutive missing samples during which a command is held.

    Raises
    ------
    ModelError
        Key ``policy.kind``: no sublevel set of ``x' P x`` inside ``W`` is invariant.
    """
    n = model.n
    Ad, Bd = zoh(model, period)
    Q = np.diag(1.0 / _half_extents(model) ** 2)
    R = 1.0 / model.umax ** 2
    P = solve_discrete_are(Ad, Bd[:, None], Q, np.array([[R]]))
    P = 0.5 * (P + P.T)
    K = np.linalg.solve(np.array([[R + Bd @ P @ Bd]]), (Bd @ P @ Ad)[None, :])[0]
    poles = np.linalg.eigvals(Ad - np.outer(Bd, K))
    Ph = np.real(sqrtm(P))
    Ph_inv = np.linalg.inv(Ph)
    P_inv = np.linalg.inv(P)
    region = model.region
    # E_c inside W: sqrt(c) max_eta sqrt(eta' P^-1 eta) / h_W(eta) <= 1
    ratio, _ = max_over_directions(lambda e: np.sqrt(np.einsum("...i,ij,...j->...", e, P_inv, e))
                                   / region.support(e), n, region.directions())
    c_W = 1.0 / ratio ** 2
    check = _Check(model, period, delay, lost_frames, Ad, Bd, K, P, Ph, Ph_inv)
    c = c_W
    for _ in range(LEVEL_STEPS):
        if check(c):
            return LinearDesign(model, period, delay, lost_frames, K, P, Q, R, c, c_W, poles)
        c *= LEVEL_RATIO
    raise ModelError(
        f"the saturated linear baseline u = sat(-K x, umax) has no invariant set inside W: no level set of its "
        f"Lyapunov function x'Px from the largest inside W down to 1 % of it is kept by the sampled loop under "
        f"|d| <= dmax = {model.dmax:g} (gain K = {np.array2string(K, precision=4)}); raise the sample rate "
        "or use another policy", "policy.kind")


def _extreme_disturbances(model: AxisModel, t: float, count: int = 24) -> np.ndarray:
    """Points (2 count, n) on the boundary of ``A_D(t)`` (n = 2): a disturbance
    ``±dmax`` that switches sign once, at ``s`` in ``[0, t]``, carries the state to
    ``±dmax (2 Phi(s) - Phi(t))``, ``Phi(s) = int_0^s e^{A sigma} B dsigma`` (every
    extreme point of ``A_D(t)`` is one of these: its switching function
    ``eta' e^{A sigma} B`` has at most one zero)."""
    phi = _psi(model.lam, np.linspace(0.0, t, count)) @ model.P.T  # Phi(s) for the grid of s
    pts = (2.0 * phi - phi[-1]) * model.dmax
    return np.concatenate([pts, -pts])


class _Check:
    """The invariance test of one level ``c`` (see the module docstring)."""

    RADII = 10
    ANGLES = 120
    INTER = 4

    def __init__(self, model, Ts, delay, lost_frames, Ad, Bd, K, P, Ph, Ph_inv):
        n = model.n
        self.model, self.K, self.P = model, K, P
        self.umax = model.umax
        self.Ph_inv = Ph_inv
        holds = 1 + lost_frames
        # the prediction error moves -K x by at most k_e: h of 2 A_D(Ts) in the direction K
        self.k_e = 2.0 * float(support_AD(model, K, Ts)) if delay else 0.0
        self.steps = []  # per hold j: (Ad^j, G_j, extreme points of A_D(j Ts)); and between the ticks
        for j in range(holds):
            for k in range(1, self.INTER + 1):
                tau = (j + k / self.INTER) * Ts
                A_t, G_t = zoh(model, tau)
                self.steps.append((A_t, G_t, _extreme_disturbances(model, tau), k == self.INTER))
        theta = np.linspace(0.0, np.pi, self.ANGLES, endpoint=False)
        unit = np.stack([np.cos(theta), np.sin(theta)], axis=-1)
        radii = np.linspace(1.0 / self.RADII, 1.0, self.RADII)
        self.points = (radii[:, None, None] * unit[None, :, :]).reshape(-1, n)  # in P-norm units

    def __call__(self, c: float) -> bool:
        root = math.sqrt(c)
        x = (root * self.points) @ self.Ph_inv.T  # states with sqrt(x' P x) = radius * sqrt(c)
        v = -x @ self.K
        ends = [np.clip(v - self.k_e, -self.umax, self.umax), np.clip(v + self.k_e, -self.umax, self.umax)]
        region = self.model.region
        for u in ends:
            for A_t, G_t, w, at_tick in self.steps:
                path = (x @ A_t.T + np.outer(u, G_t))[:, None, :] + w[None, :, :]
                if np.max(region.gauge(path)) > 1.0:
                    return False
                if at_tick and np.max(np.einsum("kwi,ij,kwj->kw", path, self.P, path)) > c:
                    return False
        return True
