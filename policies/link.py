"""The link-policy protocol: when an axis's feedback link is on, over arrays of axes.

Every policy uses the same feedback while the link is on (the min-max
time-optimal plan of :mod:`policies.time_optimal`, ``u = 0`` while off); they differ
only in when the link switches, and each says so as a :class:`LinkRule`, plain
arrays that the simulator's compiled tick reads:

* ``off_time`` - once an on-phase has brought the axis to the origin, how long
  the link stays off (s): ``0`` keeps it on, ``inf`` leaves it off until the
  policy switches it on for another reason;
* ``threshold`` - an onboard trigger: an off axis switches on when its
  ``W``-gauge reaches it (``inf``: no trigger);
* periodic windows - the link is on inside ``[phase + k period, phase + k period
  + on_time)`` and off outside, wherever the state is (``period = inf``: none).

The rule is evaluated by :func:`wants_on` and :func:`wants_off`, compiled, one
axis at a time; the policies' methods evaluate it over arrays with them.
"""

from __future__ import annotations

import math
from typing import NamedTuple, Protocol, runtime_checkable

import numpy as np
from numba import njit

from ._kernels import INNER

__all__ = ["LinkPolicy", "LinkRule", "RulePolicy", "in_window", "wants_on", "wants_off"]


class LinkRule(NamedTuple):
    """When the links of ``N`` axes switch (see the module docstring).

    Attributes
    ----------
    off_time : ndarray (N,)
        Off-phase length after arriving at the origin, s.
    threshold : ndarray (N,)
        Onboard trigger level of the ``W``-gauge (``inf``: none).
    window_phase : ndarray (N,)
        Start of each axis's first on-window, s.
    window_on : float
        Length of an on-window, s.
    window_period : float
        Period of the windows, s (``inf``: no windows).
    """

    off_time: np.ndarray
    threshold: np.ndarray
    window_phase: np.ndarray
    window_on: float
    window_period: float


@njit(cache=True, **INNER)
def in_window(t, phase, on_time, period):
    """Is ``t`` (s) inside an on-window ``[phase + k period, phase + k period + on_time)``?"""
    return (t - phase) % period < on_time


@njit(cache=True, **INNER)
def wants_on(t, gauge, threshold, phase, on_time, period):
    """Does the policy switch an off axis on at ``t`` (s), besides its off-time running
    out: its gauge reached the trigger, or a window is open?"""
    if threshold < math.inf and gauge >= threshold:
        return True
    return period < math.inf and in_window(t, phase, on_time, period)


@njit(cache=True, **INNER)
def wants_off(t, phase, on_time, period):
    """Does the policy switch an on axis off at ``t`` (s), wherever it is (a window closed)?"""
    return period < math.inf and not in_window(t, phase, on_time, period)


@njit(cache=True)
def _turn_on(t, gauge, threshold, phase, on_time, period, out):
    for i in range(out.size):
        out[i] = wants_on(t, gauge[i], threshold[i], phase[i], on_time, period)


@njit(cache=True)
def _turn_off(t, phase, on_time, period, out):
    for i in range(out.size):
        out[i] = wants_off(t, phase[i], on_time, period)


@runtime_checkable
class LinkPolicy(Protocol):
    """When the feedback link of each of ``N`` axes is on."""

    name: str

    def rule(self) -> LinkRule:
        """The policy as plain arrays (see :class:`LinkRule`)."""

    def off_time(self) -> np.ndarray:
        """Off-phase length after arriving at the origin, s, shape (N,)."""

    def turn_on(self, t: float, gauge: np.ndarray) -> np.ndarray:
        """Off axes to switch on at time ``t`` (s) besides those whose off-time ran out;
        ``gauge`` (N,) is each axis's onboard ``W``-gauge (``||x||/alpha`` for a ball). Bool (N,)."""

    def turn_off(self, t: float) -> np.ndarray:
        """Axes to switch off at time ``t`` (s), bool (N,)."""


class RulePolicy:
    """The :class:`LinkPolicy` methods of a policy given by its :class:`LinkRule`."""

    name = "rule"

    def __init__(self, rule: LinkRule):
        self._rule = rule

    def rule(self) -> LinkRule:
        return self._rule

    def off_time(self) -> np.ndarray:
        return self._rule.off_time

    def turn_on(self, t: float, gauge: np.ndarray) -> np.ndarray:
        r = self._rule
        out = np.empty(r.off_time.size, dtype=bool)
        _turn_on(float(t), np.asarray(gauge, dtype=float), r.threshold, r.window_phase, r.window_on,
                 r.window_period, out)
        return out

    def turn_off(self, t: float) -> np.ndarray:
        r = self._rule
        out = np.empty(r.off_time.size, dtype=bool)
        _turn_off(float(t), r.window_phase, r.window_on, r.window_period, out)
        return out


def rule_of(off_time, threshold=math.inf, window_phase=0.0, window_on=0.0,
            window_period=math.inf) -> LinkRule:
    """A :class:`LinkRule` with every per-axis value broadcast to ``off_time``'s shape."""
    off = np.asarray(off_time, dtype=float)
    return LinkRule(off, np.broadcast_to(np.asarray(threshold, dtype=float), off.shape).copy(),
                    np.broadcast_to(np.asarray(window_phase, dtype=float), off.shape).copy(),
                    float(window_on), float(window_period))
