"""Exact zero-order-hold dynamics of every axis of every drone, in one batch.

Each axis is kept in its eigen-coordinates ``xi = P^-1 x`` (``P^-1 B = 1``, see
:mod:`policies.model`), where it is diagonal: every mode obeys
``xi_i' = lam_i xi_i + w`` with the scalar input ``w = u + d``. Over a stretch of
length ``tau`` with constant ``w`` the exact solution is

    xi(tau) = e^{lam tau} xi(0) + psi(lam, tau) w,     psi(lam, tau) = (e^{lam tau} - 1) / lam,

which is the matrix-exponential ZOH discretisation of the axis, mode by mode.
Arrays have shape ``(N, n)`` for ``N`` axes (all axes of all drones, flattened).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

__all__ = ["psi", "AxisBatch"]


def psi(lam: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """``int_0^tau e^{lam s} ds = (e^{lam tau} - 1) / lam`` (``tau`` at ``lam = 0``), elementwise."""
    lam, tau = np.broadcast_arrays(np.asarray(lam, dtype=float), np.asarray(tau, dtype=float))
    out = np.array(tau, dtype=float, copy=True)
    nz = lam != 0
    out[nz] = np.expm1(lam[nz] * tau[nz]) / lam[nz]
    return out


@dataclass(eq=False)
class AxisBatch:
    """Eigen-basis data of ``N`` axes (shape ``(N, n)`` / ``(N, n, n)``) and a step ``dt``.

    Attributes
    ----------
    lam : ndarray (N, n)
        Eigenvalues (1/s).
    P, P_inv : ndarray (N, n, n)
        ``x = P xi``, ``xi = P_inv x``.
    dt : float
        Simulation step (s).
    """

    lam: np.ndarray
    P: np.ndarray
    P_inv: np.ndarray
    dt: float

    def __post_init__(self):
        self.E = np.exp(self.lam * self.dt)  # e^{lam dt}
        self.F = psi(self.lam, np.full_like(self.lam, self.dt))  # psi(lam, dt)

    def to_eigen(self, x: np.ndarray) -> np.ndarray:
        """``xi = P^-1 x``, (N, n) -> (N, n)."""
        every = np.arange(self.P.shape[0])
        return _apply(self.P_inv, every, np.ascontiguousarray(x, dtype=float), every)

    def to_state(self, xi: np.ndarray, rows=None) -> np.ndarray:
        """``x = P xi`` for all axes, or for the axes ``rows`` (``xi`` then holds theirs): (k, n) -> (k, n)."""
        rows = np.arange(self.P.shape[0]) if rows is None else np.asarray(rows, dtype=np.int64)
        return _apply(self.P, rows, np.ascontiguousarray(xi, dtype=float), np.arange(rows.size))

    def rows_state(self, xi: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """``x = P xi`` of the axes ``rows`` from ``xi`` of all axes: (N, n) -> (k, n)."""
        rows = np.asarray(rows, dtype=np.int64)
        return _apply(self.P, rows, np.ascontiguousarray(xi, dtype=float), rows)


@njit(cache=True)
def _apply(M, rows, v, v_rows):
    """``M[rows[k]] @ v[v_rows[k]]`` for every k: (k, n)."""
    n = v.shape[1]
    out = np.zeros((rows.size, n))
    for k in range(rows.size):
        r, q = rows[k], v_rows[k]
        for i in range(n):
            acc = 0.0
            for j in range(n):
                acc += M[r, i, j] * v[q, j]
            out[k, i] = acc
    return out
