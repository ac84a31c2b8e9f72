"""Periodic feedback: the link on for ``on_time``, off for ``off_time``, whatever the state."""

from __future__ import annotations

import numpy as np

from .link import RulePolicy, rule_of

__all__ = ["Periodic"]


class Periodic(RulePolicy):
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
        phase = np.asarray(phase, dtype=float)
        # stay on until the window closes
        super().__init__(rule_of(np.zeros(phase.shape), window_phase=phase, window_on=self.on_time,
                                 window_period=self.period))
