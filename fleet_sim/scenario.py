"""Scenario files (TOML) -> validated, frozen objects.

Every error names the file and the dotted key path and says what is expected;
unknown keys are refused. See the README for the full list of keys.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, Mapping

import numpy as np

from policies.model import AxisModel, ModelError
from policies.linear import LinearDesign, design_linear
from policies.sets import Design, Sampling
from policies.time_optimal import ORDERS

from .errors import InputError
from .files import read_toml
from .geo import DEFAULT_HOME, check_home
from .tables import Table, as_array, plain
from .timing import Timing, resolve_timing, tick_steps

if TYPE_CHECKING:
    from .loss import BurstyLoss

__all__ = [
    "AxisSpec",
    "FleetSpec",
    "ChannelSpec",
    "SchedulerSpec",
    "PolicySpec",
    "EnergySpec",
    "Scenario",
    "Source",
    "load_scenario",
    "override",
    "parse_scenario",
    "read_toml",
    "set_dotted",
    "source_of",
    "dotted_keywords",
    "COMMANDS",
    "COMPONENTS",
    "SWITCHING",
    "POLICIES",
    "WIND_KINDS",
]

COMPONENTS = ("north", "east", "down", "none")
"""Direction of an axis in the local NED frame ("none": not driven by wind, e.g. yaw)."""

POLICIES = ("intermittent", "continuous", "continuous-linear", "periodic", "event-triggered")
COMMANDS = ("plan", "at-samples", "exact")
"""How plans travel to the drones (``[channel] commands``; the first is the default):
``plan``, one frame per sample carrying the whole plan, executed on board;
``at-samples``, one frame per sample, the plan's switch and arrival taking effect at
the next sample tick; ``exact``, a frame at each plan switch and arrival too."""
SWITCHING = ("commanded", "onboard")
"""How a drone's link switches on and off (``[channel] switching``; the first is the
default): ``commanded``, the ground station sends each switch (a COMMAND_LONG, answered
by a COMMAND_ACK); ``onboard``, the drone runs its link policy's timer and stops and
resumes its telemetry itself, and only the scheduler's early wake-ups are commanded."""
STARTS = ("together", "staggered")
"""``[fleet] start``: every link on at ``t = 0``, or the fleet's first off-phases spread
(:class:`FleetSpec`)."""
SCHEDULERS = ("edf", "stagger", "round-robin", "tdma", "fifo")
WIND_KINDS = ("none", "constant", "uniform", "dryden", "gust", "worst-case")
MIN_DT = 1e-9
"""Shortest simulation step (s)."""
MAX_AXES = 64
"""Most axis models of a scenario."""
MAX_DRONES = 2 ** 31
"""Most drones of a fleet."""
MAX_STEPS = float(2 ** 53)
"""Most steps of a run (step indices stay exact in floating point)."""


@dataclass(frozen=True, eq=False)
class AxisSpec:
    """One axis model of the scenario.

    Attributes
    ----------
    name : str
        Its key in ``[axes]``.
    model : AxisModel
    component : str
        NED direction of the axis (one of :data:`COMPONENTS`): which wind
        component drives it and which MAVLink fields carry it.
    drag : float
        Linear drag ``k/m`` (1/s) turning wind velocity into acceleration,
        ``d = drag * v_wind``.
    design : Design
        Offline design with the scenario's sampling margins.
    linear : LinearDesign or None
        The saturated linear baseline's gain and invariant set (policy
        ``continuous-linear`` only).
    """

    name: str
    model: AxisModel
    component: str
    drag: float
    design: Design
    linear: LinearDesign | None = None


@dataclass(frozen=True, eq=False)
class FleetSpec:
    """The fleet: ``drones`` drones, each carrying ``axes``.

    ``initial_state`` maps an axis name to an array of shape (drones, n), or to
    the string ``"random"`` (uniform inside that axis's ``S*``, drawn from the
    scenario seed). ``home`` is ``(lat_deg, lon_deg, alt_m)`` (WGS-84 degrees, m above
    mean sea level), where a live MAVLink stream puts the fleet on a ground station's
    map (:class:`fleet_sim.mavlink.LiveStream`); it has no effect on the simulation.
    ``start`` (one of :data:`STARTS`): ``"together"``, every link on at ``t = 0`` for
    a first sample; ``"staggered"`` (intermittent feedback), every axis that starts at
    the origin starts in its off-phase, drone ``d``'s (of ``D``) ending after
    ``(d + 1) / D`` of the longest off-phase from the origin itself
    (``Design.t_off_origin``, at least the design's off-time), so that
    the first contacts spread over that time (ending it early is an early wake-up,
    docs/theory.md Section 6.4).
    """

    drones: int
    axes: tuple[str, ...]
    initial_state: Mapping[str, Any]
    home: tuple[float, float, float] = DEFAULT_HOME
    start: str = "together"


@dataclass(frozen=True)
class ChannelSpec:
    """Feedback channel: one shared half-duplex radio medium.

    Attributes
    ----------
    sample_rate : float
        Feedback samples per second while a drone's link is on (Hz); the sample
        ticks are one fleet-wide grid of period ``Ts = 1 / sample_rate``, a whole
        number of steps ``dt`` (see :class:`~fleet_sim.timing.Timing`).
    latency : float
        One-way latency of a frame (s), at most half a sample period: telemetry
        up and the command down fit in one period (when a command acts:
        :attr:`Scenario.timing`).
    bitrate : float or None
        Air bitrate (bit/s); ``None`` for an unconstrained channel (every drone
        that wants a sample gets one at every tick). With a bitrate, the frames of
        one tick must fit in ``(Ts - 2 latency) * bitrate`` bits of airtime.
    packet_overhead : int
        Airtime bytes added to every radio packet (preamble, sync word, packet
        header and CRC). 12 is an assumed value for a SiK-class FSK radio; set it
        from your radio.
    max_packet : int
        Most frame bytes one radio packet carries (SiK: 250).
    packing : bool
        A transmitter packs the frames it sends in one tick into as few radio
        packets as ``max_packet`` allows (SiK's MAVLink framing); ``False``: one
        packet per frame.
    loss : float
        Probability that a telemetry frame or a command frame answering it is
        lost (independent draws from the scenario seed); 0 with ``bursty``.
    bursty : BurstyLoss or None
        ``[channel.loss]`` as a table: a Gilbert-Elliott chain per drone link, one
        step per sample tick (:mod:`fleet_sim.loss`); ``None`` for the scalar ``loss``.
    signing : bool
        Sign every MAVLink 2 frame (13 bytes more each).
    commands : str
        How plans travel to the drones (one of :data:`COMMANDS`): ``"plan"`` (one
        SET_POSITION_TARGET_LOCAL_NED per sample carries the whole plan, executed on
        board), ``"at-samples"`` (one per sample; the plan's switch and arrival take
        effect at the next sample tick, which the design's margins include) or
        ``"exact"`` (also one at each switch and arrival between samples). Not given,
        ``"plan"``, or ``"exact"`` for a fleet with an axis of order 3 or 4 (whose plans
        a plan frame cannot carry). ``continuous`` feedback refuses ``"exact"`` where
        ``"plan"`` carries the same control, on a fleet whose axes are all of order 2.
    switching : str
        How a drone's link switches on and off (one of :data:`SWITCHING`):
        ``"commanded"``, a COMMAND_LONG (SET_MESSAGE_INTERVAL) from the ground station
        and its COMMAND_ACK at each switch; ``"onboard"``, the drone switches its
        telemetry stream itself where its link policy decides without the ground
        station (the end of an off-time, a final plan received, an onboard trigger, a
        window), and only a wake-up that the ground station chooses (a scheduler's
        early wake-up) costs the two frames.
    """

    sample_rate: float
    latency: float
    bitrate: float | None = None
    signing: bool = False
    packet_overhead: int = 12
    max_packet: int = 250
    packing: bool = True
    loss: float = 0.0
    bursty: BurstyLoss | None = None
    commands: str = COMMANDS[0]
    switching: str = SWITCHING[0]

    @property
    def constrained(self) -> bool:
        return self.bitrate is not None

    @property
    def lossy(self) -> bool:
        """Frames can be lost (either loss model)."""
        return self.loss > 0 or self.bursty is not None


@dataclass(frozen=True)
class SchedulerSpec:
    """Feedback-slot scheduler of a constrained channel.

    Attributes
    ----------
    kind : str
        One of :data:`SCHEDULERS`; ``stagger`` by default.
    early_wake : bool
        Whether drones are switched on early: always with ``stagger``, never with
        ``tdma``, ``round-robin`` and ``fifo``. ``edf`` (key ``early_wake``, default
        true): when capacity is free and the demand forecast over the next
        ``lookahead`` seconds exceeds the channel, drones whose off-phase has not
        expired yet are switched on early (safe: they are inside ``S*``).
    lookahead : float or None
        ``edf``: forecast horizon (s); ``None``: one sample period. Only drones
        whose off-phase ends within it are woken early, so a free tick is spent
        on a burst that is about to come, not on cutting off-phases short.
    """

    kind: str = "stagger"
    early_wake: bool = True
    lookahead: float | None = None


@dataclass(frozen=True)
class PolicySpec:
    """Feedback policy and its parameters.

    Attributes
    ----------
    kind : str
        One of :data:`POLICIES`.
    arrival_tolerance : float
        Extra arrival-ball radius (state units) for the robust off-time.
    lost_frames : int
        Consecutive lost samples the margins allow for.
    on_time, off_time : float
        ``periodic``: fixed link-on and link-off durations (s).
    threshold : float
        ``event-triggered``: the drone asks for feedback when its state estimate
        leaves ``threshold * W`` (fraction of the safe region's gauge).
    wake_together : bool
        ``intermittent``: when a drone's link switches on for one axis, its other
        axes switch on too (early wake-up, safe since they are inside ``S*``), so
        the axes of a drone share their on-phases and the link is on less.
    """

    kind: str = "intermittent"
    arrival_tolerance: float = 0.0
    lost_frames: int = 0
    on_time: float | None = None
    off_time: float | None = None
    threshold: float = 0.5
    wake_together: bool = True


@dataclass(frozen=True)
class EnergySpec:
    """Radio power draw (W) used for the energy figures.

    ``tx_power``: an RFD900-class 1 W telemetry radio draws about 800 mA at 5 V
    when transmitting (4.0 W). ``rx_power``: receiving, assumed 0.35 W (about
    70 mA at 5 V; take it from your radio's datasheet). With a bitrate a drone's
    radio energy is ``tx_power`` x the airtime of the frames it sends plus
    ``rx_power`` x the airtime of the frames sent to it. On an unconstrained
    channel there is no airtime, and the drone is charged ``tx_power`` for its
    whole link-on time (an upper bound).
    """

    tx_power: float = 4.0
    rx_power: float = 0.35


@dataclass(frozen=True, eq=False)
class Scenario:
    """A validated scenario. ``source`` keeps the parsed TOML for records.

    Change one with :meth:`replace`, which validates the new data and designs its axes
    again (``dataclasses.replace`` would keep the designs of the old channel and policy).
    """

    name: str
    duration: float
    dt: float
    seed: int
    axes: Mapping[str, AxisSpec]
    fleet: FleetSpec
    wind: Mapping[str, Any]
    channel: ChannelSpec
    scheduler: SchedulerSpec
    policy: PolicySpec
    energy: EnergySpec
    file: str | None = None
    source: Mapping[str, Any] = field(default_factory=dict, repr=False)
    timing: Timing | None = None
    """The resolved clock (sample tick, command delay, the design's sampling)."""

    @property
    def steps(self) -> int:
        return int(round(self.duration / self.dt))

    def replace(self, overrides: Mapping[str, Any] | None = None, /, **keywords: Any) -> "Scenario":
        """A new scenario: this one's data with ``overrides`` set, validated and designed again.

        Nothing of this scenario is reused: the designs (``t_max``, ``t_off`` and their
        margins) depend on the channel and the policy, so they are computed for the new
        data (a design already computed in this process for the same axis model and
        sampling is taken from the cache).

        Parameters
        ----------
        overrides : mapping of str to value, optional
            Dotted scenario keys and their values, e.g. ``{"channel.bitrate": 1e6}``.
        **keywords
            The same, with ``__`` standing for the dot (a keyword cannot hold one):
            ``channel__bitrate=1e6`` is ``"channel.bitrate"``, ``duration=5.0`` is
            ``"duration"``. Keys with ``__`` in a name need the mapping.

        Returns
        -------
        Scenario

        Raises
        ------
        InputError
            Naming the file (if the scenario came from one) and the key of a bad value.

        Examples
        --------
        >>> faster = scenario.replace(channel__sample_rate=100)       # doctest: +SKIP
        >>> shared = scenario.replace({"channel.bitrate": 2e6, "fleet.drones": 30})  # doctest: +SKIP
        """
        return source_of(self).load({**(overrides or {}), **dotted_keywords(keywords)})


def dotted_keywords(keywords: Mapping[str, Any]) -> dict:
    """Keyword overrides with ``__`` for the dot (``channel__bitrate``) as dotted keys."""
    return {key.replace("__", "."): value for key, value in keywords.items()}


@dataclass(frozen=True, eq=False)
class Source:
    """A scenario as data, before validation: what loads it again, in this process or in a
    worker of a study (it pickles; nothing of it refers to a file that must still be there).

    Attributes
    ----------
    data : mapping
        The parsed scenario (what a scenario file holds after its overrides).
    file : str or None
        The file it came from, for messages and the default name; ``None`` for data.
    """

    data: Mapping[str, Any]
    file: str | None = None

    def load(self, overrides: Mapping[str, Any] | None = None) -> Scenario:
        """The scenario with ``overrides`` (dotted keys -> values) set, validated."""
        return parse_scenario(override(self.data, overrides, file=self.file), file=self.file)

    @property
    def label(self) -> str:
        """A short name for reports: the file's name, else the scenario's name."""
        if self.file is not None:
            return Path(self.file).name
        name = self.data.get("name")
        return name if isinstance(name, str) else "scenario"


def source_of(scenario) -> Source:
    """The :class:`Source` of a scenario file (a path), a :class:`Scenario`, parsed data
    (a mapping) or a :class:`Source`.

    A Scenario's source is its data after its overrides (``Scenario.source``), so a
    scenario loaded with overrides and the same file with those overrides written in give
    equal data, and the run store (:mod:`fleet_sim.store`) the same fingerprints.
    """
    if isinstance(scenario, Source):
        return scenario
    if isinstance(scenario, Scenario):
        return Source(scenario.source, scenario.file)
    if isinstance(scenario, Mapping):
        return Source(plain(scenario))
    if isinstance(scenario, (str, Path)):
        return Source(read_toml(scenario), str(scenario))
    raise TypeError(f"a scenario is a file path, a Scenario, a mapping of its data or a Source; "
                    f"got {type(scenario).__name__}")


# ----------------------------------------------------------------------------
def load_scenario(path, overrides: Mapping[str, Any] | None = None) -> Scenario:
    """Read, override (dotted keys -> values) and validate a scenario.

    ``path`` is a scenario file, or anything :func:`source_of` takes (a
    :class:`Scenario`, parsed data, a :class:`Source`)."""
    return source_of(path).load(overrides)


def override(data: Mapping[str, Any], overrides: Mapping[str, Any] | None, *, file: str | None = None) -> dict:
    """A deep copy of the parsed scenario ``data`` with ``overrides`` (dotted keys -> values) set
    (numpy values as plain lists and numbers, as a TOML file holds them)."""
    data = copy.deepcopy(dict(data))
    for key, value in (overrides or {}).items():
        set_dotted(data, key, value, file=file)
    return data


def set_dotted(data: dict, key: str, value: Any, *, file: str | None = None) -> None:
    """Set ``data["a"]["b"] = value`` for ``key = "a.b"`` (creating tables)."""
    parts = key.split(".")
    node = data
    for i, part in enumerate(parts):
        if not isinstance(node, dict):
            raise InputError(f"cannot set {key}: {'.'.join(parts[:i])} is not a table", file=file, key=key)
        if i < len(parts) - 1:
            node = node.setdefault(part, {})
    node[parts[-1]] = plain(value)


def parse_scenario(data: Mapping[str, Any], *, file: str | None = None) -> Scenario:
    """Validate a parsed scenario (see module docstring)."""
    top = Table(data, "", file)
    name = top.string("name", Path(file).stem if file else "scenario")
    duration = top.number("duration", unit="s", positive=True)
    dt = top.number("dt", unit="s", positive=True, minimum=MIN_DT)
    if dt > duration:
        raise top.error("dt", f"must not exceed duration ({duration:g} s), got {dt:g}")
    if duration / dt > MAX_STEPS:
        raise top.error("duration", f"{duration:g} s in steps of dt = {dt:g} s are {duration / dt:.3g} steps, "
                                    f"more than a run can count ({MAX_STEPS:.3g})")
    seed = top.integer("seed", 0, minimum=0)

    channel = _channel(top.sub("channel", {}), dt)
    policy = _policy(top.sub("policy", {}))
    deferred = channel.commands == "at-samples" and policy.kind != "continuous-linear"
    timing = resolve_timing(channel.sample_rate, dt, latency=channel.latency, constrained=channel.constrained,
                            lost_frames=policy.lost_frames, arrival_tolerance=policy.arrival_tolerance,
                            deferred=deferred, file=file)
    sampling = timing.sampling
    axes_table = top.sub("axes")
    if not axes_table.names():
        raise axes_table.error(None, "needs at least one axis model, e.g. [axes.x]")
    if len(axes_table.names()) > MAX_AXES:
        raise axes_table.error(None, f"holds {len(axes_table.names())} axis models, more than a scenario may "
                                     f"({MAX_AXES}; each is designed offline)")
    axes = {n: _axis(axes_table.sub(n), n, sampling) for n in axes_table.names()}
    if policy.kind == "continuous-linear":
        axes = {n: _with_linear(a, timing, policy, file) for n, a in axes.items()}
    fleet = _fleet(top.sub("fleet"), axes)
    deep = [a for a in fleet.axes if axes[a].model.n > 2]
    chosen = "commands" in (data.get("channel") or {})
    if policy.kind == "continuous" and channel.commands == "exact" and not deep:
        # With plans of one switch, "plan" carries the same control in one frame a sample; with
        # more ("exact" is then every policy's default) nothing else does.
        raise InputError("continuous feedback sends one command per sample: with 'exact' it would re-plan a switch "
                         "and an arrival between the samples near the origin; use 'plan' (the same control, "
                         "executed on board) or 'at-samples'", file=file, key="channel.commands")
    if channel.commands == "plan" and deep and policy.kind != "continuous-linear" and not chosen:
        # The default for plans a frame cannot carry: the same control, a command at each switch
        # and arrival (the sampling is that of "plan": nothing else changes).
        channel = replace(channel, commands="exact")
    if channel.commands == "plan" and deep and policy.kind != "continuous-linear":
        raise InputError(f"'plan' sends a plan in one SET_POSITION_TARGET_LOCAL_NED, one switch per axis; axis "
                         f"model {deep[0]!r} has n = {axes[deep[0]].model.n} and plans with "
                         f"{axes[deep[0]].model.n - 1} switches: set commands = 'exact' (a command at each switch "
                         "and arrival, the same control) or 'at-samples'", file=file, key="channel.commands")
    if fleet.start == "staggered" and policy.kind != "intermittent":  # it would have no effect: refuse
        raise InputError(f"'staggered' spreads the first off-phases of the intermittent policy; policy "
                         f"{policy.kind!r} has none from the origin: remove it", file=file, key="fleet.start")
    wind = _wind(top.sub("wind", {}), dt, file)
    scheduler = _scheduler(top.sub("scheduler", {}))
    if "scheduler" in data and not channel.constrained:  # it would have no effect: refuse, never ignore
        raise top.error("scheduler", "a slot scheduler shares a constrained channel: set channel.bitrate "
                                     "(bit/s) or remove [scheduler]")
    energy_table = top.sub("energy", {})
    if "rx_power" in energy_table and not channel.constrained:
        raise energy_table.error("rx_power", "only matters with channel.bitrate (receive airtime); an "
                                             "unconstrained channel charges tx_power for the link-on time")
    energy = EnergySpec(tx_power=energy_table.number("tx_power", EnergySpec.tx_power, unit="W", minimum=0),
                        rx_power=energy_table.number("rx_power", EnergySpec.rx_power, unit="W", minimum=0))
    energy_table.finish()
    top.finish()
    if policy.kind == "periodic" and (policy.on_time is None or policy.off_time is None):
        raise InputError("policy 'periodic' needs on_time and off_time (s)", file=file, key="policy.on_time")
    for key in ("on_time", "off_time"):
        value = getattr(policy, key)
        if value is not None and value < dt:
            raise InputError(f"must be at least one step dt = {dt:g} s, got {value:g}", file=file, key=f"policy.{key}")
    if wind.get("model") == "worst-case" and policy.kind not in ("intermittent", "continuous", "continuous-linear"):
        raise InputError(
            "the worst-case wind is the adversary of the min-max feedback (against a linear law: -dmax sign(u)); "
            "use it with the intermittent, continuous or continuous-linear policy",
            file=file, key="wind.model",
        )
    return Scenario(name, duration, dt, seed, axes, fleet, wind, channel, scheduler, policy, energy,
                    file, dict(data), timing=timing)


def _channel(t: Table, dt: float) -> ChannelSpec:
    sample_rate = t.number("sample_rate", 50.0, unit="Hz", positive=True)
    period = tick_steps(sample_rate, dt, file=t.file) * dt  # the sample period, in whole steps
    latency = t.number("latency", 0.0, unit="s", minimum=0)
    if 2 * latency > period * (1 + 1e-9):
        raise t.error("latency", f"the round trip 2 x {latency:g} s must fit in one sample period "
                                 f"1/{sample_rate:g} s (a command acts at the next sample tick); "
                                 "lower the sample rate or the latency")
    bitrate = t.number("bitrate", None, unit="bit/s", positive=True) if "bitrate" in t else None
    if bitrate is not None and 2 * latency >= period * (1 - 1e-9):
        raise t.error("latency", f"with a bitrate the round trip 2 x {latency:g} s must leave airtime in the "
                                 f"sample period ({period:g} s in whole steps of dt); lower the latency")
    signing = t.boolean("signing", False)
    bursty = None
    if isinstance(t.data.get("loss"), Mapping):  # [channel.loss]: a Gilbert-Elliott chain per drone link
        from .loss import parse_bursty

        bursty, loss = parse_bursty(t.sub("loss")), 0.0
    else:
        loss = t.number("loss", 0.0, minimum=0, maximum=1.0)
    if loss >= 1.0:
        raise t.error("loss", "must be < 1 (every frame lost leaves no feedback)")
    radio = {}
    for key in ("packet_overhead", "max_packet", "packing"):
        if key in t and bitrate is None:  # no airtime without a bitrate: refuse, never ignore
            raise t.error(key, "only matters for airtime on a constrained channel: set channel.bitrate "
                               "or remove it")
    radio["packet_overhead"] = t.integer("packet_overhead", ChannelSpec.packet_overhead, minimum=0)
    radio["packing"] = t.boolean("packing", ChannelSpec.packing)
    if "max_packet" in t and not radio["packing"]:
        raise t.error("max_packet", "only matters with packing = true (one packet per frame otherwise)")
    radio["max_packet"] = t.integer("max_packet", ChannelSpec.max_packet, minimum=1)
    commands = t.choice("commands", COMMANDS, COMMANDS[0])
    switching = t.choice("switching", SWITCHING, SWITCHING[0])
    t.finish(known=("bitrate",))
    return ChannelSpec(sample_rate, latency, bitrate, signing, loss=loss, bursty=bursty, commands=commands,
                       switching=switching, **radio)


def _scheduler(t: Table) -> SchedulerSpec:
    kind = t.choice("kind", SCHEDULERS, SchedulerSpec.kind)
    if kind == "edf":
        early = t.boolean("early_wake", True)
        if "lookahead" in t and not early:
            raise t.error("lookahead", "only matters with early_wake = true")
        lookahead = t.number("lookahead", None, unit="s", positive=True) if "lookahead" in t else None
        spec = SchedulerSpec(kind, early, lookahead)
    else:  # stagger always plans early wake-ups; the others never wake a drone early
        spec = SchedulerSpec(kind, early_wake=kind == "stagger")
    t.finish(f"for scheduler '{kind}'", known=("lookahead",) if kind == "edf" else ())
    return spec


def _policy(t: Table) -> PolicySpec:
    kind = t.choice("kind", POLICIES, "intermittent")
    spec = PolicySpec(
        kind=kind,
        arrival_tolerance=t.number("arrival_tolerance", 0.0, minimum=0),
        lost_frames=t.integer("lost_frames", 0, minimum=0),
        on_time=t.number("on_time", None, unit="s", positive=True) if kind == "periodic" else None,
        off_time=t.number("off_time", None, unit="s", positive=True) if kind == "periodic" else None,
        threshold=t.number("threshold", 0.5, positive=True, maximum=1.0) if kind == "event-triggered" else 0.5,
        wake_together=t.boolean("wake_together", True) if kind == "intermittent" else False,
    )
    t.finish(f"for policy '{kind}'")
    return spec


def _axis(t: Table, name: str, sampling: Sampling) -> AxisSpec:
    A = t.array("A", shape=(None, None))
    n = A.shape[0]
    if A.shape == (n, n) and n not in ORDERS:
        raise t.error("A", f"axes of order n = 2, 3 or 4 are supported (state [position, velocity], with "
                           f"actuator states after them, or the paper's 2-state form); this one has n = {n}")
    B = t.array("B", shape=(n,)) if A.shape[0] == A.shape[1] else t.array("B")
    region = _region(t, n)
    try:
        model = AxisModel.build(A, B, t.number("umax"), t.number("dmax"), **region)
    except ModelError as exc:
        raise t.error(_region_key(exc.key, region), exc.message) from None
    component = t.choice("component", COMPONENTS, "none")
    default_drag = max(-float(A[1, 1]), 0.0)  # the velocity's own decay (state [position, velocity, ...])
    drag = t.number("drag", default_drag, unit="1/s", minimum=0)
    k = t.integer("arrival_samples", minimum=1) if "arrival_samples" in t else default_arrival_samples(model, sampling)
    t.finish(known=REGION_KEYS)
    return AxisSpec(name, model, component, drag, _axis_design(t, model, replace(sampling, arrival_samples=k), region))


OFF_TIME_KEPT = {3: 0.25, 4: 0.1}
"""By axis order, the share of an axis's off-time with final plans of one period that
the default ``arrival_samples`` keeps (chosen by measurement in turbulence: README,
"Axes of order 3 and 4")."""


def default_arrival_samples(model: AxisModel, sampling: Sampling) -> int:
    """The default ``arrival_samples`` of an axis: 1 for order 2; for order 3 and 4 the
    largest ``k`` whose design keeps an off-time of at least ``OFF_TIME_KEPT[n]`` times the
    off-time with ``k = 1`` (a plan that arrives within ``k`` sample periods ends the
    on-phase and runs open loop, docs/theory.md Step 5; each period of it costs a period
    of off-time or more). 1 when the design with ``k = 1`` fails (it reports why) or
    needs no feedback."""
    if model.n == 2:
        return 1
    try:
        one = _design(model, replace(sampling, arrival_samples=1)).t_off
    except (ValueError, ArithmeticError, TypeError):  # ModelError is a ValueError
        return 1
    if one is None:
        return 1
    keep = OFF_TIME_KEPT[model.n] * one

    def keeps(k: int) -> bool:
        try:
            t_off = _design(model, replace(sampling, arrival_samples=k)).t_off
        except (ValueError, ArithmeticError, TypeError):
            return False
        return t_off is not None and t_off >= keep

    # The off-time falls by a period per period of final plan (E = A_D(k Ts + 2 latency):
    # docs/theory.md Steps 5 and 6; faster with switches deferred to the ticks, whose C(k Ts)
    # E adds): start from the k of that count.
    k = 1 + int((one - keep) / sampling.period + 1e-9)
    if keeps(k):
        while keeps(k + 1):
            k += 1
        return k
    low, high = 1, k  # keeps(low), not keeps(high): halve the range
    while high - low > 1:
        mid = (low + high) // 2
        low, high = (mid, high) if keeps(mid) else (low, mid)
    return low


def _with_linear(spec: AxisSpec, timing: Timing, policy: PolicySpec, file: str | None) -> AxisSpec:
    """``spec`` with the saturated linear baseline's design at the scenario's clock; an
    :class:`InputError` on ``policy.kind`` when the baseline has no invariant set."""
    if spec.model.n != 2:
        raise InputError(f"the saturated linear baseline is designed for axes of order 2; axis model "
                         f"{spec.name!r} has n = {spec.model.n}", file=file, key="policy.kind")
    try:
        linear = design_linear(spec.model, timing.Ts, bool(timing.delay_ticks), policy.lost_frames)
    except ModelError as exc:
        raise InputError(f"axis {spec.name!r}: {exc.message}", file=file, key="policy.kind") from None
    return replace(spec, linear=linear)


REGION_KEYS = ("alpha", "scales", "limits")
"""The keys of an axis's safe region ``W`` (exactly one of them)."""


def _region(t: Table, n: int) -> dict:
    """The safe-region keys given in the axis table ``t``, as numbers (``alpha``) or
    lists of ``n`` numbers (``scales``, ``limits``; one number stands for all)."""
    region = {}
    for key in REGION_KEYS:
        if key not in t:
            continue
        if key == "alpha" or not isinstance(t.data[key], list):
            region[key] = t.number(key, unit="state units")
        else:
            region[key] = t.array(key, shape=(n,), unit="state units")
    return region


def _region_key(key: str | None, region: dict) -> str | None:
    """The safe-region key the user wrote, for an error the model reports on ``alpha``."""
    if key in REGION_KEYS and key not in region and len(region) == 1:
        return next(iter(region))
    return key


def _axis_design(t: Table, model: AxisModel, sampling: Sampling, region: dict) -> Design:
    """The design of the axis table ``t``; an :class:`InputError` on the key to blame."""
    try:
        return _design(model, sampling)
    except ModelError as exc:
        if exc.key != "sample_rate":
            raise t.error(_region_key(exc.key, region), exc.message) from None
        failure: Exception = exc
    except (ValueError, ArithmeticError, TypeError) as exc:  # the numerics of the design gave up
        failure = exc
    if sampling.arrival_samples > 1 and _designs(model, replace(sampling, arrival_samples=1)):
        raise t.error("arrival_samples", f"final plans of {sampling.arrival_samples} sample periods leave no room "
                                         "in the margins (the arrival set E grows with them, docs/theory.md Step 5; "
                                         "the design works with 1); lower arrival_samples")
    if sampling.deferred and _designs(model, replace(sampling, deferred=False)):
        raise InputError("with commands = 'at-samples' the switches and arrivals deferred to the next sample tick "
                         f"leave no room in the margins of axis {t.path.split('.')[-1]!r} (docs/theory.md section "
                         "5.12); use 'plan' (no margin for it) or raise channel.sample_rate",
                         file=t.file, key="channel.commands")
    blame = _margin_to_blame(model, sampling)
    if blame == "lost_frames":
        raise InputError(f"{sampling.lost_frames} consecutive lost frames are more than the margins can allow "
                         f"for: a plan would run open-loop for {sampling.horizon:g} s and the state could leave "
                         "W (the design works with lost_frames = 0); lower it or raise channel.sample_rate",
                         file=t.file, key="policy.lost_frames")
    if blame == "arrival_tolerance":
        raise InputError(f"an arrival ball of radius {sampling.arrival_tolerance:g} does not fit inside S* "
                         f"of axis {t.path.split('.')[-1]!r} with the sampling margins (the design works "
                         "without it); lower it", file=t.file, key="policy.arrival_tolerance")
    if isinstance(failure, ModelError):
        raise InputError(failure.message, file=t.file, key="channel.sample_rate") from None
    raise t.error(None, f"the offline design cannot be computed for this axis model ({failure}); check A, B, "
                        "umax, dmax and the safe region") from None


def _margin_to_blame(model: AxisModel, sampling: Sampling) -> str | None:
    """``"lost_frames"`` or ``"arrival_tolerance"`` when the design of ``model`` works
    without that margin setting but not with it; ``None`` when the sampling itself fails."""
    if sampling.lost_frames == 0 and sampling.arrival_tolerance == 0:
        return None
    if not _designs(model, replace(sampling, lost_frames=0, arrival_tolerance=0)):
        return None
    return "lost_frames" if _designs(model, replace(sampling, lost_frames=0)) else "arrival_tolerance"


def _designs(model: AxisModel, sampling: Sampling) -> bool:
    """True when the design of ``model`` under ``sampling`` can be computed."""
    try:
        _design(model, sampling)
    except (ValueError, ArithmeticError, TypeError):  # ModelError is a ValueError
        return False
    return True


_DESIGNS: dict = {}


def _design(model: AxisModel, sampling: Sampling) -> Design:
    """The offline design of ``model`` under ``sampling``, computed once per process
    for each distinct pair (a sweep or a sizing study loads the same axes many times;
    a design takes about 0.2 s)."""
    key = (model.A.tobytes(), model.B.tobytes(), model.umax, model.dmax, repr(model.region.describe()),
           sampling)
    found = _DESIGNS.get(key)
    if found is None:
        from .design_cache import cached_design

        found = cached_design(model, sampling)
        if len(_DESIGNS) >= 256:
            _DESIGNS.clear()
        _DESIGNS[key] = found
    return found


def _fleet(t: Table, axes: Mapping[str, AxisSpec]) -> FleetSpec:
    drones = t.integer("drones", minimum=1)
    if drones > MAX_DRONES:
        raise t.error("drones", f"must be at most {MAX_DRONES} (a fleet the engine can index), got {drones}")
    names = t.raw("axes", list(axes))
    if not isinstance(names, list) or not names or not all(isinstance(a, str) for a in names):
        raise t.error("axes", f"must be a non-empty list of axis names from [axes]: {', '.join(axes)}")
    for a in names:
        if a not in axes:
            raise t.error("axes", f"unknown axis model {a!r}; defined in [axes]: {', '.join(axes)}")
    if len(set(names)) != len(names):
        raise t.error("axes", "lists an axis model twice")
    init_t = t.sub("initial_state", {})
    initial: dict[str, Any] = {}
    for a in init_t.names():
        if a not in names:
            raise init_t.error(a, f"is not an axis of the fleet ({', '.join(names)})")
        value = init_t.raw(a)
        n = axes[a].model.n
        if value in ("origin", "random"):
            initial[a] = value
            continue
        fail = lambda msg, a=a: init_t.error(a, msg)  # noqa: E731
        arr = as_array(value, None, fail, "state units")
        if arr.shape == (n,):  # one state for every drone: a read-only view, nothing allocated per drone
            arr = np.broadcast_to(arr, (drones, n))
        elif arr.shape != (drones, n):
            raise fail(f'must be a list of {n} numbers, a list of {drones} such lists, "origin" or '
                       f'"random"; got shape {arr.shape}')
        arr.setflags(write=False)
        initial[a] = arr
    init_t.finish()
    home = DEFAULT_HOME
    if "home" in t:
        home = t.vector("home", 3, unit="degrees, degrees, m", labels="[lat_deg, lon_deg, alt_m]")
        try:
            home = check_home(home)
        except ValueError as exc:
            raise t.error("home", str(exc)) from None
    start = t.choice("start", STARTS, "together")
    if start == "staggered" and not any(_at_origin(initial.get(a, "origin")) for a in names):
        raise t.error("start", "'staggered' starts the axes at the origin in their off-phase, and no axis of the "
                               "fleet starts there (initial_state): remove it")
    t.finish()
    return FleetSpec(drones, tuple(names), initial, home, start)


def _at_origin(value) -> bool:
    """Whether an ``initial_state`` value puts some drone's axis at the origin."""
    if isinstance(value, str):
        return value == "origin"
    return bool(np.any(np.all(np.asarray(value) == 0.0, axis=-1)))


def _wind(t: Table, dt: float, file: str | None) -> dict:
    from .wind import wind_config

    table = dict(t.data)
    model = table.get("model", "none")
    t.raw("model", "none")
    if model == "worst-case":
        if "beyond_dmax" in t:  # it would have no effect: refuse, never ignore
            raise t.error("beyond_dmax", "has no effect with wind model 'worst-case' (the adversary's "
                                         "|d| is dmax, never beyond): remove it")
        t.finish("for wind model 'worst-case' (it takes no parameters)")
        return {"model": "worst-case"}
    try:
        wind_config({"model": model, **{k: v for k, v in table.items() if k != "model"}}, dt=dt)
    except InputError as exc:
        raise InputError(exc.message, file=file, key=exc.key) from None
    table.setdefault("model", model)
    return table
