"""The simulation engine: one clock, every axis of every drone in arrays.

The engine owns time; nothing else keeps it. The run is a sequence of sample ticks
(every ``1/sample_rate`` s, a whole number of steps ``dt``, on one fleet-wide
grid), and each tick runs the named phases of :mod:`fleet_sim.phases` over the one
:class:`~fleet_sim.state.FleetState`:

1. the link policy switches axes on and off (a drone's link is on while any of
   its axes is);
2. plans computed one tick ago take effect (when a command needs a tick: latency or
   a shared channel);
3. the drones whose link is on ask for a sample; on an unconstrained channel each
   of them gets one, on a shared channel (:mod:`fleet_sim.channel`) the scheduler
   (:mod:`fleet_sim.scheduler`) grants the samples that fit in the tick's airtime.
   A link that switches on waits at most one sample period for its first tick,
   which the design's reaction time allows for;
4. a granted drone sends one telemetry frame (all its axes); the ground station,
   which only knows the last received sample, plans each on-axis's min-max
   time-optimal control from it (first-arc sign, switch time, arrival time) and
   sends the command. A drone without a fresh sample (no slot, or a lost frame)
   keeps its last plan: the ground station still sends that plan's switch and
   arrival commands, and the axis stays on (``u = 0`` once the plan has arrived)
   until a sample comes;
5. deadlines: a drone misses its deadline when no good sample came by the last
   tick at which one keeps the design's guarantee (its last good sample, or the
   moment its link switched on, plus ``1 + lost_frames`` sample periods); each such
   episode is one deadline miss, with its delay until the next good sample;
6. the wind gives the disturbance ``d = drag * wind`` of each axis (in full where
   ``|d| > dmax`` with ``[wind] beyond_dmax = "apply"``, the default, or clipped to
   ``±dmax`` with ``"clip"``; the steps beyond ``dmax`` are counted either way), and
   the dynamics advance exactly, splitting a step where the plan switches the
   control or where the worst-case adversary switches. An on-phase whose plan
   arrives at the origin before the next sample ends at the planned arrival
   instant, and the policy's off-time starts there.

Then every observer sees the tick (:class:`TickView`). Every frame passes through
the :class:`~fleet_sim.ledger.Ledger` once. On an unconstrained channel without
frame loss or a frame log, the drones are independent: :mod:`fleet_sim.fused` runs
the same phases tick by tick for blocks of ticks in one compiled pass, with the
same results (for fleets of 2-state axes: its planner is the compiled order-2 one).

Axes of order 2, 3 and 4 share the arrays (:mod:`fleet_sim.state`): an axis's plan is
``n`` bang-bang arcs, and the worst-case adversary of an off-phase flips at most
``n - 1`` times.

The ground station knows which plan each drone runs, also after a lost command
(autopilots report their active target; that report is not simulated).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import Callable, NamedTuple

import numpy as np
import pandas as pd

from policies.continuous import Continuous
from policies.event_triggered import EventTriggered
from policies.intermittent import Intermittent
from policies.link import LinkPolicy
from policies.periodic import Periodic
from policies.sets import _abs_exp_parts
from policies.time_optimal import ORDERS, MinMaxFeedback, PlanTable

from . import mavlink, phases
from .channel import Channel
from .errors import InputError
from .kernels import AT_SAMPLES, ENTER_TOL, EXACT, PLAN
from .ledger import Ledger
from .loss import GilbertElliott
from .records import GaugeHistogram, IntervalLog, LinkLog, MissLog, Record, Recorder
from .scenario import Scenario
from .scheduler import make_scheduler
from .state import NED, FleetState, axis_table, start_off

__all__ = ["Engine", "RunResult", "TickView", "make_policy"]


def make_policy(scenario: Scenario, t_off: np.ndarray, drone_of: np.ndarray) -> LinkPolicy:
    """The scenario's link policy over the flattened axes."""
    spec = scenario.policy
    n = t_off.shape[0]
    if spec.kind == "intermittent":
        return Intermittent(t_off)
    if spec.kind in ("continuous", "continuous-linear"):
        return Continuous(n)
    if spec.kind == "periodic":
        period = spec.on_time + spec.off_time
        drones = scenario.fleet.drones
        return Periodic(spec.on_time, spec.off_time, phase=drone_of * period / drones)
    return EventTriggered(spec.threshold, n)


class TickView(NamedTuple):
    """What an observer sees after a tick: the clock, the fleet state (do not change it),
    the grants of the tick, and the engine for its constants (``tab``, ``scenario``)."""

    clock: phases.Clock
    state: FleetState
    grants: phases.Grants | None
    engine: "Engine"


Observer = Callable[[TickView], None]


@dataclass
class RunResult:
    """Everything a run produced, as plain arrays and tables (no plotting here).

    Times in s; ``gauge`` values are ``W``-gauges (``||x||/alpha`` for a ball).
    ``trajectories`` maps an axis row to its recorded states (rows, M) at
    ``trajectory_time`` (``M`` the largest axis order of the fleet; ``nan`` beyond the
    axis's own order); ``inputs`` holds the recorded control, disturbance and
    phase of the same rows (see :class:`fleet_sim.records.Recorder`).
    """

    scenario: Scenario
    seed: int
    axis_names: list[str]
    drone_of: np.ndarray
    slot_of: np.ndarray
    intervals: pd.DataFrame  # drone, axis, phase ("on"/"off"), start, end (s)
    link_intervals: list[tuple[int, float, float]]
    per_axis: dict[str, np.ndarray]
    per_drone: dict[str, np.ndarray]
    totals: dict[str, float]
    trajectories: dict[int, np.ndarray]
    trajectory_time: np.ndarray
    gauge_hist: np.ndarray
    gauge_edges: np.ndarray
    frames: dict[str, int] = field(default_factory=dict)
    frame_bytes: dict[str, int] = field(default_factory=dict)
    lost: dict[str, int] = field(default_factory=dict)
    channel: dict = field(default_factory=dict)
    inputs: dict[str, np.ndarray] = field(default_factory=dict)


class Engine:
    """Simulates one scenario.

    Parameters
    ----------
    scenario : Scenario
    seed : int, optional
        Overrides the scenario's seed.
    tlog : TlogWriter-like, optional
        Receives every frame (``write(t_s, frame)``).
    record : Record, optional
        Which drones' time series are kept, and how densely (default: the first 3).
    observers : sequence of callables, optional
        Each is called with a :class:`TickView` after every tick.
    fused : bool, optional
        Run independent drones in the compiled pass of :mod:`fleet_sim.fused` where
        the scenario allows (default); ``False`` runs tick by tick (the same results).
    threads : bool, optional
        Use all cores in the compiled kernels (default).
    """

    def __init__(self, scenario: Scenario, seed: int | None = None, tlog=None, record: Record | None = None,
                 observers=(), fused: bool = True, threads: bool = True):
        self.sc = scenario
        self.seed = scenario.seed if seed is None else seed
        fleet = scenario.fleet
        self.names = list(fleet.axes)
        specs = [scenario.axes[a] for a in self.names]
        for spec in specs:
            if spec.model.n not in ORDERS:
                raise InputError(
                    f"the engine simulates axes of order n = 2, 3 or 4; axis model {spec.name!r} has n = "
                    f"{spec.model.n}", file=scenario.file, key=f"axes.{spec.name}.A")
        D, S = fleet.drones, len(specs)
        self.D, self.S, self.N = D, S, D * S
        self.M = max(spec.model.n for spec in specs)  # states per axis row (the largest order)
        self.dt = scenario.dt
        seeds = np.random.SeedSequence(self.seed).spawn(3)
        self.rng_wind, self.rng_init, self.rng_channel = (np.random.default_rng(s) for s in seeds)
        self.period_steps = scenario.timing.tick_steps
        self.Ts = scenario.timing.Ts
        self.delay_ticks = scenario.timing.delay_ticks  # ticks until a command acts

        self.mode = {"exact": EXACT, "at-samples": AT_SAMPLES, "plan": PLAN}[scenario.channel.commands]
        # the drones switch their links themselves; only early wake-ups are commanded
        self.onboard = scenario.channel.switching == "onboard"
        # the saturated linear baseline: per slot its design (gain, Lyapunov matrix, invariant level)
        self.linear = [s.linear for s in specs] if scenario.policy.kind == "continuous-linear" else None
        self.feedback = [MinMaxFeedback(s.model) for s in specs]
        self.planner = PlanTable(self.feedback)
        # the nominal plans of the final stretch: the same solver with the full umax (d = 0 assumed)
        self.nominal = PlanTable([MinMaxFeedback(replace(s.model, dmax=0.0)) for s in specs])
        drone_of = np.repeat(np.arange(D), S)
        t_off = np.asarray([np.inf if s.design.t_off is None else s.design.t_off for s in specs])[
            np.tile(np.arange(S), D)]
        self.policy = make_policy(scenario, t_off, drone_of)
        self.rule = self.policy.rule()
        self.tab, self.batch = axis_table(scenario, self.names, np.arange(S), self.rule, self.Ts,
                                          [_worst_case(s) for s in specs])
        self.drone_of, self.slot_of = self.tab.drone_of, self.tab.slot_of
        self.component = [s.component for s in specs]
        self.ned_slots = _frame_slots(self.component)
        self.tlog = tlog
        self.signed = scenario.channel.signing
        key = _signing_key(scenario.name, self.seed) if self.signed else None
        self.mav = mavlink.MavlinkFleet(D, signing_key=key) if tlog is not None else None
        sig = mavlink.SIGNATURE_LEN if self.signed else 0
        self.frame_len = {  # bytes of the frames whose length does not depend on the values
            "SET_POSITION_TARGET_LOCAL_NED": mavlink.COMMAND_LEN + sig,
            "COMMAND_LONG": mavlink.COMMAND_LONG_LEN + sig,
            "COMMAND_ACK": mavlink.COMMAND_ACK_LEN + sig,
            "HEARTBEAT": mavlink.HEARTBEAT_LEN + sig,
        }
        # heartbeats at 1 Hz, system i (0: ground station, d + 1: drone d) at i / (D + 1) s past the second
        self.hb_phase = np.arange(D + 1) / (D + 1)
        self.record = Record() if record is None else record
        self.observers = list(observers)
        self.threads = threads
        self.worst = scenario.wind.get("model") == "worst-case"
        from .wind import beyond_dmax

        self.clip = beyond_dmax(scenario.wind) == "clip"  # else the wind's d acts in full beyond dmax
        self.together = scenario.policy.wake_together
        self.loss = scenario.channel.loss
        self.lossy = scenario.channel.lossy  # independent or Gilbert-Elliott loss: frames can be lost
        self.slack = (1 + scenario.policy.lost_frames) * self.Ts  # a sample is due at the latest this long after
        # final plans longer than a period send some of their commands in later ticks (phases.plan)
        self.long_finals = bool(np.any(self.tab.final_span > 1.5 * self.Ts))
        # the compiled pass plans through the order-2 kernel: fleets with an axis of higher order run tick by tick
        self.fused = (fused and not scenario.channel.constrained and not self.lossy and tlog is None
                      and self.linear is None and self.M == 2)

    # ------------------------------------------------------------------ setup
    def _initial_states(self) -> np.ndarray:
        """Every axis's initial state (N, M), zero beyond its order."""
        x = np.zeros((self.N, self.M))
        for slot, name in enumerate(self.names):
            rows = np.flatnonzero(self.slot_of == slot)
            n = self.sc.axes[name].model.n
            value = self.sc.fleet.initial_state.get(name, "origin")
            if isinstance(value, str) and value == "random":
                x[rows, :n] = self._random_in_S_star(slot, rows.size)
            elif not isinstance(value, str):
                x[rows, :n] = value
        return x

    def _random_in_S_star(self, slot: int, count: int) -> np.ndarray:
        """``count`` states (count, n) drawn uniformly from ``S*_used`` of axis model ``slot``."""
        spec = self.sc.axes[self.names[slot]]
        fb = self.feedback[slot]
        n = spec.model.n
        half = spec.design.support_S_star(np.eye(n))  # bounding box of S*
        out = np.empty((0, n))
        while out.shape[0] < count:
            cand = self.rng_init.uniform(-half, half, size=(max(64, 4 * count), n))
            keep = fb.min_time(cand) <= spec.design.t_max_used
            if self.linear is not None:  # and in the linear baseline's invariant set
                keep &= self.linear[slot].inside(cand)
            out = np.concatenate([out, cand[keep]])
        return out[:count]

    def _entered(self, x: np.ndarray) -> np.ndarray:
        """Axes whose states ``x`` (N, M) lie in their safe target: ``S*_used`` (``t* <=
        t_max_used``), or the linear baseline's invariant set."""
        if self.linear is None:
            return self.planner.plan(self.tab.model_of, x).t_go <= self.tab.t_max_used * (1 + ENTER_TOL)
        out = np.empty(x.shape[0], dtype=bool)
        for slot, lin in enumerate(self.linear):
            rows = self.slot_of == slot
            out[rows] = lin.inside(x[rows, :lin.model.n])
        return out

    def linear_plans(self, rows: np.ndarray, x_plan: np.ndarray, x_now: np.ndarray):
        """The saturated linear law's plans of the axes ``rows``: ``u = sat(-K x_plan,
        umax)`` from the states ``x_plan`` (k, M) the commands act on, as
        ``(u / umax, inf, inf)`` (a level held until the next command); an axis whose
        sampled state ``x_now`` (k, M) is in the invariant set has entered it."""
        level = np.empty(rows.size)
        slots = self.slot_of[rows]
        for slot, lin in enumerate(self.linear):
            mine = slots == slot
            n = lin.model.n
            level[mine] = lin.control(x_plan[mine, :n]) / lin.model.umax
            self.st.entered[rows[mine & lin.inside(x_now[:, :n])]] = True
        never = np.full(rows.size, np.inf)
        return level, never, never.copy()

    def _gauge(self, x: np.ndarray) -> np.ndarray:
        """W-gauge of states ``x`` (N, M) through each axis model's region."""
        g = np.empty(self.N)
        for slot, name in enumerate(self.names):
            rows = self.slot_of == slot
            model = self.sc.axes[name].model
            g[rows] = model.region.gauge(x[rows, :model.n])
        return g

    # --------------------------------------------------------------- helpers
    def axis_rows(self, drones: np.ndarray) -> np.ndarray:
        """Rows of every axis of ``drones`` (axes are stored drone by drone)."""
        return (drones[:, None] * self.S + np.arange(self.S)).ravel()

    def plan_axes(self, rows: np.ndarray, x: np.ndarray):
        """Min-max plans (a :class:`policies.time_optimal.Plan` of (k,) arrays, relative s)
        of the axes ``rows`` from their states ``x`` (k, M)."""
        return self.planner.plan(self.tab.model_of[rows], x)

    def nominal_axes(self, rows: np.ndarray, x: np.ndarray, width: int):
        """Nominal time-optimal plans (bang-bang with ``|u| = umax``, ``d = 0`` assumed) of the
        axes ``rows`` from their states ``x`` (k, M), the candidates for the final plan of an
        on-phase (docs/theory.md Step 5): ``(sign, switches, t_go)``, (k,), (k, width) and (k,)
        relative s. Only an axis whose on-phase can end at an arrival (an off-time, the
        link policy's ``off_time > 0``) gets one; the others ``t_go = inf`` (never final)."""
        k = rows.size
        sign, switches, t_go = np.zeros(k), np.full((k, width), np.inf), np.full(k, np.inf)
        ends = np.flatnonzero(self.tab.off_time[rows] > 0)
        if ends.size:
            q = self.nominal.plan(self.tab.model_of[rows[ends]], x[ends])
            sign[ends], switches[ends], t_go[ends] = q.sign, q.switches, q.t_go
        return sign, switches, t_go

    def frame_fields(self, x_rows: np.ndarray, drones: int):
        """LOCAL_POSITION_NED position/velocity (k, 3) of ``drones`` drones from their axes'
        states (k S, M), as the frame carries them (float32): an axis's first two state
        components (its position and velocity; an actuator state stays onboard)."""
        pos = np.zeros((drones, 3))
        vel = np.zeros((drones, 3))
        xs = x_rows.reshape(drones, self.S, self.M)
        for slot, f in enumerate(self.ned_slots):
            if f >= 0:
                pos[:, f] = xs[:, slot, 0]
                vel[:, f] = xs[:, slot, 1]
        return pos.astype(np.float32).astype(float), vel.astype(np.float32).astype(float)

    def wind_block(self, k0: int, n_steps: int) -> np.ndarray:
        """Wind velocity (n_steps, drones, 3), m/s NED, for the steps from ``k0`` (a dummy
        under the worst-case adversary, which needs none)."""
        if self.worst:
            return np.zeros((1, 1, 3))
        return self.wind.sample_block(k0 * self.dt, n_steps)

    # ------------------------------------------------------------------- run
    def run(self, progress=None) -> RunResult:
        """Simulate the whole scenario; ``progress(k, steps)`` is called now and then.

        ``self.timing`` gets the wall time (s) spent planning, making wind and
        advancing the dynamics (the rest is bookkeeping).
        """
        self.timing = {"plan": 0.0, "wind": 0.0, "dynamics": 0.0}
        sc, N, D = self.sc, self.N, self.D
        steps, m = sc.steps, self.period_steps
        self.wind = None
        if not self.worst:
            from .wind import make_wind

            self.wind = make_wind(sc.wind, drones=D, dt=self.dt, rng=self.rng_wind)
        x0 = self._initial_states()
        self.st = st = FleetState.initial(self.batch.to_eigen(x0), D)
        st.entered[:] = self._entered(x0)
        st.gauge[:] = self._gauge(x0)
        if sc.fleet.start == "staggered":  # the axes at the origin off, drone d's first off-phase (d + 1) / D of
            rows = np.flatnonzero(np.all(x0 == 0.0, axis=1))  # the longest from the origin (Design.t_off_origin)
            longest = np.asarray([np.inf if d.t_off_origin is None else d.t_off_origin
                                  for d in (sc.axes[a].design for a in self.names)])[self.slot_of]
            start_off(st, rows, longest[rows] * (self.drone_of[rows] + 1) / D)
        self.intervals, self.links, self.misses = IntervalLog(), LinkLog(), MissLog(D)
        self.gauges = GaugeHistogram()
        self.early_wakes = np.zeros(D, dtype=np.int64)
        self.recorder = Recorder(self.record, self.drone_of, steps, self.dt, self.tab.order)
        self.recorder.start(x0, st.on)
        ticks = -(-steps // m)
        L = self.frame_len
        self.chan = chan = Channel(sc.channel, D, self.Ts, L["SET_POSITION_TARGET_LOCAL_NED"], ticks)
        log = None
        if self.mav is not None:
            from .ledger import FrameLog

            log = FrameLog(self.mav, self.tlog, self)
        self.ledger = Ledger(D, chan, L, log, self.hb_phase, slack=sc.policy.lost_frames)
        # each drone's Gilbert-Elliott chain (fleet_sim.loss), or None
        self.loss_chain = None if sc.channel.bursty is None else GilbertElliott(sc.channel.bursty, D, self.seed)
        self.scheduler = None
        self.samples_per_tick = None
        if chan.constrained:
            longest = mavlink.TELEMETRY_MAX_LEN + (mavlink.SIGNATURE_LEN if self.signed else 0)
            self.samples_per_tick = chan.fit(np.arange(D), np.full(D, float(longest)))
            # a tdma slot also holds the switch and arrival commands its sample may bring,
            # next to a tick's share of the heartbeats
            beats = math.ceil((D + 1) * self.Ts) * (L["HEARTBEAT"] + sc.channel.packet_overhead)
            slots = chan.slots(longest, 3 if self.mode == EXACT else 1, beats)
            on_time = 0.5 * max(sc.axes[a].design.t_max_used for a in self.names)  # a prior: how long a drone is on
            self.scheduler = make_scheduler(sc.scheduler, D, slots, lookahead=self.Ts, Ts=self.Ts,
                                            slack=1 + sc.policy.lost_frames, on_time=on_time)
        # every drone that asks gets a good sample: no stale plans, no deadline to miss
        self.everyone = self.scheduler is None and not self.lossy
        if self.fused:
            from .fused import run_fused

            run_fused(self, progress)
        else:
            for clock in phases.ticks(steps, m, self.dt):
                self.tick(clock)
                if progress is not None:
                    progress(clock.k0 + clock.n_steps, steps)
        self._finish()
        return self._result()

    def tick(self, clock: phases.Clock) -> None:
        """One sample tick: the phases in their order, then the observers."""
        phases.wake_and_sleep(self, clock)
        previous = phases.apply_commands(self, clock)
        grants = phases.schedule(self, clock)
        phases.plan(self, clock, grants, previous)
        phases.track_deadlines(self, clock, grants)
        phases.integrate(self, clock)
        self.ledger.after_tick(clock.t0, clock.t1, self.Ts)
        self.observe(clock, grants)

    def observe(self, clock: phases.Clock, grants: phases.Grants | None) -> None:
        """Show the tick to every observer."""
        if self.observers:
            view = TickView(clock, self.st, grants, self)
            for o in self.observers:
                o(view)

    def _finish(self) -> None:
        st = self.st
        t_end = self.sc.steps * self.dt
        self.ledger.finish()
        open_miss = np.flatnonzero(~np.isnan(st.miss_from))
        if open_miss.size:
            self.misses.end(open_miss, t_end, st.miss_from)
        rows = np.flatnonzero(st.on)
        self.intervals.add(rows, True, phases.on_phase_starts(st, rows), np.full(rows.size, t_end))
        rows = np.flatnonzero(~st.on)
        running = rows[~np.isnan(st.on_from[rows])]  # on-phases their final plans end (or would end) here
        ends = np.minimum(st.phase_start, t_end)
        self.intervals.add(running, True, phases.on_phase_starts(st, running), ends[running])
        self.intervals.add(rows, False, ends[rows], np.full(rows.size, t_end))
        still = np.flatnonzero(st.link_on)
        self.links.add(still, st.link_start[still], np.full(still.size, t_end))

    def _result(self) -> RunResult:
        sc, D, st = self.sc, self.D, self.st
        dur = sc.steps * sc.dt
        link_drone, link_a, link_b = self.links.arrays()
        link_time = np.bincount(link_drone, weights=link_b - link_a, minlength=D)
        link_intervals = list(zip(link_drone.tolist(), link_a.tolist(), link_b.tolist()))
        frames, frame_bytes, lost = self.ledger.per_type()
        chan = self.chan
        tx_time, rx_time = chan.tx_air * chan.byte_time, chan.rx_air * chan.byte_time
        if chan.constrained:
            energy = sc.energy.tx_power * tx_time + sc.energy.rx_power * rx_time
        else:  # no airtime without a bitrate: the transmitter for the whole link-on time
            energy = link_time * sc.energy.tx_power
        traffic = self.ledger.per_drone()
        m = self.misses
        per_drone = {"comm_time": link_time, "samples": traffic["samples"],
                     "messages": traffic["messages"], "bytes": traffic["bytes"],
                     "energy": energy, "tx_airtime": tx_time, "rx_airtime": rx_time,
                     "deadline_misses": m.count.copy(), "miss_delay": m.delay.copy(),
                     "max_miss_delay": m.longest.copy(), "early_wakes": self.early_wakes.copy(),
                     "lost_frames": traffic["lost_frames"], **self.ledger.burst_columns()}
        channel = {
            "constrained": chan.constrained, "budget_bytes": chan.budget, "byte_time": chan.byte_time,
            "air_bytes": chan.air_total, "overhead_bytes": chan.overhead, "utilisation": chan.utilisation,
            "backlog_ticks": chan.backlog_ticks, "Ts": self.Ts, "samples_per_tick": self.samples_per_tick,
            "delay_hist": chan.delay_hist, "delay_mean": chan.delay_sum / chan.delay_count
            if chan.delay_count else None, "delay_max": chan.delay_max if chan.delay_count else None,
            "delay_quantiles": {q: chan.delay_quantile(q) for q in (0.5, 0.95, 0.99)},
            "miss_delays": m.delays(), "drones_on": chan.drones_on, "granted": chan.granted,
            "lost_bytes": self.ledger.lost_bytes,
            "loss_bursts": self.ledger.bursts.summary(),
        }
        per_axis = {
            "excursions": st.excursions, "time_outside": st.time_outside,
            "worst_excess": st.worst_excess, "max_gauge": st.max_gauge,
            "control_effort": st.effort, "beyond_dmax_steps": st.beyond,
            "entered_S_star": st.entered.copy(),
        }
        rec = self.recorder
        n = rec.count
        return RunResult(
            scenario=sc, seed=self.seed, axis_names=self.names, drone_of=self.drone_of,
            slot_of=self.slot_of, intervals=self.intervals.table(self.drone_of, self.slot_of, self.names),
            link_intervals=link_intervals, per_axis=per_axis, per_drone=per_drone,
            totals={"duration": dur, "outside_X0": np.flatnonzero(st.gone).tolist()},
            trajectories=rec.trajectories(), trajectory_time=rec.times(),
            gauge_hist=self.gauges.counts, gauge_edges=self.gauges.edges,
            frames=frames, frame_bytes=frame_bytes, lost=lost, channel=channel,
            inputs={"rows": rec.rows, "u": rec.arrays.u[:n], "d": rec.arrays.d[:n], "on": rec.arrays.on[:n]},
        )


def _worst_case(spec) -> tuple[float, tuple[float, ...]]:
    """Off-phase adversary ``d(s) = dmax sign(eta' e^{A (t_c - s)} B)`` of an axis model:
    its sign at ``s = 0`` and the instants (s, ascending) where it flips, at most
    ``n - 1`` (``inf``: never). With ``c = eta' P`` (``P^-1 B = 1``) the switching function
    is ``g(tau) = sum_i c_i e^{lam_i tau}`` at ``tau = t_c - s``; it flips at its zeros in
    ``(0, t_c)`` (closed form for n = 2, isolated exactly for n >= 3)."""
    d = spec.design
    if d.t_contact is None:
        return 0.0, (np.inf,)
    c = d.eta_contact @ spec.model.P
    lam = spec.model.lam
    sign0 = 1.0 if float(np.exp(lam * d.t_contact) @ c) >= 0 else -1.0  # g(t_c) at s = 0
    if spec.model.n == 2:
        with np.errstate(divide="ignore", invalid="ignore"):
            tau0 = math.log(-c[1] / c[0]) / (lam[0] - lam[1]) if c[0] * c[1] < 0 else -1.0
        return sign0, (d.t_contact - tau0 if 0 < tau0 < d.t_contact else np.inf,)
    zeros = _abs_exp_parts(c, -lam, d.t_contact)[1]  # g's zeros (rates -lam), nan in unused slots
    flips = sorted(d.t_contact - float(z) for z in zeros if 0 < z < d.t_contact)  # nan fails the test
    return sign0, tuple(flips) or (np.inf,)


def _frame_slots(component) -> list[int]:
    """NED field (0, 1, 2) that carries each axis slot in LOCAL_POSITION_NED."""
    used = [NED[c] for c in component if c in NED]
    free = [i for i in range(3) if i not in used]
    slots = []
    for c in component:
        if c in NED:
            slots.append(NED[c])
        elif free:
            slots.append(free.pop(0))
        else:
            slots.append(-1)
    return slots


def _signing_key(name: str, seed: int) -> bytes:
    """The simulation's 32-byte MAVLink 2 signing key, from the scenario name and seed."""
    import hashlib

    return hashlib.sha256(f"fleet-sim signing key: {name} / {seed}".encode()).digest()
