"""Event-triggered feedback: the drone asks for feedback when its state leaves ``threshold * W``."""

from __future__ import annotations

import numpy as np

__all__ = ["EventTriggered"]


class EventTriggered:
    """Link on when the onboard gauge reaches ``threshold`` (a fraction of ``W``).

    The drone knows its own state (onboard estimate); after the on-phase has
    brought the axis to the origin the link stays off until the next trigger.

    Parameters
    ----------
    threshold : float or array_like (N,)
        Trigger level of the ``W``-gauge, in (0, 1].
    n_axes : int
    """

    name = "event-triggered"

    def __init__(self, threshold, n_axes: int):
        self.threshold = np.broadcast_to(np.asarray(threshold, dtype=float), (n_axes,))
        self._inf = np.full(n_axes, np.inf)
        self._none = np.zeros(n_axes, dtype=bool)

    def off_time(self) -> np.ndarray:
        return self._inf

    def turn_on(self, t: float, gauge: np.ndarray) -> np.ndarray:
        return gauge >= self.threshold

    def turn_off(self, t: float) -> np.ndarray:
        return self._none
