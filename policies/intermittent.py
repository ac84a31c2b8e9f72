"""The paper's policy: feedback on until the axis is at the origin, then off for ``t_off``."""

from __future__ import annotations

from .link import RulePolicy, rule_of

__all__ = ["Intermittent"]


class Intermittent(RulePolicy):
    """Off for the robust ``t_off`` of each axis's design after every arrival.

    Parameters
    ----------
    t_off : array_like (N,)
        Off-time per axis (s); ``inf`` where feedback is never needed again.
    """

    name = "intermittent"

    def __init__(self, t_off):
        super().__init__(rule_of(t_off))
