"""Event-triggered feedback: the drone asks for feedback when its state leaves ``threshold * W``."""

from __future__ import annotations

import numpy as np

from .link import RulePolicy, rule_of

__all__ = ["EventTriggered"]


class EventTriggered(RulePolicy):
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
        super().__init__(rule_of(np.full(n_axes, np.inf), threshold=threshold))
        self.threshold = self.rule().threshold
