"""Axis model: the disturbed LTI subsystem of the paper and its safe region.

One drone axis (x, y, z, yaw, ...) obeys eq. (1) of the paper,

    x' = A x + B (u + d),    |u| <= umax,    |d| <= dmax < umax,

with state ``x`` of shape ``(n,)`` in the axis's own units (for a translational
axis: position in m and velocity in m/s), control ``u`` and disturbance ``d`` in the
units of ``B``'s input (m/s^2 for an acceleration-driven axis).

The offline design works in eigen-coordinates: with distinct real eigenvalues
``lam`` and ``A = P diag(lam) P^-1``, the columns of ``P`` are scaled so that
``P^-1 B = 1``. Every mode then obeys ``xi_i' = lam_i xi_i + (u + d)`` and every
switching function is a sum of ``n`` exponentials (see :mod:`policies.sets`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, Sequence

import numpy as np
from scipy.linalg import matrix_balance

__all__ = [
    "ModelError",
    "SafeRegion",
    "Ellipsoid",
    "Box",
    "ball",
    "weighted_ball",
    "box",
    "AxisModel",
]


class ModelError(ValueError):
    """An axis model or safe region that the theory cannot accept.

    ``key`` names the offending parameter (``A``, ``B``, ``umax``, ``dmax``,
    ``alpha``, ``scales``, ``limits``) so a scenario loader can point at it.
    """

    def __init__(self, message: str, key: str | None = None):
        self.message = message
        self.key = key
        super().__init__(message)


# ----------------------------------------------------------------------------
# Safe regions W
# ----------------------------------------------------------------------------
class SafeRegion(Protocol):
    """A convex, closed, origin-symmetric safe region ``W`` in state space."""

    kind: str

    @property
    def n(self) -> int: ...

    def support(self, eta: np.ndarray) -> np.ndarray:
        """Support function ``h_W(eta)``; ``eta`` shape (..., n) -> (...)."""

    def gauge(self, x: np.ndarray) -> np.ndarray:
        """Minkowski gauge of ``x`` (shape (..., n) -> (...)): <= 1 inside ``W``.

        For the paper's ball this is ``||x||_2 / alpha``.
        """

    def directions(self) -> np.ndarray | None:
        """Unit directions that suffice to test ``P ⊆ W`` for any convex
        symmetric ``P``, shape (k, n); ``None`` when a search is needed."""

    def describe(self) -> dict: ...


def _is_number(value) -> bool:
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))


def _numbers(values, key: str, expected: str) -> np.ndarray:
    """``values`` (a number, or a list or nested list of numbers) as a float array;
    strings and booleans are not numbers. ``expected`` says what ``key`` should be."""
    if isinstance(values, np.ndarray) and values.dtype.kind in "iuf":
        return values.astype(float)
    items = [values] if _is_number(values) else np.asarray(values, dtype=object).reshape(-1)
    if not all(_is_number(v) for v in items):
        raise ModelError(f"must be {expected}, got {values!r}", key)
    try:
        return np.asarray(values, dtype=float)
    except ValueError:  # rows of different lengths
        raise ModelError(f"must be {expected} (rows of equal length), got {values!r}", key) from None


MAGNITUDE_RANGE = (1e-100, 1e100)
"""Magnitudes of the nonzero numbers of a model (entries of ``A`` and ``B``, ``umax``,
``dmax``, the sizes of ``W``) that the design computes with: products and squares of
them stay far from floating-point underflow and overflow."""


def _check_magnitudes(arr: np.ndarray, key: str) -> None:
    """Refuse nonzero magnitudes outside :data:`MAGNITUDE_RANGE` on ``key``."""
    low, high = MAGNITUDE_RANGE
    size = np.abs(arr[arr != 0])
    if np.any(size < low) or np.any(size > high):
        raise ModelError(f"nonzero values must lie between {low:g} and {high:g} in magnitude (choose other "
                         f"units), got {arr.tolist()}", key)


def _positive_vector(values, n: int, key: str) -> np.ndarray:
    arr = _numbers(values, key, f"a number or a list of {n} numbers")
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,):
        raise ModelError(f"must be a number or a list of {n} numbers, got shape {arr.shape}", key)
    if not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise ModelError(f"must be finite and > 0, got {arr.tolist()}", key)
    _check_magnitudes(arr, key)
    return arr


@dataclass(frozen=True)
class Ellipsoid:
    """Weighted ball ``W = { x : ||x / scales||_2 <= 1 }``.

    ``scales`` (shape (n,)) are the limits of each state along its own axis, e.g.
    ``[0.5 m, 1.0 m/s]``. The paper's ball ``||x||_2 <= alpha`` has all scales equal
    to ``alpha``; ``kind`` says which form the user wrote.
    """

    scales: np.ndarray
    kind: str = "weighted-ball"

    @property
    def n(self) -> int:
        return self.scales.shape[0]

    def support(self, eta):
        return np.linalg.norm(np.asarray(eta) * self.scales, axis=-1)

    def gauge(self, x):
        return np.linalg.norm(np.asarray(x) / self.scales, axis=-1)

    def directions(self):
        return None

    def describe(self) -> dict:
        if self.kind == "ball":
            return {"kind": "ball", "alpha": float(self.scales[0])}
        return {"kind": self.kind, "scales": self.scales.tolist()}


@dataclass(frozen=True)
class Box:
    """Box ``W = { x : |x_i| <= limits_i }``; ``limits`` shape (n,)."""

    limits: np.ndarray
    kind: str = "box"

    @property
    def n(self) -> int:
        return self.limits.shape[0]

    def support(self, eta):
        return np.abs(np.asarray(eta)) @ self.limits

    def gauge(self, x):
        return np.max(np.abs(np.asarray(x)) / self.limits, axis=-1)

    def directions(self):
        # P ⊆ box  iff  h_P(e_i) <= limit_i for every coordinate direction e_i.
        return np.eye(self.n)

    def describe(self) -> dict:
        return {"kind": "box", "limits": self.limits.tolist()}


def ball(alpha: float, n: int) -> Ellipsoid:
    """The paper's safe region ``||x||_2 <= alpha``."""
    if np.ndim(alpha) != 0:
        raise ModelError("must be a single number (the radius of W)", "alpha")
    return Ellipsoid(_positive_vector(alpha, n, "alpha"), kind="ball")


def weighted_ball(scales: Sequence[float], n: int) -> Ellipsoid:
    """``||x / scales||_2 <= 1``: per-state limits, e.g. metres and m/s."""
    return Ellipsoid(_positive_vector(scales, n, "scales"))


def box(limits: Sequence[float], n: int) -> Box:
    """``|x_i| <= limits_i``."""
    return Box(_positive_vector(limits, n, "limits"))


# ----------------------------------------------------------------------------
# Axis model
# ----------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class AxisModel:
    """A validated axis model in the paper's notation.

    Build it with :meth:`AxisModel.build`, which refuses what the theory cannot
    handle. Arrays are read-only.

    Attributes
    ----------
    A : ndarray, shape (n, n)
    B : ndarray, shape (n,)
    umax, dmax : float
        Bounds on control and disturbance (units of ``B``'s input); ``0 < dmax < umax``.
    region : SafeRegion
        Safe region ``W``.
    lam : ndarray, shape (n,)
        Distinct real eigenvalues of ``A``, ascending (1/s).
    P, P_inv : ndarray, shape (n, n)
        Eigenvectors scaled so that ``P_inv @ B == 1``.
    """

    A: np.ndarray
    B: np.ndarray
    umax: float
    dmax: float
    region: SafeRegion
    lam: np.ndarray = field(repr=False)
    P: np.ndarray = field(repr=False)
    P_inv: np.ndarray = field(repr=False)

    @property
    def n(self) -> int:
        return self.B.shape[0]

    @property
    def v_max(self) -> float:
        """``umax - dmax``: the control authority left after the worst disturbance."""
        return self.umax - self.dmax

    @property
    def hurwitz(self) -> bool:
        return bool(np.all(self.lam < 0))

    @property
    def unstable_modes(self) -> np.ndarray:
        """Indices of eigenvalues with ``lam > 0`` (those bound ``X_0``)."""
        return np.flatnonzero(self.lam > 0)

    def to_eigen(self, x: np.ndarray) -> np.ndarray:
        """Eigen-coordinates ``xi = P^-1 x``; shape (..., n) -> (..., n)."""
        return np.asarray(x) @ self.P_inv.T

    def from_eigen(self, xi: np.ndarray) -> np.ndarray:
        """State ``x = P xi``; shape (..., n) -> (..., n)."""
        return np.asarray(xi) @ self.P.T

    def describe(self) -> dict:
        return {
            "n": self.n,
            "A": self.A.tolist(),
            "B": self.B.tolist(),
            "umax": self.umax,
            "dmax": self.dmax,
            "eigenvalues": self.lam.tolist(),
            "region": self.region.describe(),
        }

    @classmethod
    def build(
        cls,
        A,
        B,
        umax: float,
        dmax: float,
        *,
        alpha: float | None = None,
        scales: Sequence[float] | None = None,
        limits: Sequence[float] | None = None,
    ) -> "AxisModel":
        """Validate the paper's assumptions and build the model.

        Exactly one of ``alpha`` (ball, the paper's ``W``), ``scales`` (weighted
        ball) or ``limits`` (box) gives the safe region.

        Raises
        ------
        ModelError
            With ``key`` set to the offending parameter and a message saying what
            is wrong and what to do.
        """
        A = _matrix(A)
        n = A.shape[0]
        B = _input_vector(B, n)
        umax = _scalar(umax, "umax")
        dmax = _scalar(dmax, "dmax")
        if dmax <= 0:
            raise ModelError(
                f"must be > 0 (got {dmax:g}); the theory needs a persistent disturbance bound", "dmax"
            )
        if dmax >= umax:
            raise ModelError(
                f"must be < umax (got dmax={dmax:g}, umax={umax:g}): the control must be able to "
                "out-push the worst disturbance",
                "dmax",
            )
        given = [k for k, v in (("alpha", alpha), ("scales", scales), ("limits", limits)) if v is not None]
        if len(given) > 1:
            raise ModelError(f"give only one safe region, not {' and '.join(given)}", given[1])
        if limits is not None:
            region: SafeRegion = box(limits, n)
        elif scales is not None:
            region = weighted_ball(scales, n)
        elif alpha is not None:
            region = ball(alpha, n)
        else:
            raise ModelError("a safe region is required: alpha (ball), scales or limits", "alpha")

        _check_controllable(A, B)
        lam, P = _distinct_real_eigen(A)
        # Scale eigenvectors so that P^-1 B = 1 (possible because (A, B) is controllable).
        b_tilde = np.linalg.solve(P, B)
        P = P * b_tilde
        P_inv = np.linalg.inv(P)
        for arr in (A, B, lam, P, P_inv):
            arr.setflags(write=False)
        return cls(A, B, umax, dmax, region, lam, P, P_inv)


def _matrix(A) -> np.ndarray:
    A = _numbers(A, "A", "a square matrix of numbers (a list of rows)")
    if A.ndim != 2 or A.shape[0] != A.shape[1] or A.shape[0] < 1:
        raise ModelError(f"must be a square matrix (list of n rows of n numbers), got shape {A.shape}", "A")
    if not np.all(np.isfinite(A)):
        raise ModelError("must hold finite numbers only", "A")
    _check_magnitudes(A, "A")
    return A.copy()


def _input_vector(B, n: int) -> np.ndarray:
    B = _numbers(B, "B", f"a list of {n} numbers")
    if B.ndim == 2 and 1 in B.shape:
        B = B.reshape(-1)
    if B.shape != (n,):
        raise ModelError(f"must be a list of {n} numbers (one per row of A), got shape {B.shape}", "B")
    if not np.all(np.isfinite(B)):
        raise ModelError("must hold finite numbers only", "B")
    _check_magnitudes(B, "B")
    return B.copy()


def _scalar(value, key: str) -> float:
    if not _is_number(value):
        raise ModelError(f"must be a number, got {value!r}", key)
    value = float(value)
    if not np.isfinite(value):
        raise ModelError(f"must be finite, got {value}", key)
    if value <= 0 and key == "umax":
        raise ModelError(f"must be > 0, got {value:g}", key)
    _check_magnitudes(np.array([value]), key)
    return value


def _check_controllable(A: np.ndarray, B: np.ndarray) -> None:
    """Refuse an uncontrollable ``(A, B)``, by the Hautus test: ``[A - lam I, B]`` has
    rank ``n`` at every eigenvalue ``lam`` of ``A``.

    The test is scale-invariant: each matrix is equilibrated (rows and columns scaled
    to unit norm, which changes no rank) before its smallest singular value is
    compared with its largest, so a change of units of the states or of the input
    (a diagonal similarity, ``B`` scaled) cannot make a controllable model look
    uncontrollable, however far apart its time scales (e.g. ``A = [[0, 1], [0, -1e6]]``).
    """
    n = A.shape[0]
    if not np.any(B):
        raise ModelError("must not be all zeros: the control would act on no state", "B")
    for lam in np.linalg.eigvals(A):
        M = _equilibrated(np.column_stack([A - lam * np.eye(n), B]))
        s = np.linalg.svd(M, compute_uv=False)
        if s[n - 1] <= CONTROLLABILITY_RTOL * s[0]:
            raise ModelError(
                "(A, B) is not controllable: the input B cannot move the mode of eigenvalue "
                f"{np.round(lam, 9):g} (Hautus test); check B and the couplings in A",
                "A",
            )


CONTROLLABILITY_RTOL = 1e-9
"""Smallest singular value of an equilibrated Hautus matrix, relative to its largest,
below which a mode counts as uncontrollable."""


def _equilibrated(M: np.ndarray, rounds: int = 8) -> np.ndarray:
    """``M`` with its nonzero rows and columns alternately scaled to unit 2-norm."""
    M = np.array(M, dtype=complex)
    for _ in range(rounds):
        for axis in (1, 0):
            norm = np.linalg.norm(M, axis=axis, keepdims=True)
            M = np.divide(M, norm, out=np.zeros_like(M), where=norm > 0)
    return M


def _distinct_real_eigen(A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    lam, P = np.linalg.eig(A)
    n = A.shape[0]
    scale = float(np.max(np.abs(lam)))  # tolerances relative to A's own time scale
    if np.any(np.abs(lam.imag) > 1e-9 * scale):
        raise ModelError(
            f"A has complex eigenvalues {np.round(lam, 6).tolist()}; the policy needs distinct real "
            "eigenvalues (paper, assumption 2): model oscillatory axes with real poles instead",
            "A",
        )
    lam = lam.real.copy()
    # An eigenvalue within rounding of 0 is 0 (a neutral mode must not pass for stable),
    # rounding measured on A balanced by a diagonal similarity (units do not matter).
    balanced = matrix_balance(A, permute=False, separate=False)[0]
    lam[np.abs(lam) <= 64 * np.finfo(float).eps * float(np.max(np.abs(balanced)))] = 0.0
    order = np.argsort(lam)
    lam, P = lam[order], P.real[:, order]
    gaps = np.diff(lam)
    if n > 1 and np.min(gaps) <= 1e-6 * scale:
        hint = ""
        if n == 2 and np.allclose(lam, 0):
            hint = (
                "; a double integrator has the repeated eigenvalue 0: add linear drag, "
                "A[1][1] = -k with k > 0 (1/s), e.g. A = [[0, 1], [0, -0.3]]"
            )
        raise ModelError(
            f"A has repeated eigenvalues {np.round(lam, 9).tolist()}; the policy needs distinct "
            f"real eigenvalues (paper, assumption 2){hint}",
            "A",
        )
    if np.linalg.cond(_equilibrated(P).real) > 1e10:  # a change of units alone costs no accuracy
        raise ModelError(
            f"A's eigenvalues {lam.tolist()} are too close together for a reliable eigen-basis "
            "(eigenvector matrix condition number > 1e10)",
            "A",
        )
    return lam, P
