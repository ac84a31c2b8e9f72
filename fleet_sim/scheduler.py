"""Feedback-slot schedulers: which drones get a sample at a tick of a shared channel.

One small protocol, :class:`Scheduler`, with one method. At every sample tick the
engine describes the demand (:class:`Requests`, arrays over the ``D`` drones) and
hands over ``fit``: ``fit(order)`` is how many drones of ``order``, taken from the
front, the channel can still carry in this tick. A scheduler puts the drones in
its order and returns the prefix that fits, so no drone is granted twice and a
grant never exceeds the channel's capacity.

* ``edf`` - earliest deadline first. A drone's deadline is the last tick at which
  a sample keeps the design's guarantee (its last good sample, or the moment its
  link switched on, plus ``1 + lost_frames`` sample periods). With *early
  wake-up*, when capacity is left after every waiting drone and the forecast says
  the channel will be short (the drones on now plus those whose off-phase ends
  within the look-ahead exceed what a tick carries), drones still in their
  off-phase are switched on early, those whose off-phase ends first first. That is
  always safe: during its off-phase an axis stays inside ``S*``, from where the
  min-max feedback brings it home within ``t_max``.
* ``tdma`` - a fixed slot per drone: ``slots`` drones per tick, drone ``d`` owns
  tick ``d // slots`` of every frame of ``ceil(D / slots)`` ticks; an unused slot
  stays empty. ``slots`` is sized so that a tick holds them with the commands their
  samples bring, but frames that answer no sample (link switching, the plan
  commands of drones waiting for their slot) go first and can crowd a slot out.
* ``round-robin`` - waiting drones in cyclic order, starting after the last one served.
* ``fifo`` - waiting drones in the order their requests became due.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Protocol, runtime_checkable

import numpy as np

__all__ = ["Requests", "Scheduler", "EDF", "TDMA", "RoundRobin", "FIFO", "make_scheduler"]

Fit = Callable[[np.ndarray], int]


@dataclass(frozen=True)
class Requests:
    """The demand at one tick, arrays over the ``D`` drones.

    Attributes
    ----------
    t : float
        Tick time, s.
    tick : int
        Tick index (``t = tick * Ts``).
    want : bool array
        Drones whose link is on: they ask for a sample.
    deadline : float array
        Last tick time (s) at which a sample keeps the guarantee (``inf`` where
        the drone does not ask).
    since : float array
        Tick time (s) at which the pending request became due.
    wake_at : float array
        For drones whose link is off: the end of their off-phase (s; ``inf`` when
        none is scheduled).
    """

    t: float
    tick: int
    want: np.ndarray
    deadline: np.ndarray
    since: np.ndarray
    wake_at: np.ndarray


@runtime_checkable
class Scheduler(Protocol):
    """Grants feedback samples on a shared channel."""

    name: str

    def grant(self, req: Requests, fit: Fit) -> np.ndarray:
        """Drones granted a sample at this tick, in transmission order (int array);
        a prefix of the scheduler's order that ``fit`` accepts."""


def _prefix(order: np.ndarray, fit: Fit) -> np.ndarray:
    order = np.asarray(order, dtype=np.int64)
    return order[: fit(order)] if order.size else order


class EDF:
    """Earliest deadline first, with optional early wake-up (see module docstring).

    Parameters
    ----------
    early_wake : bool
    lookahead : float
        Forecast horizon for early wake-up, s.
    """

    name = "edf"

    def __init__(self, early_wake: bool = True, lookahead: float = 0.0):
        self.early_wake = early_wake
        self.lookahead = lookahead

    def grant(self, req: Requests, fit: Fit) -> np.ndarray:
        waiting = np.flatnonzero(req.want)
        order = waiting[np.lexsort((waiting, req.deadline[waiting]))]
        granted = _prefix(order, fit)
        if not self.early_wake or granted.size < order.size:
            return granted
        soon = np.flatnonzero(~req.want & (req.wake_at <= req.t + self.lookahead))
        if not soon.size:
            return granted
        capacity = fit(np.arange(req.want.size))  # samples a tick carries, about
        if waiting.size + soon.size <= capacity:  # no shortage ahead: wake nobody early
            return granted
        early = soon[np.lexsort((soon, req.wake_at[soon]))]
        return _prefix(np.concatenate([order, early]), fit)


class TDMA:
    """A fixed slot per drone: ``slots`` drones per tick (see module docstring)."""

    name = "tdma"

    def __init__(self, drones: int, slots: int):
        self.slots = max(1, int(slots))
        self.frame = math.ceil(drones / self.slots)
        self.owner_tick = np.arange(drones) // self.slots

    def grant(self, req: Requests, fit: Fit) -> np.ndarray:
        mine = req.want & (self.owner_tick == req.tick % self.frame)
        return _prefix(np.flatnonzero(mine), fit)


class RoundRobin:
    """Waiting drones in cyclic order from the one after the last served."""

    name = "round-robin"

    def __init__(self, drones: int):
        self.drones = drones
        self.next = 0

    def grant(self, req: Requests, fit: Fit) -> np.ndarray:
        waiting = np.flatnonzero(req.want)
        order = waiting[np.argsort((waiting - self.next) % self.drones, kind="stable")]
        granted = _prefix(order, fit)
        if granted.size:
            self.next = (int(granted[-1]) + 1) % self.drones
        return granted


class FIFO:
    """Waiting drones in the order their requests became due (ties: drone index)."""

    name = "fifo"

    def grant(self, req: Requests, fit: Fit) -> np.ndarray:
        waiting = np.flatnonzero(req.want)
        return _prefix(waiting[np.lexsort((waiting, req.since[waiting]))], fit)


def make_scheduler(spec, drones: int, slots: int, lookahead: float) -> Scheduler:
    """The scheduler of a :class:`~fleet_sim.scenario.SchedulerSpec`.

    ``slots``: samples one tick carries (for ``tdma``); ``lookahead``: the default
    forecast horizon of ``edf`` (s).
    """
    if spec.kind == "edf":
        return EDF(spec.early_wake, lookahead if spec.lookahead is None else spec.lookahead)
    if spec.kind == "tdma":
        return TDMA(drones, slots)
    if spec.kind == "round-robin":
        return RoundRobin(drones)
    if spec.kind == "fifo":
        return FIFO()
    raise ValueError(f"unknown scheduler {spec.kind!r}")
