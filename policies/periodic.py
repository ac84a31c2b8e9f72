"""Periodic feedback: the link on for ``on_time``, off for ``off_time``, whatever the state."""

from __future__ import annotations

import numpy as np

__all__ = ["Periodic"]


class Periodic:
    """Fixed on/off windows, repeating with period ``on_time + off_time``.

    Parameters
    ----------
    on_time, off_time : float
        Window lengths (s).
    phase : array_like (N,)
        Start of each axis's first on-window (s); staggering drones spreads the
        channel load.
    """

    name = "periodic"

    def __init__(self, on_time: float, off_time: float, phase):
        self.on_time = float(on_time)
        self.period = float(on_time) + float(off_time)
        self._phase = np.asarray(phase, dtype=float)
        self._zero = np.zeros(self._phase.shape)

    def _in_window(self, t: float) -> np.ndarray:
        return np.mod(t - self._phase, self.period) < self.on_time

    def off_time(self) -> np.ndarray:
        return self._zero  # stay on until the window closes

    def turn_on(self, t: float, gauge: np.ndarray) -> np.ndarray:
        return self._in_window(t)

    def turn_off(self, t: float) -> np.ndarray:
        return ~self._in_window(t)
