"""Continuous feedback: the same min-max feedback with the link always on."""

from __future__ import annotations

import numpy as np

__all__ = ["Continuous"]


class Continuous:
    """Never switches the link off (``N`` axes)."""

    name = "continuous"

    def __init__(self, n_axes: int):
        self._zero = np.zeros(n_axes)
        self._none = np.zeros(n_axes, dtype=bool)

    def off_time(self) -> np.ndarray:
        return self._zero

    def turn_on(self, t: float, gauge: np.ndarray) -> np.ndarray:
        return self._none

    def turn_off(self, t: float) -> np.ndarray:
        return self._none
