"""Continuous feedback: the same min-max feedback with the link always on."""

from __future__ import annotations

import numpy as np

from .link import RulePolicy, rule_of

__all__ = ["Continuous"]


class Continuous(RulePolicy):
    """Never switches the link off (``N`` axes)."""

    name = "continuous"

    def __init__(self, n_axes: int):
        super().__init__(rule_of(np.zeros(n_axes)))
