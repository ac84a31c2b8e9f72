"""The paper's policy: feedback on until the axis is at the origin, then off for ``t_off``."""

from __future__ import annotations

import numpy as np

__all__ = ["Intermittent"]


class Intermittent:
    """Off for the robust ``t_off`` of each axis's design after every arrival.

    Parameters
    ----------
    t_off : array_like (N,)
        Off-time per axis (s); ``inf`` where feedback is never needed again.
    """

    name = "intermittent"

    def __init__(self, t_off):
        self._t_off = np.asarray(t_off, dtype=float)
        self._none = np.zeros(self._t_off.shape, dtype=bool)

    def off_time(self) -> np.ndarray:
        return self._t_off

    def turn_on(self, t: float, gauge: np.ndarray) -> np.ndarray:
        return self._none

    def turn_off(self, t: float) -> np.ndarray:
        return self._none
