"""Wind velocity generators: one protocol, vectorised over the fleet.

Every model returns the wind velocity at every drone as an array of shape
``(drones, 3)`` in m/s, NED frame (north, east, down). The engine owns the clock
and asks either for one step, :meth:`WindModel.sample` at ``t = k*dt``, or for a
block of steps, :meth:`WindModel.sample_block` at ``t = k*dt`` for the steps
``k, k+1, ..., k+steps-1`` (shape ``(steps, drones, 3)``), typically one block per
feedback sample period. The random models hold their state between calls and draw
from the ``numpy.random.Generator`` they were given (never from the global random
state).

Blocks and single steps are interchangeable: ``sample_block(k*dt, n)[j]`` is
bitwise equal to ``sample((k+j)*dt)``, and any mix of blocks and single samples
over the same steps gives identical numbers, because the random numbers are drawn
in the same order (one step after the other) and every step is computed by the
same element-wise arithmetic whatever the block size.

Build a model from the scenario's ``[wind]`` table with :func:`make_wind`; read its
validated parameters back from ``model.config`` (a frozen dataclass). The model
``worst-case`` depends on the control policy and is dispatched by the caller before
:func:`make_wind` is reached.

An axis with linear drag ``k/m`` (1/s) feels the disturbance ``d = drag * w``
(m/s^2) from the wind component ``w`` (m/s) along it. The theory's guarantee needs
``|d| <= dmax``; every config states, from the model's own statistics, how often
its wind breaks that (:class:`WindStatistics`: ``share_beyond``), and
:func:`covering_dmax` gives the ``dmax`` that covers the wind to a chosen level.
The key ``beyond_dmax`` (every model that makes wind) says what the simulation
does where ``|d| > dmax``: ``"apply"`` (default) lets the real disturbance act, so
the guarantee no longer covers those steps; ``"clip"`` bounds it to ``±dmax``, a
check of the theory rather than of this wind (:func:`beyond_dmax`).

Models (``model = ...``) and their keys:

``none``
    Zero wind. No other keys (not even ``beyond_dmax``: there is nothing to clip).
``constant``
    ``velocity`` [vn, ve, vd] (m/s, default [0, 0, 0]).
``uniform``
    ``bound`` (m/s, scalar or 3-list, default 1.0), ``mean`` (3-list m/s, default 0),
    ``hold`` (s, default 0.1, must be >= dt).
``dryden``
    ``mean`` (3-list m/s, default 0), ``altitude`` (m, default 10),
    ``intensity`` ("light" | "moderate" | "severe") or ``w20`` (m/s), not both
    (default "light"), ``advection_speed`` (m/s, default 1.0).
``gust``
    ``amplitude`` (3-list m/s, required), ``length`` (m, default 30), ``speed``
    (m/s, default 5), ``start`` (s, default 0), ``period`` (s, default none: one
    gust), ``hold`` (s, default 0, only with ``period``), ``mean`` (3-list m/s,
    default 0), ``stagger`` (s, default 0).

Every model but ``none`` also takes ``beyond_dmax`` ("apply" | "clip", default
"apply").
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar, Protocol, runtime_checkable

import numpy as np
import scipy.linalg
from numba import njit, prange

from fleet_sim.streams import ZIG_F, ZIG_K, ZIG_W, DroneStreams, next_normal
from fleet_sim.tables import Table
from policies._kernels import INNER, serial_and_parallel

__all__ = [
    "WIND_MODELS",
    "BEYOND_DMAX",
    "COVER_LEVEL",
    "WindModel",
    "WindStatistics",
    "WindConfig",
    "NoWindConfig",
    "ConstantWindConfig",
    "UniformWindConfig",
    "DrydenConfig",
    "GustConfig",
    "NoWind",
    "ConstantWind",
    "UniformWind",
    "DrydenWind",
    "GustWind",
    "wind_config",
    "make_wind",
    "beyond_dmax",
    "covering_dmax",
    "axis_disturbance",
]

FT = 0.3048
"""One foot in metres."""
KT = 1852.0 / 3600.0
"""One knot in m/s."""

W20_KT = {"light": 15.0, "moderate": 30.0, "severe": 45.0}
"""Wind speed at 20 ft (kt) for each MIL-F-8785C turbulence intensity."""

H_MIN_FT = 10.0
H_MAX_FT = 1000.0
"""Altitude range (ft) of the MIL-F-8785C low-altitude model; altitudes are clamped to it."""

SCENARIO_ONLY_MODELS = ("worst-case",)
"""Wind models valid in a scenario but dispatched by the caller, not by make_wind."""

BEYOND_DMAX = ("apply", "clip")
"""Values of the ``[wind]`` key ``beyond_dmax``: where ``|d| > dmax``, let the wind's
disturbance act in full ("apply", the default) or bound it to ``±dmax`` ("clip")."""

COVER_LEVEL = 0.995
"""Default level of :func:`covering_dmax`: the ``dmax`` that ``|d|`` stays within
99.5 % of the time."""

NED_COMPONENTS = ("north", "east", "down")
"""Names of the NED wind components, in the order of a wind vector's columns."""


@runtime_checkable
class WindModel(Protocol):
    """What the engine needs from a wind model."""

    def sample(self, t: float) -> np.ndarray:
        """Wind velocity at time t (s) at every drone, m/s, NED frame, shape (drones, 3).

        The engine owns the clock and calls this at t = k*dt, k = 0, 1, 2, ... in
        order. Calling again at the same step returns the same value; for the
        stateful (random) models an earlier step raises ValueError.
        """
        ...

    def sample_block(self, t: float, steps: int) -> np.ndarray:
        """Wind at t, t + dt, ..., t + (steps-1)*dt (s): m/s, NED, shape (steps, drones, 3).

        The block covers the steps k, k+1, ..., k+steps-1 with k = round(t/dt), i.e.
        row j is the wind at (k+j)*dt and is bitwise equal to ``sample((k+j)*dt)``
        from the same state. ``steps`` is an integer >= 1. The first step k may be
        the current step (the last one returned, repeated) or any later one (steps
        in between are advanced through). Afterwards the model stands at the step
        k+steps-1: the next call continues from there, normally with the next block
        at t + steps*dt. An earlier step raises ValueError (stateful models).
        The returned array is fresh: the caller may write to it.
        """
        ...


@runtime_checkable
class WindStatistics(Protocol):
    """What every wind config states about its wind: how often it exceeds a bound."""

    share_basis: ClassVar[str]
    """How :meth:`share_beyond` is obtained, in a few words for people."""

    def share_beyond(self, component: int, gain: float, dmax: float) -> float:
        """Long-run share of time with ``|d| > dmax``, ``d = gain * w``.

        ``w`` is the wind component ``component`` (0 north, 1 east, 2 down; m/s) at
        one drone, ``gain`` the axis's drag (1/s) and ``dmax`` the bound on ``|d|``
        (m/s^2, >= 0). For the stationary random models it is the probability that
        ``|d| > dmax`` at any given instant; for the deterministic ones the share of
        time over a long run (one gust period for repeated gusts, the final value
        for one gust). A number in [0, 1].
        """
        ...


# --------------------------------------------------------------------------------------
# Validation of the [wind] table

NED = "[north, east, down]"
"""Component labels of a NED vector in messages."""


def _wind_table(table: Mapping[str, Any]) -> Table:
    """The ``[wind]`` table as a :class:`Table` (errors keyed ``wind.<key>``), its
    ``model`` key read (checked by :func:`wind_config`)."""
    t = Table(table, "wind")
    t.raw("model", None)
    t.choice("beyond_dmax", BEYOND_DMAX, "apply")  # read back with beyond_dmax()
    return t


def _finish(t: Table, model: str) -> None:
    """Refuse the keys that wind model ``model`` does not take."""
    t.finish(f"for wind model '{model}'")


# --------------------------------------------------------------------------------------
# Configurations (frozen; validated from the [wind] table by ``from_table``)


@dataclass(frozen=True)
class NoWindConfig:
    """Zero wind. Keys: ``model`` only."""

    name: ClassVar[str] = "none"
    share_basis: ClassVar[str] = "no wind"

    @classmethod
    def from_table(cls, table: Mapping[str, Any], *, dt: float) -> "NoWindConfig":
        t = _wind_table(table)
        if "beyond_dmax" in t:  # it would have no effect: refuse, never ignore
            raise t.error("beyond_dmax", "has no effect with wind model 'none' (no wind, d = 0): "
                                         "remove it")
        _finish(t, cls.name)
        return cls()

    def share_beyond(self, component: int, gain: float, dmax: float) -> float:
        """No wind: ``d = 0`` is never beyond ``dmax`` (see :class:`WindStatistics`)."""
        return 0.0


@dataclass(frozen=True)
class ConstantWindConfig:
    """Constant wind, the same at every drone.

    Attributes
    ----------
    velocity : tuple of 3 float
        Wind velocity [vn, ve, vd], m/s, NED. Key ``velocity``, default [0, 0, 0].
    """

    velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)

    name: ClassVar[str] = "constant"
    share_basis: ClassVar[str] = "constant: 0 or 1"

    @classmethod
    def from_table(cls, table: Mapping[str, Any], *, dt: float) -> "ConstantWindConfig":
        t = _wind_table(table)
        config = cls(velocity=t.vector("velocity", 3, cls.velocity, unit="m/s", labels=NED))
        _finish(t, cls.name)
        return config

    def share_beyond(self, component: int, gain: float, dmax: float) -> float:
        """1 if the constant ``|gain * velocity[component]| > dmax``, else 0 (see
        :class:`WindStatistics`)."""
        return float(abs(gain * self.velocity[component]) > dmax)


@dataclass(frozen=True)
class UniformWindConfig:
    """Bounded random wind, piecewise constant in time, independent per drone.

    Each component is ``mean + U(-bound, +bound)``, redrawn at every multiple of
    ``hold`` seconds.

    Attributes
    ----------
    bound : tuple of 3 float
        Half-width of the uniform distribution per NED component, m/s. Key ``bound``
        (a scalar for all three components, or a 3-list), default 1.0.
    mean : tuple of 3 float
        Mean wind [vn, ve, vd], m/s. Key ``mean``, default [0, 0, 0].
    hold : float
        Time each draw is held, s; values change at t = j*hold. Key ``hold``,
        default 0.1; must be >= dt.
    """

    bound: tuple[float, float, float] = (1.0, 1.0, 1.0)
    mean: tuple[float, float, float] = (0.0, 0.0, 0.0)
    hold: float = 0.1

    name: ClassVar[str] = "uniform"
    share_basis: ClassVar[str] = "exact, from the uniform bounds and mean"

    @classmethod
    def from_table(cls, table: Mapping[str, Any], *, dt: float) -> "UniformWindConfig":
        t = _wind_table(table)
        hold = t.number("hold", cls.hold, unit="s", positive=True)
        if hold < dt * (1 - 1e-12):
            raise t.error("hold", f"must be >= the simulation step dt = {dt} s, got {hold} s")
        config = cls(bound=t.vector("bound", 3, cls.bound, unit="m/s", labels=NED, minimum=0.0,
                                    scalar=True),
                     mean=t.vector("mean", 3, cls.mean, unit="m/s", labels=NED), hold=hold)
        _finish(t, cls.name)
        return config

    def share_beyond(self, component: int, gain: float, dmax: float) -> float:
        """Exact: ``d = gain (mean + U)``, ``U`` uniform on ``[-bound, bound]``, is uniform
        between ``gain (mean - bound)`` and ``gain (mean + bound)``; the share is the
        part of that interval outside ``[-dmax, dmax]`` (every hold interval draws
        anew, independently of its length). See :class:`WindStatistics`."""
        m, b = self.mean[component], self.bound[component]
        lo, hi = sorted((gain * (m - b), gain * (m + b)))
        if hi <= lo:  # no spread: a constant
            return float(abs(gain * m) > dmax)
        outside = max(0.0, hi - max(lo, dmax)) + max(0.0, min(hi, -dmax) - lo)
        return min(outside / (hi - lo), 1.0)


@dataclass(frozen=True)
class DrydenConfig:
    """MIL-F-8785C low-altitude Dryden turbulence on top of a mean wind.

    Attributes
    ----------
    mean : tuple of 3 float
        Mean wind [vn, ve, vd], m/s, NED. Key ``mean``, default [0, 0, 0].
    altitude : float
        Altitude above ground, m. Key ``altitude``, default 10. The formulas use
        feet, clamped to the low-altitude model's range 10-1000 ft (3.05-304.8 m).
    intensity : str or None
        "light" | "moderate" | "severe" (W20 = 15 / 30 / 45 kt). Key ``intensity``;
        None when ``w20`` was given. Default "light" when neither is given.
    w20 : float
        Wind speed at 20 ft, m/s (resolved from ``intensity`` when not given).
        Key ``w20``; give ``intensity`` or ``w20``, not both.
    advection_speed : float
        Floor on the frozen-turbulence speed V = max(|mean|, advection_speed), m/s.
        Key ``advection_speed``, default 1.0 (a hovering drone in still air).
    """

    mean: tuple[float, float, float] = (0.0, 0.0, 0.0)
    altitude: float = 10.0
    intensity: str | None = "light"
    w20: float = W20_KT["light"] * KT
    advection_speed: float = 1.0

    name: ClassVar[str] = "dryden"
    share_basis: ClassVar[str] = "Gaussian, from the Dryden sigmas and mean, at any instant"

    @classmethod
    def from_table(cls, table: Mapping[str, Any], *, dt: float) -> "DrydenConfig":
        t = _wind_table(table)
        if "intensity" in t and "w20" in t:
            raise t.error("w20", "give either 'intensity' (light | moderate | severe) or "
                                 "'w20' (m/s), not both")
        intensity: str | None = t.choice("intensity", tuple(W20_KT), "light")
        w20 = t.number("w20", None, unit="m/s", minimum=0.0)
        if w20 is None:
            w20 = W20_KT[intensity] * KT
        else:
            intensity = None
        config = cls(
            mean=t.vector("mean", 3, cls.mean, unit="m/s", labels=NED),
            altitude=t.number("altitude", cls.altitude, unit="m", minimum=0.0),
            intensity=intensity,
            w20=w20,
            advection_speed=t.number("advection_speed", cls.advection_speed, unit="m/s",
                                     positive=True),
        )
        _finish(t, cls.name)
        return config

    def component_sigma(self, component: int) -> float:
        """Standard deviation (m/s) of the NED wind component ``component`` (0 north,
        1 east, 2 down): the turbulence u, v, w (independent, RMS ``sigma_u``,
        ``sigma_v``, ``sigma_w``) rotated into NED through the wind axes of
        :class:`DrydenWind`, ``sqrt(sum_j axes[c, j]^2 sigma_j^2)``."""
        sigma, _, _ = _low_altitude_scales(self.altitude, self.w20)
        row = _wind_axes(np.asarray(self.mean, dtype=float))[component]
        return float(np.sqrt(np.sum((row * sigma) ** 2)))

    def share_beyond(self, component: int, gain: float, dmax: float) -> float:
        """The NED component of the wind is Gaussian, mean ``mean[component]`` and standard
        deviation :meth:`component_sigma` (the filters are linear, driven by Gaussian
        noise and started stationary), so ``d = gain * w`` is ``N(gain m, (gain s)^2)``
        and the share is ``P(|d| > dmax)`` at any instant. See :class:`WindStatistics`."""
        return _normal_beyond(gain * self.mean[component], abs(gain) * self.component_sigma(component), dmax)


@dataclass(frozen=True)
class GustConfig:
    """1-cosine discrete gusts on top of a mean wind.

    For a hovering drone the distance travelled through the gust is
    x = speed * (t - t0_i), with t0_i = start + i * stagger for drone i, and the gust
    velocity per NED component is ``(amplitude/2) (1 - cos(pi x / length))`` for
    0 <= x <= length. Without ``period`` (one gust) it then stays at ``amplitude``.
    With ``period`` the gust repeats every ``period`` seconds: ramp up over
    length/speed s, stay at ``amplitude`` for ``hold`` s, ramp down as the mirror
    image of the ramp up over length/speed s, then zero until the next gust.

    Attributes
    ----------
    amplitude : tuple of 3 float
        Gust amplitude V_m per NED component, m/s. Key ``amplitude``, required.
    length : float
        Gust gradient distance d_m, m. Key ``length``, default 30.
    speed : float
        Advection speed U through the gust, m/s. Key ``speed``, default 5.
    start : float
        Start time t0 of drone 0's first gust, s. Key ``start``, default 0.
    period : float or None
        Repeat period, s; None for one gust that stays at full amplitude. Key
        ``period``; must be >= 2*length/speed + hold.
    hold : float
        Time at full amplitude within a repeated gust, s. Key ``hold``, default 0;
        only with ``period``.
    mean : tuple of 3 float
        Mean wind [vn, ve, vd], m/s. Key ``mean``, default [0, 0, 0].
    stagger : float
        Delay between successive drones' gusts, s. Key ``stagger``, default 0.
    """

    amplitude: tuple[float, float, float]
    length: float = 30.0
    speed: float = 5.0
    start: float = 0.0
    period: float | None = None
    hold: float = 0.0
    mean: tuple[float, float, float] = (0.0, 0.0, 0.0)
    stagger: float = 0.0

    name: ClassVar[str] = "gust"
    share_basis: ClassVar[str] = "deterministic: the share of a gust period, or the level one gust stays at"

    @property
    def rise_time(self) -> float:
        """Time to ramp from zero to full amplitude, length/speed, s."""
        return self.length / self.speed

    @classmethod
    def from_table(cls, table: Mapping[str, Any], *, dt: float) -> "GustConfig":
        t = _wind_table(table)
        length = t.number("length", cls.length, unit="m", positive=True)
        speed = t.number("speed", cls.speed, unit="m/s", positive=True)
        hold = t.number("hold", cls.hold, unit="s", minimum=0.0)
        period = t.number("period", None, unit="s", positive=True)
        if period is not None:
            duration = 2 * length / speed + hold
            if period < duration:
                raise t.error("period", f"must be >= the gust duration 2*length/speed + hold = "
                                        f"{duration:g} s, got {period:g} s")
        elif "hold" in t:
            raise t.error("hold", "only used with 'period' (repeated gusts); a single gust "
                                  "stays at full amplitude")
        config = cls(
            amplitude=t.vector("amplitude", 3, unit="m/s", labels=NED),
            length=length,
            speed=speed,
            start=t.number("start", cls.start, unit="s", minimum=0.0),
            period=period,
            hold=hold,
            mean=t.vector("mean", 3, cls.mean, unit="m/s", labels=NED),
            stagger=t.number("stagger", cls.stagger, unit="s", minimum=0.0),
        )
        _finish(t, cls.name)
        return config

    def share_beyond(self, component: int, gain: float, dmax: float) -> float:
        """Deterministic, ``d = gain (mean + amplitude g(t))`` with the gust level ``g`` in
        [0, 1]. One gust: 1 or 0, from the level it stays at (``g = 1``). Repeated
        gusts: the share of a period with ``|d| > dmax``, exactly: each 1-cosine ramp
        (``length/speed`` s) spends ``(length/speed) arccos(1 - 2 g)/pi`` s below the
        level ``g``, the gust holds ``g = 1`` for ``hold`` s and ``g = 0`` for the rest
        of the period. See :class:`WindStatistics`."""
        m, a = gain * self.mean[component], gain * self.amplitude[component]
        if self.period is None:
            return float(abs(m + a) > dmax)
        # levels g in [0, 1] with |m + a g| <= dmax: one interval [g_lo, g_hi] (or none)
        if a == 0.0:
            g_lo, g_hi = (0.0, 1.0) if abs(m) <= dmax else (1.0, 0.0)
        else:
            g_lo, g_hi = sorted(((-dmax - m) / a, (dmax - m) / a))
            g_lo, g_hi = max(g_lo, 0.0), min(g_hi, 1.0)
        if g_lo > g_hi:
            return 1.0
        rise = self.rise_time
        inside = 2.0 * rise * (_ramp_below(g_hi) - _ramp_below(g_lo))
        inside += self.hold if g_hi >= 1.0 else 0.0
        inside += (self.period - 2.0 * rise - self.hold) if g_lo <= 0.0 else 0.0
        return min(max(1.0 - inside / self.period, 0.0), 1.0)


WindConfig = NoWindConfig | ConstantWindConfig | UniformWindConfig | DrydenConfig | GustConfig

_CONFIGS: dict[str, type] = {c.name: c for c in (NoWindConfig, ConstantWindConfig,
                                                  UniformWindConfig, DrydenConfig, GustConfig)}

WIND_MODELS: tuple[str, ...] = tuple(_CONFIGS)
"""Names of the wind models :func:`make_wind` builds."""


# --------------------------------------------------------------------------------------
# Models


def _check_run(drones: int, dt: float) -> None:
    if isinstance(drones, bool) or not isinstance(drones, (int, np.integer)) or drones < 1:
        raise ValueError(f"drones must be an integer >= 1, got {drones!r}")
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a finite number > 0 (s), got {dt!r}")


def _check_steps(steps: int) -> int:
    if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 1:
        raise ValueError(f"steps must be an integer >= 1, got {steps!r}")
    return int(steps)


def _block_times(t: float, steps: int, dt: float) -> np.ndarray:
    """Times (k+j)*dt (s), j = 0..steps-1, k = round(t/dt): shape (steps,).

    Computed as the engine computes a step's time, so that row j of a block is
    bitwise the same as a single sample at t = (k+j)*dt.
    """
    return (round(t / dt) + np.arange(_check_steps(steps))) * dt


_CHUNK = 1 << 16
"""Largest number of random numbers the random models draw and process at once: long
blocks and gaps are cut into pieces of at most this many (drones x steps x columns),
which bounds the memory; the results do not depend on it."""


class NoWind:
    """Zero wind at every drone (m/s, shape (drones, 3))."""

    def __init__(self, config: NoWindConfig, *, drones: int, dt: float,
                 rng: np.random.Generator | None = None):
        _check_run(drones, dt)
        self.config = config
        self.drones = drones

    def sample(self, t: float) -> np.ndarray:
        """Zero wind, m/s, NED, shape (drones, 3)."""
        return np.zeros((self.drones, 3))

    def sample_block(self, t: float, steps: int) -> np.ndarray:
        """Zero wind for ``steps`` steps, m/s, NED, shape (steps, drones, 3)."""
        return np.zeros((_check_steps(steps), self.drones, 3))


class ConstantWind:
    """The configured constant velocity at every drone (m/s, NED, shape (drones, 3))."""

    def __init__(self, config: ConstantWindConfig, *, drones: int, dt: float,
                 rng: np.random.Generator | None = None):
        _check_run(drones, dt)
        self.config = config
        self.drones = drones
        self._velocity = np.asarray(config.velocity, dtype=float)

    def sample(self, t: float) -> np.ndarray:
        """Wind velocity, m/s, NED, shape (drones, 3) (a fresh array each call)."""
        return np.tile(self._velocity, (self.drones, 1))

    def sample_block(self, t: float, steps: int) -> np.ndarray:
        """Wind velocity for ``steps`` steps, m/s, NED, shape (steps, drones, 3) (fresh)."""
        return np.tile(self._velocity, (_check_steps(steps), self.drones, 1))


class UniformWind:
    """Bounded random wind, independent per drone, held for ``config.hold`` seconds.

    The value on ``[j*hold, (j+1)*hold)`` is ``mean + U(-bound, bound)`` per component,
    drawn from ``rng`` in order of j (every interval is drawn, sampled or not, one
    ``(drones, 3)`` draw after the other), so the value at a time does not depend on
    which earlier times were sampled, nor on how they were grouped into blocks.
    Times must not decrease.
    """

    def __init__(self, config: UniformWindConfig, *, drones: int, dt: float,
                 rng: np.random.Generator):
        _check_run(drones, dt)
        self.config = config
        self.drones = drones
        self.dt = dt
        self._rng = rng
        self._mean = np.asarray(config.mean, dtype=float)
        self._bound = np.asarray(config.bound, dtype=float)
        self._j = 0
        self._value = self._draw(1)[0]

    def _draw(self, n: int) -> np.ndarray:
        """The values of the next n hold intervals, m/s, shape (n, drones, 3)."""
        return self._mean + self._rng.uniform(-self._bound, self._bound,
                                              size=(n, self.drones, 3))

    def _interval(self, t: float | np.ndarray) -> np.ndarray:
        """Index j of the hold interval containing each time t (s), as int64."""
        return np.floor(t / self.config.hold + 1e-9).astype(np.int64)  # tolerate k*dt rounding

    def _at(self, t: np.ndarray) -> np.ndarray:
        """Wind at the non-decreasing times t (s), shape (n,): m/s, shape (n, drones, 3)."""
        j = self._interval(t)
        first, last = int(j[0]), int(j[-1])
        if first < self._j:
            raise ValueError(f"sample times must not decrease: t = {t[0]} s is before the "
                             f"current hold interval starting at {self._j * self.config.hold} s")
        if first == self._j:
            values = self._value[None]
            if last > first:
                values = np.concatenate([values, self._draw(last - first)])
        else:
            skipped = first - self._j - 1  # intervals nobody samples: drawn all the same
            per_chunk = max(1, _CHUNK // (3 * self.drones))
            while skipped > 0:
                self._draw(min(skipped, per_chunk))
                skipped -= per_chunk
            values = self._draw(last - first + 1)
        self._j, self._value = last, values[-1].copy()
        return values[j - first]

    def sample(self, t: float) -> np.ndarray:
        """Wind velocity at time t (s), m/s, NED, shape (drones, 3)."""
        if self._interval(t) == self._j:  # still the current interval: no new draw
            return self._value.copy()
        return self._at(np.array([t], dtype=float))[0]

    def sample_block(self, t: float, steps: int) -> np.ndarray:
        """Wind at the steps k..k+steps-1, k = round(t/dt): m/s, NED, shape (steps, drones, 3).

        See :meth:`WindModel.sample_block`; the model is left in the hold interval of
        the block's last step.
        """
        return self._at(_block_times(t, steps, self.dt))


def _low_altitude_scales(altitude_m: float, w20: float) -> tuple[np.ndarray, np.ndarray, float]:
    """MIL-F-8785C low-altitude length scales (m) and sigmas (m/s) for u, v, w.

    Returns (sigma (3,), length_scale (3,), h_ft) with h in feet clamped to 10-1000 ft.
    """
    h = min(max(altitude_m / FT, H_MIN_FT), H_MAX_FT)
    base = 0.177 + 0.000823 * h
    L_uv = h / base**1.2 * FT
    L_w = h * FT
    sigma_w = 0.1 * w20
    sigma_uv = sigma_w / base**0.4
    return np.array([sigma_uv, sigma_uv, sigma_w]), np.array([L_uv, L_uv, L_w]), h


def _wind_axes(mean: np.ndarray) -> np.ndarray:
    """Columns: unit vectors of u (along the horizontal mean wind; north if it is
    zero), v (cross-wind, to the right) and w (down), in NED. Shape (3, 3)."""
    speed_h = math.hypot(mean[0], mean[1])
    c, s = (mean[0] / speed_h, mean[1] / speed_h) if speed_h > 0 else (1.0, 0.0)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _dryden_second_order(sigma: float, L: float, V: float) -> tuple[np.ndarray, ...]:
    """Continuous state space (A, B, C) of H(s) = sigma sqrt(L/(pi V)) (1 + sqrt3 T s)/(1 + T s)^2,
    T = L/V, in controllable canonical form. Driven by white noise of intensity pi
    (E[eta(t) eta(s)] = pi delta(t - s)) the output variance is sigma**2."""
    T = L / V
    K = sigma * math.sqrt(L / (math.pi * V))
    A = np.array([[0.0, 1.0], [-1.0 / T**2, -2.0 / T]])
    B = np.array([[0.0], [1.0]])
    C = np.array([K / T**2, K * math.sqrt(3.0) / T])
    return A, B, C


def _discretise(A: np.ndarray, BQB: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact discretisation of x' = A x + noise (intensity matrix BQB) over dt.

    Returns (A_d, G_d, P): A_d = expm(A dt), G_d a factor with G_d G_d^T = Q_d (the
    discrete noise covariance), and the stationary covariance P (A P + P A^T + BQB = 0).
    Q_d comes from Van Loan's block exponential; for steps long compared with the
    time constants (where that loses precision) from the Lyapunov identity
    Q_d = P - A_d P A_d^T.
    """
    n = A.shape[0]
    P = scipy.linalg.solve_continuous_lyapunov(A, -BQB)
    A_d = scipy.linalg.expm(A * dt)
    if dt * np.max(np.abs(np.linalg.eigvals(A))) <= 1.0:
        M = np.block([[-A, BQB], [np.zeros((n, n)), A.T]]) * dt
        F = scipy.linalg.expm(M)
        Q_d = F[n:, n:].T @ F[:n, n:]
    else:
        Q_d = P - A_d @ P @ A_d.T
    Q_d = 0.5 * (Q_d + Q_d.T)
    return A_d, _sqrt_psd(Q_d), P


def _sqrt_psd(Q: np.ndarray) -> np.ndarray:
    """A factor G with G G^T = Q: the Cholesky factor, or, when Q is numerically
    singular (very short steps), the symmetric square root with eigenvalues >= 0."""
    try:
        return np.linalg.cholesky(Q)
    except np.linalg.LinAlgError:
        lam, vec = np.linalg.eigh(Q)
        return vec * np.sqrt(np.clip(lam, 0.0, None))


class DrydenWind:
    """MIL-F-8785C low-altitude Dryden turbulence plus the mean wind.

    The turbulence components are u (along the horizontal mean wind, north if that
    is zero), v (horizontal, cross-wind) and w (vertical, down), rotated into NED.
    Frozen turbulence is advected at V = max(|mean|, advection_speed) m/s. The u
    component is an Ornstein-Uhlenbeck process and v, w second-order Dryden filters,
    all discretised exactly for the step dt (A_d = expm(A dt), Van Loan noise
    covariance) and started in their stationary distributions, so the RMS of each
    component is its sigma at every step. Each drone gets independent turbulence:
    drones are assumed far apart compared with the length scales.

    The initial states are drawn from ``rng``; after that every drone has its own
    random stream (:class:`fleet_sim.streams.DroneStreams`, seeded from ``rng``)
    and takes five standard normal numbers from it per step (u, two for v, two for
    w), inside the compiled filter loop, so blocks of any length and any number
    of threads give the same numbers. The
    filter of v (likewise w), x' = A x + B eta with a double pole at -1/T, T = L/V,
    runs in the Jordan coordinates p = x_1, q = x_2 + x_1/T, where the exact
    transition expm(A dt) becomes lam [[1, dt], [0, 1]], lam = exp(-dt/T):

        q_k = lam q_{k-1} + f_q,k        p_k = lam p_{k-1} + lam dt q_{k-1} + f_p,k

    with (f_p, f_q) = S^-1 G_d xi_k (G_d G_d^T = Q_d). With u_k = a u_{k-1} + g xi_k
    a step is a few element-wise array operations on the (5, drones) state, the
    same whatever the block size, hence bitwise equal results for any grouping of
    steps into blocks.

    Attributes
    ----------
    sigma : ndarray, shape (3,)
        RMS of u, v, w, m/s.
    length_scale : ndarray, shape (3,)
        Length scales L_u, L_v, L_w, m.
    V : float
        Advection speed, m/s.
    altitude_ft : float
        Altitude used in the formulas, ft (clamped to 10-1000 ft).
    axes : ndarray, shape (3, 3)
        Columns: the u, v, w unit vectors in NED.
    """

    def __init__(self, config: DrydenConfig, *, drones: int, dt: float,
                 rng: np.random.Generator):
        _check_run(drones, dt)
        self.config = config
        self.drones = drones
        self.dt = dt
        self._mean = np.asarray(config.mean, dtype=float)
        self.sigma, self.length_scale, self.altitude_ft = _low_altitude_scales(
            config.altitude, config.w20)
        self.V = max(float(np.linalg.norm(self._mean)), config.advection_speed)
        self.axes = _wind_axes(self._mean)

        # The state, shape (5, drones), has the rows u, q_v, q_w, p_v, p_w (see the class
        # docstring); a step is s_k = lam * s_{k-1} + noise_k, plus lam dt q_{k-1} into p.
        # u: Ornstein-Uhlenbeck, exact.
        r = self.V * dt / self.length_scale[0]
        a_u = math.exp(-r)
        g_u = self.sigma[0] * math.sqrt(-math.expm1(-2.0 * r))
        # v, w: second-order filters, exact, in the Jordan coordinates (p, q) = S^-1 x.
        lam, G_z, P0_z, c_z = [], [], [], []
        for sigma, L in zip(self.sigma[1:], self.length_scale[1:]):
            A, B, C = _dryden_second_order(sigma, L, self.V)
            _, G_d, P = _discretise(A, math.pi * (B @ B.T), dt)
            T = L / self.V
            S_inv = np.array([[1.0, 0.0], [1.0 / T, 1.0]])
            lam.append(math.exp(-self.V * dt / L))  # expm(A dt) = S lam [[1, dt], [0, 1]] S^-1
            G_z.append(S_inv @ G_d)
            P0_z.append(S_inv @ np.linalg.cholesky(P))
            c_z.append(np.array([C[0] - C[1] / T, C[1]]))  # y = C x = C S (p, q)
        self._lam = np.array([a_u, lam[0], lam[1], lam[0], lam[1]])[:, None]
        self._lam_dt = np.array([lam[0] * dt, lam[1] * dt])[:, None]
        self._c_z = np.array(c_z)  # rows v, w; columns: coefficients of p, q
        # Noise of state row r: the sum of c * xi[:, col] over its terms (col, c), xi
        # columns u, then two for v, two for w; exact zeros (from the Cholesky factors)
        # are left out, but every row keeps at least one term.
        (Gv, Gw) = G_z
        rows = [[(0, g_u)],
                [(1, Gv[1, 0]), (2, Gv[1, 1])], [(3, Gw[1, 0]), (4, Gw[1, 1])],
                [(1, Gv[0, 0]), (2, Gv[0, 1])], [(3, Gw[0, 0]), (4, Gw[0, 1])]]
        self._noise = [[(col, float(c)) for col, c in terms if c != 0.0] or [(terms[0][0], 0.0)]
                       for terms in rows]
        self._G = np.zeros((5, 5))  # the same as a dense matrix, for the compiled steps
        for r, terms in enumerate(self._noise):
            for col, c in terms:
                self._G[r, col] = c

        xi = rng.standard_normal((drones, 5))
        s = np.empty((5, drones))
        s[0] = self.sigma[0] * xi[:, 0]
        for i, P0 in enumerate(P0_z):
            a, b = xi[:, 1 + 2 * i], xi[:, 2 + 2 * i]
            s[3 + i] = P0[0, 0] * a + P0[0, 1] * b
            s[1 + i] = P0[1, 0] * a + P0[1, 1] * b
        self._s = s
        self.streams = DroneStreams(rng, drones)
        """Each drone's random stream, advanced five normal numbers per step."""
        self._k = 0
        self._now = np.empty((drones, 3))
        _dryden_ned(s, self._c_z, self.axes, self._mean, self._now)

    def _advance(self, n: int, out: np.ndarray | None) -> None:
        """Advance n steps; write their wind (m/s, NED) into out (n, drones, 3) if given."""
        kernel = _dryden_parallel if n * self.drones >= DRYDEN_PARALLEL_WORK else _dryden_serial
        kernel(n, self.streams.state, self._s, self._G, self._lam[:, 0], self._lam_dt[:, 0], self._c_z,
               self.axes, self._mean, out if out is not None else np.empty((0, self.drones, 3)),
               ZIG_K, ZIG_W, ZIG_F)
        self._k += n
        if out is not None and n:
            self._now = out[-1].copy()

    def turbulence(self) -> np.ndarray:
        """Current turbulence in wind axes (u, v, w), m/s, shape (drones, 3)."""
        (cp_v, cq_v), (cp_w, cq_w) = self._c_z
        s = self._s
        return np.column_stack([s[0], cp_v * s[3] + cq_v * s[1], cp_w * s[4] + cq_w * s[2]])

    def sample(self, t: float) -> np.ndarray:
        """Wind velocity at t = k*dt (s), m/s, NED, shape (drones, 3).

        Repeated calls at the same step return the same value; a later step
        advances the filters through every step in between; earlier times raise
        ValueError. Same as ``sample_block(t, 1)[0]``.
        """
        return self.sample_block(t, 1)[0]

    def sample_block(self, t: float, steps: int) -> np.ndarray:
        """Wind at the steps k..k+steps-1, k = round(t/dt): m/s, NED, shape (steps, drones, 3).

        k may be the current step (its value is repeated in row 0) or later (the
        filters advance through the steps in between, drawing their random
        numbers); an earlier k raises ValueError. Afterwards the model stands at the
        step k+steps-1, so the next block starts at t + steps*dt. See
        :meth:`WindModel.sample_block`.
        """
        steps = _check_steps(steps)
        k = round(t / self.dt)
        if k < self._k:
            raise ValueError(f"sample times must not decrease: t = {t} s is before the "
                             f"current step t = {self._k * self.dt} s")
        out = np.empty((steps, self.drones, 3))
        if k == self._k:
            out[0] = self._now
            self._advance(steps - 1, out[1:])
        else:
            if k > self._k + 1:
                self._advance(k - self._k - 1, None)
            self._advance(steps, out)
        return out

    def psd(self, f: np.ndarray | float) -> np.ndarray:
        """Analytic one-sided temporal PSD of u, v, w at frequency f (Hz).

        Parameters
        ----------
        f : array_like
            Frequency, Hz (>= 0).

        Returns
        -------
        ndarray, shape f.shape + (3,)
            S(f), (m/s)^2/Hz, with the integral of S over 0 <= f < inf equal to
            sigma**2. S(f) = 2 pi Phi_t(2 pi f) with the rad/s PSD of
            :meth:`psd_rad`.
        """
        f = np.asarray(f, dtype=float)
        return 2.0 * np.pi * self.psd_rad(2.0 * np.pi * f)

    def psd_rad(self, omega: np.ndarray | float) -> np.ndarray:
        """Analytic one-sided temporal PSD of u, v, w at angular frequency omega (rad/s).

        Phi_t(omega) = Phi(Omega)/V with Omega = omega/V (rad/m) and the MIL-F-8785C
        spatial spectra Phi_u = sigma_u^2 (2 L_u/pi) / (1 + (L_u Omega)^2),
        Phi_v = sigma_v^2 (L_v/pi) (1 + 3 (L_v Omega)^2) / (1 + (L_v Omega)^2)^2,
        Phi_w likewise. Returns shape omega.shape + (3,), (m/s)^2/(rad/s); its
        integral over 0 <= omega < inf is sigma**2.
        """
        Omega = np.asarray(omega, dtype=float)[..., None] / self.V
        s2, L = self.sigma**2, self.length_scale
        a = (L * Omega) ** 2
        first = s2 * (2 * L / np.pi) / (1 + a)
        second = s2 * (L / np.pi) * (1 + 3 * a) / (1 + a) ** 2
        return np.concatenate([first[..., :1], second[..., 1:]], axis=-1) / self.V


def _ramp_below(g: float) -> float:
    """Share of a 1-cosine ramp's time during which its level ``(1 - cos(pi x/d))/2``
    is below ``g`` (0 <= g <= 1): ``arccos(1 - 2 g)/pi``."""
    return math.acos(min(max(1.0 - 2.0 * g, -1.0), 1.0)) / math.pi


def _one_cosine(x: np.ndarray, d: float) -> np.ndarray:
    """Normalised 1-cosine ramp (1 - cos(pi x/d))/2 for 0 <= x <= d, 0 before, 1 after."""
    return 0.5 * (1.0 - np.cos(np.pi * np.clip(x, 0.0, d) / d))


class GustWind:
    """1-cosine discrete gusts plus the mean wind (see :class:`GustConfig`).

    Deterministic; drone i's gusts start at ``start + i*stagger`` s.
    """

    def __init__(self, config: GustConfig, *, drones: int, dt: float,
                 rng: np.random.Generator | None = None):
        _check_run(drones, dt)
        self.config = config
        self.drones = drones
        self.dt = dt
        self._mean = np.asarray(config.mean, dtype=float)
        self._amplitude = np.asarray(config.amplitude, dtype=float)
        self.t0 = config.start + config.stagger * np.arange(drones)
        """Start of each drone's first gust, s, shape (drones,)."""

    def shape(self, t: float | np.ndarray) -> np.ndarray:
        """Gust level at time(s) t (s) as a fraction of the amplitude.

        Shape (drones,) for a scalar t; t.shape + (drones,) for an array of times.
        """
        c = self.config
        s = np.asarray(t, dtype=float)[..., None] - self.t0
        if c.period is None:
            g = _one_cosine(c.speed * s, c.length)
        else:
            x = c.speed * np.mod(s, c.period)
            x_left = 2 * c.length + c.speed * c.hold - x  # distance to the gust's end
            # min(ramp(x), ramp(x_left)) with one cosine: the ramp is non-decreasing
            g = _one_cosine(np.minimum(x, x_left), c.length)
        return np.where(s >= 0, g, 0.0)

    def _at(self, t: np.ndarray) -> np.ndarray:
        """Wind at the times t (s), shape (n,): m/s, NED, shape (n, drones, 3)."""
        return self._mean + self.shape(t)[..., None] * self._amplitude

    def sample(self, t: float) -> np.ndarray:
        """Wind velocity at time t (s), m/s, NED, shape (drones, 3)."""
        return self._at(np.array([t], dtype=float))[0]

    def sample_block(self, t: float, steps: int) -> np.ndarray:
        """Wind at the times (k+j)*dt, j = 0..steps-1, k = round(t/dt): m/s, NED,
        shape (steps, drones, 3). See :meth:`WindModel.sample_block`."""
        return self._at(_block_times(t, steps, self.dt))


_MODELS: dict[str, type] = {"none": NoWind, "constant": ConstantWind, "uniform": UniformWind,
                            "dryden": DrydenWind, "gust": GustWind}


# --------------------------------------------------------------------------------------
# Factory


def wind_config(table: Mapping[str, Any], *, dt: float) -> WindConfig:
    """Validate a scenario's ``[wind]`` table into the frozen config of its model.

    Parameters
    ----------
    table : mapping
        The ``[wind]`` table, including ``model``.
    dt : float
        Simulation step, s (some keys are checked against it).

    Raises
    ------
    InputError
        With ``key="wind.<key>"`` for a missing or unknown model, an unknown key, or
        a value of the wrong type, shape or range.
    """
    t = Table(table, "wind")
    if "model" not in t:
        raise t.error("model", f"missing; expected one of: {_model_list()}")
    model = t.raw("model")
    if not isinstance(model, str) or model not in _CONFIGS:
        raise t.error("model", f"{model!r} is not a wind model make_wind builds; expected one "
                               f"of: {_model_list()} ('worst-case' is dispatched by the caller "
                               f"from the control policy)")
    return _CONFIGS[model].from_table(table, dt=dt)


def _model_list() -> str:
    return ", ".join(WIND_MODELS + SCENARIO_ONLY_MODELS)


def make_wind(table: Mapping[str, Any], *, drones: int, dt: float,
              rng: np.random.Generator) -> WindModel:
    """Build the wind model described by a scenario's ``[wind]`` table.

    Parameters
    ----------
    table : mapping
        The ``[wind]`` table parsed from TOML, including ``model`` (one of
        :data:`WIND_MODELS`; ``worst-case`` must be dispatched by the caller).
    drones : int
        Number of drones (>= 1).
    dt : float
        Simulation step, s; the engine samples at t = k*dt.
    rng : numpy.random.Generator
        The only source of randomness of the model.

    Returns
    -------
    WindModel
        ``sample(t)`` returns m/s, NED, shape (drones, 3); ``.config`` holds the
        validated parameters.

    Raises
    ------
    InputError
        For a bad table (see :func:`wind_config`).
    """
    config = wind_config(table, dt=dt)
    return _MODELS[config.name](config, drones=drones, dt=dt, rng=rng)


def beyond_dmax(table: Mapping[str, Any]) -> str | None:
    """What the simulation does where a wind disturbance exceeds an axis's ``dmax``.

    Reads the ``[wind]`` table's ``beyond_dmax``: ``"apply"`` (the default) lets the
    wind's real disturbance ``d = drag * w`` act even where ``|d| > dmax`` (the
    theory's guarantee then does not cover those steps, and the violations that
    follow are counted); ``"clip"`` bounds it to ``±dmax``, which checks the theory
    rather than the fleet in this wind. None for the models whose ``|d|`` is never
    beyond ``dmax`` (``none``; ``worst-case``, the adversary at ``dmax``), which refuse
    the key.

    Raises
    ------
    InputError
        With ``key="wind.beyond_dmax"`` for any other value.
    """
    if table.get("model", "none") in ("none",) + SCENARIO_ONLY_MODELS:
        return None
    return Table(table, "wind").choice("beyond_dmax", BEYOND_DMAX, "apply")


def _normal_beyond(mean: float, sigma: float, dmax: float) -> float:
    """``P(|X| > dmax)`` for ``X ~ N(mean, sigma^2)`` (1 or 0 when ``sigma = 0``)."""
    if sigma <= 0.0:
        return float(abs(mean) > dmax)
    tail = lambda z: 0.5 * math.erfc(z / math.sqrt(2.0))  # noqa: E731  P(Z > z)
    return tail((dmax - mean) / sigma) + tail((dmax + mean) / sigma)


def covering_dmax(stats: WindStatistics, component: int, gain: float,
                  level: float = COVER_LEVEL) -> float:
    """The smallest ``dmax`` (m/s^2) that ``|d| = |gain * w|`` stays within a share ``level``
    of the time: ``share_beyond(component, gain, dmax) <= 1 - level``.

    Parameters
    ----------
    stats : WindStatistics
        A wind config (``wind_config(...)``).
    component : int
        Wind component, 0 north, 1 east, 2 down.
    gain : float
        The axis's drag (1/s).
    level : float
        In (0, 1); default :data:`COVER_LEVEL`.

    Found by bisection on ``share_beyond`` (non-increasing in ``dmax``), to about
    1e-12 relative.
    """
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must be in (0, 1), got {level!r}")
    allowed = 1.0 - level
    beyond = lambda x: stats.share_beyond(component, gain, x)  # noqa: E731
    if beyond(0.0) <= allowed:
        return 0.0
    lo, hi = 0.0, 1.0
    for _ in range(1100):  # doubling from 1 reaches every float
        if beyond(hi) <= allowed:
            break
        lo, hi = hi, 2.0 * hi
    else:  # pragma: no cover - share_beyond never reaches the level
        raise ValueError("the disturbance is beyond every finite dmax")
    while hi - lo > 1e-12 * hi:
        mid = 0.5 * (lo + hi)
        if beyond(mid) <= allowed:
            hi = mid
        else:
            lo = mid
    return hi


def axis_disturbance(stats: WindStatistics, component: str, drag: float, dmax: float,
                     level: float = COVER_LEVEL) -> tuple[float, float]:
    """How an axis's disturbance ``d = drag * w`` stands to its ``dmax``.

    ``component`` is the axis's NED direction ("north", "east", "down"; anything
    else, e.g. "none", feels no wind), ``drag`` in 1/s, ``dmax`` in m/s^2. Returns
    ``(share, covering)``: the share of time with ``|d| > dmax``
    (:meth:`WindStatistics.share_beyond`) and the ``dmax`` that covers ``|d|`` to
    ``level`` (:func:`covering_dmax`), m/s^2.
    """
    if component not in NED_COMPONENTS:
        return 0.0, 0.0
    c = NED_COMPONENTS.index(component)
    return stats.share_beyond(c, drag, dmax), covering_dmax(stats, c, drag, level)


def _dryden_steps(n, streams, s, G, lam, lam_dt, c_z, axes, mean, out, K, W, F):
    """The Dryden filter steps of :class:`DrydenWind`, compiled, drone by drone.

    ``n`` steps; ``streams`` (drones, 4) the drones' random streams and ``s`` (5,
    drones) the filter state (rows u, q_v, q_w, p_v, p_w), both updated in place;
    ``G`` (5, 5) noise gains; ``lam`` (5,) and ``lam_dt`` (2,) the exact transition;
    ``out`` (n, drones, 3) wind (m/s, NED), or of length 0 to skip it; ``K, W, F``
    the ziggurat tables. Per step: five normals ``x`` from the drone's stream,
    ``s_k = lam s_{k-1} + G x``, plus ``lam dt q_{k-1}`` into the p rows.
    """
    drones = s.shape[1]
    write = out.shape[0] > 0
    for d in prange(drones):
        r0, r1, r2, r3 = streams[d, 0], streams[d, 1], streams[d, 2], streams[d, 3]
        u, qv, qw, pv, pw = s[0, d], s[1, d], s[2, d], s[3, d], s[4, d]
        for k in range(n):
            x0, r0, r1, r2, r3 = next_normal(r0, r1, r2, r3, K, W, F)
            x1, r0, r1, r2, r3 = next_normal(r0, r1, r2, r3, K, W, F)
            x2, r0, r1, r2, r3 = next_normal(r0, r1, r2, r3, K, W, F)
            x3, r0, r1, r2, r3 = next_normal(r0, r1, r2, r3, K, W, F)
            x4, r0, r1, r2, r3 = next_normal(r0, r1, r2, r3, K, W, F)
            nu = G[0, 0] * x0
            nqv = G[1, 1] * x1 + G[1, 2] * x2
            nqw = G[2, 3] * x3 + G[2, 4] * x4
            npv = G[3, 1] * x1 + G[3, 2] * x2
            npw = G[4, 3] * x3 + G[4, 4] * x4
            u, qv_new, qw_new = nu + lam[0] * u, nqv + lam[1] * qv, nqw + lam[2] * qw
            pv = npv + lam[3] * pv + lam_dt[0] * qv
            pw = npw + lam[4] * pw + lam_dt[1] * qw
            qv, qw = qv_new, qw_new
            if write:
                _ned_into(u, qv, qw, pv, pw, c_z, axes, mean, out[k, d])
        s[0, d], s[1, d], s[2, d], s[3, d], s[4, d] = u, qv, qw, pv, pw
        streams[d, 0], streams[d, 1], streams[d, 2], streams[d, 3] = r0, r1, r2, r3


_dryden_serial, _dryden_parallel = serial_and_parallel(_dryden_steps)
DRYDEN_PARALLEL_WORK = 4000  # drone-steps per call from which threads pay for their start-up


@njit(cache=True, error_model="numpy", **INNER)
def _ned_into(u, qv, qw, pv, pw, c_z, axes, mean, out):
    """Wind (m/s, NED) of one drone from its filter state into ``out`` (3,)."""
    v = c_z[0, 0] * pv + c_z[0, 1] * qv
    w = c_z[1, 0] * pw + c_z[1, 1] * qw
    out[0] = mean[0] + axes[0, 0] * u + axes[0, 1] * v
    out[1] = mean[1] + axes[1, 0] * u + axes[1, 1] * v
    out[2] = mean[2] + w  # axes[:, 2] is down


@njit(cache=True, error_model="numpy")
def _dryden_ned(s, c_z, axes, mean, out):
    """Wind (m/s, NED) of every drone from the state ``s`` (5, drones) into ``out`` (drones, 3)."""
    for d in range(s.shape[1]):
        _ned_into(s[0, d], s[1, d], s[2, d], s[3, d], s[4, d], c_z, axes, mean, out[d])
