"""The link-policy protocol: when an axis's feedback link is on, over arrays of axes.

Every policy uses the same feedback while the link is on (the min-max
time-optimal plan of :mod:`policies.time_optimal`, ``u = 0`` while off); they differ
only in when the link switches. The engine asks three questions each step, for
all ``N`` axes at once:

* :meth:`LinkPolicy.off_time` - once an on-phase has brought the axis to the
  origin, how long the link stays off (s): ``0`` keeps it on, ``inf`` leaves it
  off until :meth:`turn_on` says otherwise.
* :meth:`LinkPolicy.turn_on` - which off axes switch on now, besides those whose
  off-time ran out.
* :meth:`LinkPolicy.turn_off` - which on axes switch off now, wherever they are.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

__all__ = ["LinkPolicy"]


@runtime_checkable
class LinkPolicy(Protocol):
    """When the feedback link of each of ``N`` axes is on."""

    name: str

    def off_time(self) -> np.ndarray:
        """Off-phase length after arriving at the origin, s, shape (N,)."""

    def turn_on(self, t: float, gauge: np.ndarray) -> np.ndarray:
        """Axes to switch on at time ``t`` (s); ``gauge`` (N,) is each axis's
        onboard ``W``-gauge (``||x||/alpha`` for a ball). Bool (N,)."""

    def turn_off(self, t: float) -> np.ndarray:
        """Axes to switch off at time ``t`` (s), bool (N,)."""
