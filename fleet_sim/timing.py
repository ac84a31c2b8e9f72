"""The sampling contract: one resolution of a scenario's clock, read by everyone.

The simulation advances in steps of ``dt``; feedback samples come on one
fleet-wide grid of ticks, every ``tick_steps`` steps, so the sample period is
``Ts = tick_steps * dt`` exactly. A command answering a sample acts at the same
tick (``delay_ticks = 0``: no latency, unconstrained channel) or at the next one
(``delay_ticks = 1``: a latency, or a bitrate whose airtime the round trip needs).
The offline design's margins (:class:`~policies.sets.Sampling`), the engine's
loop, the channel's airtime per tick and the command line all read these values
from :class:`Timing`; none of them derives them again.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from policies.sets import Sampling

from .errors import InputError

__all__ = ["Timing", "resolve_timing", "tick_steps"]

WHOLE_STEPS_RTOL = 1e-9
"""Relative tolerance within which ``1 / (sample_rate dt)`` counts as a whole number."""
MAX_TICK_STEPS = float(2 ** 53)
"""Most steps in one sample period (step counts stay exact in floating point)."""


@dataclass(frozen=True)
class Timing:
    """A scenario's resolved clock.

    Attributes
    ----------
    dt : float
        Simulation step (s).
    tick_steps : int
        Steps per sample tick (>= 1).
    delay_ticks : int
        Ticks from a sample to the command answering it taking effect (0 or 1).
    sampling : Sampling
        The implementation seen by the offline design: period ``Ts``, one-way
        latency ``Ts / 2`` when ``delay_ticks = 1`` (a command acts one full
        period after its sample), lost frames and arrival tolerance.
    """

    dt: float
    tick_steps: int
    delay_ticks: int
    sampling: Sampling

    @property
    def Ts(self) -> float:
        """Sample period (s): ``tick_steps * dt``."""
        return self.tick_steps * self.dt

    @property
    def sample_rate(self) -> float:
        """Samples per second on the tick grid (Hz): ``1 / Ts``."""
        return 1.0 / self.Ts


def tick_steps(sample_rate: float, dt: float, *, file: str | None = None) -> int:
    """Steps of ``dt`` (s) in one sample period ``1 / sample_rate`` (Hz).

    Raises
    ------
    InputError
        On ``channel.sample_rate`` when the period is shorter than ``dt`` or not a
        whole number of steps (relative tolerance :data:`WHOLE_STEPS_RTOL`); the
        message names the nearest valid rates.
    """
    steps = (1.0 / sample_rate) / dt
    if not steps <= MAX_TICK_STEPS:
        raise InputError(f"sample period 1/{sample_rate:g} s is {steps:.3g} steps of dt = {dt:g} s, more than "
                         f"{MAX_TICK_STEPS:.3g}", file=file, key="channel.sample_rate")
    if steps < 1.0 - WHOLE_STEPS_RTOL:
        raise InputError(f"sample period 1/{sample_rate:g} s is shorter than dt = {dt:g} s",
                         file=file, key="channel.sample_rate")
    whole = max(1, round(steps))
    if abs(steps - whole) > WHOLE_STEPS_RTOL * steps:
        near = sorted({max(1, math.floor(steps)), math.ceil(steps)}, reverse=True)
        rates = ", ".join(f"{1.0 / (k * dt):.4g} Hz ({k} step{'s' if k > 1 else ''})" for k in near)
        raise InputError(f"1/sample_rate = {1e3 / sample_rate:.4g} ms is not a whole number of "
                         f"dt = {1e3 * dt:.4g} ms steps; nearest valid rates: {rates}",
                         file=file, key="channel.sample_rate")
    return whole


def resolve_timing(sample_rate: float, dt: float, *, latency: float, constrained: bool, lost_frames: int,
                   arrival_tolerance: float, deferred: bool = False, file: str | None = None) -> Timing:
    """The :class:`Timing` of a channel and policy.

    Parameters
    ----------
    sample_rate : float
        Feedback samples per second while a link is on (Hz).
    dt : float
        Simulation step (s).
    latency : float
        One-way latency of a frame (s).
    constrained : bool
        The channel has a bitrate (airtime per tick).
    lost_frames : int
        Consecutive lost samples the margins allow for.
    arrival_tolerance : float
        Extra arrival-ball radius (state units).
    deferred : bool
        A plan's switch and arrival take effect at the next sample tick (``[channel]
        commands = "at-samples"``): the design adds their deviation.
    """
    steps = tick_steps(sample_rate, dt, file=file)
    delay = 1 if latency > 0 or constrained else 0
    period = steps * dt
    sampling = Sampling(period=period, latency=0.5 * period if delay else 0.0,
                        arrival_tolerance=arrival_tolerance, lost_frames=lost_frames, deferred=deferred)
    return Timing(dt, steps, delay, sampling)
