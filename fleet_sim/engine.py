"""The simulation engine: one clock, every axis of every drone in arrays.

Per step ``[t, t + dt)`` (the engine owns ``t``; nothing else keeps time):

1. the link policy switches axes on and off (a drone's link is on while any of
   its axes is on);
2. at every sample tick (every ``1/sample_rate`` s on one fleet-wide grid) the
   drones whose link is on ask for a sample; on an unconstrained channel each of
   them gets one, on a shared channel (:mod:`fleet_sim.channel`) the scheduler
   (:mod:`fleet_sim.scheduler`) grants the samples that fit in the tick's
   airtime. A link that switches on waits at most one sample period for its
   first tick, which the design's reaction time allows for. A granted drone sends
   one telemetry frame (all its axes); the ground station, which only knows the
   last received sample, plans each on-axis's min-max time-optimal control from it
   (first-arc sign, switch time, arrival time) and sends the command. A drone
   without a fresh sample (no slot, or a lost frame) keeps its last plan: the
   ground station still sends that plan's switch and arrival commands, and the
   axis stays on (``u = 0`` once the plan has arrived) until a sample comes;
3. the wind gives the disturbance ``d`` of each axis (bounded by ``dmax``);
4. the dynamics advance exactly, splitting the step where the plan switches the
   control or where the worst-case adversary switches;
5. an on-phase whose plan arrives at the origin before the next sample ends at
   the planned arrival instant, and the policy's off-time starts there;
6. metrics accumulate.

The ground station knows which plan each drone runs, also after a lost command
(autopilots report their active target; that report is not simulated).

A drone misses its deadline when no good sample came by the last tick at which
one keeps the design's guarantee (its last good sample, or the moment its link
switched on, plus ``1 + lost_frames`` sample periods); each such episode is one
deadline miss, with its delay until the next good sample.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from policies.continuous import Continuous
from policies.event_triggered import EventTriggered
from policies.intermittent import Intermittent
from policies.link import LinkPolicy
from policies.periodic import Periodic
from policies.time_optimal import MinMaxFeedback, PlanTable

from . import mavlink
from .channel import Channel
from .dynamics import AxisBatch, psi
from .scheduler import Requests, make_scheduler
from .kernels import (ENTER_TOL, count_gauges, estimate_d, install_plans, integrate_tick, link_changes, predict,
                      settle_plans, wake_rows, waking_axes)
from .errors import InputError
from .scenario import Scenario

__all__ = ["Engine", "RunResult", "make_policy"]

_NED = {"north": 0, "east": 1, "down": 2}


def make_policy(scenario: Scenario, t_off: np.ndarray, drone_of: np.ndarray) -> LinkPolicy:
    """The scenario's link policy over the flattened axes."""
    spec = scenario.policy
    n = t_off.shape[0]
    if spec.kind == "intermittent":
        return Intermittent(t_off)
    if spec.kind == "continuous":
        return Continuous(n)
    if spec.kind == "periodic":
        period = spec.on_time + spec.off_time
        drones = scenario.fleet.drones
        return Periodic(spec.on_time, spec.off_time, phase=drone_of * period / drones)
    return EventTriggered(spec.threshold, n)


@dataclass
class RunResult:
    """Everything a run produced, as plain arrays and tables (no plotting here).

    Times in s; ``gauge`` values are ``W``-gauges (``||x||/alpha`` for a ball).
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


class Engine:
    """Simulates one scenario.

    Parameters
    ----------
    scenario : Scenario
    seed : int, optional
        Overrides the scenario's seed.
    tlog : TlogWriter-like, optional
        Receives every frame (``write(t_s, frame)``).
    record_drones : int
        How many drones (the first ones) get full state trajectories recorded.
    """

    def __init__(self, scenario: Scenario, seed: int | None = None, tlog=None, record_drones: int = 3):
        self.sc = scenario
        self.seed = scenario.seed if seed is None else seed
        fleet = scenario.fleet
        self.names = list(fleet.axes)
        specs = [scenario.axes[a] for a in self.names]
        for spec in specs:
            if spec.model.n != 2:
                raise InputError(
                    f"the engine simulates axes of order n = 2; axis model {spec.name!r} has n = "
                    f"{spec.model.n}", file=scenario.file, key=f"axes.{spec.name}.A")
        D, S = fleet.drones, len(specs)
        self.D, self.S, self.N = D, S, D * S
        self.dt = scenario.dt
        self.drone_of = np.repeat(np.arange(D), S)
        self.slot_of = np.tile(np.arange(S), D)
        seeds = np.random.SeedSequence(self.seed).spawn(3)
        self.rng_wind, self.rng_init, self.rng_channel = (np.random.default_rng(s) for s in seeds)

        def per_axis(values):
            return np.asarray(values)[self.slot_of]

        self.feedback = [MinMaxFeedback(s.model) for s in specs]
        self.planner = PlanTable(self.feedback)
        self.batch = AxisBatch(per_axis([s.model.lam for s in specs]), per_axis([s.model.P for s in specs]),
                               per_axis([s.model.P_inv for s in specs]), self.dt)
        self.umax = per_axis([s.model.umax for s in specs])
        self.dmax = per_axis([s.model.dmax for s in specs])
        self.t_max_used = per_axis([s.design.t_max_used for s in specs])
        t_off = per_axis([np.inf if s.design.t_off is None else s.design.t_off for s in specs])
        self.drag = per_axis([s.drag for s in specs])
        self._region_setup(specs)
        self._worst_case_setup(specs)
        self.policy = make_policy(scenario, t_off, self.drone_of)
        self.period_steps = int(round(1.0 / (scenario.channel.sample_rate * self.dt)))
        self.Ts = self.period_steps * self.dt
        self.e_Ts = np.exp(self.batch.lam * self.Ts)  # (N, 2): for the ground station's prediction
        self.psi_Ts = psi(self.batch.lam, self.Ts)
        self.psi_Ts_sq = np.sum(self.psi_Ts * self.psi_Ts, 1)
        # Telemetry up and the command down take 2 latency <= one sample period (the
        # scenario checks it), with their airtime on a shared channel: a command then
        # acts at the next sample tick.
        self.delay_ticks = 1 if scenario.channel.latency > 0 or scenario.channel.constrained else 0
        self.component = [s.component for s in specs]
        self._ned_slots = self._frame_slots()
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
        self.record_drones = min(record_drones, D)
        self.rec_rows = np.flatnonzero(self.drone_of < self.record_drones)
        self.rec_slot = np.full(self.N, -1, dtype=np.int64)
        self.rec_slot[self.rec_rows] = np.arange(self.rec_rows.size)

    # ------------------------------------------------------------------ setup
    def _region_setup(self, specs) -> None:
        kinds = [s.model.region.kind for s in specs]
        self.box_axis = np.array([k == "box" for k in kinds])[self.slot_of]
        inv = []
        for s in specs:
            r = s.model.region
            inv.append(1.0 / (r.limits if r.kind == "box" else r.scales))
        self.inv_scale = np.asarray(inv)[self.slot_of]  # (N, 2)

    def _worst_case_setup(self, specs) -> None:
        """Off-phase adversary ``d(s) = dmax sign(eta' e^{A (t_c - s)} B)``: its sign
        at ``s = 0`` and the instant it flips (at most once for n = 2)."""
        sign0, flip = [], []
        for s in specs:
            d = s.design
            if d.t_contact is None:
                sign0.append(0.0)
                flip.append(np.inf)
                continue
            c = d.eta_contact @ s.model.P
            lam = s.model.lam
            sign0.append(1.0 if float(np.exp(lam * d.t_contact) @ c) >= 0 else -1.0)  # g(t_c) at s = 0
            with np.errstate(divide="ignore", invalid="ignore"):
                tau0 = math.log(-c[1] / c[0]) / (lam[0] - lam[1]) if c[0] * c[1] < 0 else -1.0
            flip.append(d.t_contact - tau0 if 0 < tau0 < d.t_contact else np.inf)
        self.wc_sign0 = np.asarray(sign0)[self.slot_of]
        self.wc_flip = np.asarray(flip)[self.slot_of]

    def _frame_slots(self) -> list[int]:
        """NED field (0, 1, 2) that carries each axis slot in LOCAL_POSITION_NED."""
        used = [_NED[c] for c in self.component if c in _NED]
        free = [i for i in range(3) if i not in used]
        slots = []
        for c in self.component:
            if c in _NED:
                slots.append(_NED[c])
            elif free:
                slots.append(free.pop(0))
            else:
                slots.append(-1)
        return slots

    def _initial_states(self) -> np.ndarray:
        x = np.zeros((self.N, 2))
        for slot, name in enumerate(self.names):
            rows = np.flatnonzero(self.slot_of == slot)
            value = self.sc.fleet.initial_state.get(name, "origin")
            if isinstance(value, str) and value == "random":
                x[rows] = self._random_in_S_star(slot, rows.size)
            elif not isinstance(value, str):
                x[rows] = value
        return x

    def _random_in_S_star(self, slot: int, count: int) -> np.ndarray:
        spec = self.sc.axes[self.names[slot]]
        fb = self.feedback[slot]
        half = spec.design.support_S_star(np.eye(2))  # bounding box of S*
        out = np.empty((0, 2))
        while out.shape[0] < count:
            cand = self.rng_init.uniform(-half, half, size=(max(64, 4 * count), 2))
            keep = fb.min_time(cand) <= spec.design.t_max_used
            out = np.concatenate([out, cand[keep]])
        return out[:count]

    # --------------------------------------------------------------- helpers
    def _gauge(self, x: np.ndarray) -> np.ndarray:
        """W-gauge of states ``x`` (N, 2) through each axis model's region."""
        g = np.empty(self.N)
        for slot, name in enumerate(self.names):
            rows = self.slot_of == slot
            g[rows] = self.sc.axes[name].model.region.gauge(x[rows])
        return g

    def _axis_rows(self, drones: np.ndarray) -> np.ndarray:
        """Rows of every axis of ``drones`` (axes are stored drone by drone)."""
        return (drones[:, None] * self.S + np.arange(self.S)).ravel()

    def _plan(self, rows: np.ndarray, x: np.ndarray):
        """Plans for axes ``rows`` from states ``x`` (k, 2): (sign, t_switch, t_go)."""
        p = self.planner.plan(self.slot_of[rows], x)
        return p.sign, p.t_switch, p.t_go

    # ------------------------------------------------------------------- run
    def run(self, progress=None) -> RunResult:
        """Simulate the whole scenario; ``progress(k, steps)`` is called now and then.

        ``self.timing`` gets the wall time (s) spent planning, making wind and
        advancing the dynamics (the rest is bookkeeping).
        """
        self.timing = {"plan": 0.0, "wind": 0.0, "dynamics": 0.0}
        sc, N, D, S, dt = self.sc, self.N, self.D, self.S, self.dt
        steps, m = sc.steps, self.period_steps
        self.worst = sc.wind.get("model") == "worst-case"
        self.wind = None
        if not self.worst:
            from .wind import make_wind

            self.wind = make_wind(sc.wind, drones=D, dt=dt, rng=self.rng_wind)
        comp = np.array([_NED.get(c, -1) for c in self.component])[self.slot_of]
        self.wind_comp = np.maximum(comp, 0)
        self.wind_gain = np.where(comp >= 0, self.drag, 0.0)  # d = drag * wind component

        x0 = self._initial_states()
        self.xi = self.batch.to_eigen(x0)
        self.plan_sign = np.zeros(N)
        self.plan_ts = np.zeros(N)
        self.plan_te = np.zeros(N)
        self.gs_xi = np.zeros((N, 2))  # the ground station's last fresh sample (eigen-coordinates)
        self.gs_t = np.full(N, -np.inf)  # and its time (s)
        on = np.ones(N, dtype=bool)  # every axis starts with its link on
        phase_start = np.zeros(N)
        off_until = np.full(N, np.inf)
        self.trigger = np.full(N, np.inf)  # event-triggered: when the onboard test fired
        self.entered = self._plan(np.arange(N), x0)[2] <= self.t_max_used * (1 + ENTER_TOL)
        self.gauge = self._gauge(x0)
        self.threshold = np.broadcast_to(
            self.policy.threshold if isinstance(self.policy, EventTriggered) else np.inf, (N,)).astype(float)
        acc = _Accumulators(N, D, steps, self.rec_rows.size)
        self.acc = acc
        acc.record(0.0, x0[self.rec_rows])
        link_on = np.zeros(D, dtype=bool)
        link_start = np.zeros(D)
        last_ok = np.full(D, -np.inf)  # time of each drone's last good sample
        miss_from = np.full(D, np.nan)  # deadline of the running deadline miss, if any
        off_time = self.policy.off_time()
        wake_together = sc.policy.wake_together
        frames = _FrameLog(self) if self.mav is not None else None
        ticks = -(-steps // m)
        L = self.frame_len
        chan = Channel(sc.channel, D, self.Ts, L["SET_POSITION_TARGET_LOCAL_NED"], ticks)
        self.chan = chan
        scheduler = None
        self.samples_per_tick = None
        if chan.constrained:
            longest = mavlink.TELEMETRY_MAX_LEN + (mavlink.SIGNATURE_LEN if self.signed else 0)
            self.samples_per_tick = chan.fit(np.arange(D), np.full(D, float(longest)))
            # a tdma slot also holds the switch and arrival commands its sample may bring,
            # next to a tick's share of the heartbeats
            beats = math.ceil((D + 1) * self.Ts) * (L["HEARTBEAT"] + sc.channel.packet_overhead)
            slots = chan.slots(longest, 3, beats)
            scheduler = make_scheduler(sc.scheduler, D, slots, lookahead=self.Ts)
        slack = (1 + sc.policy.lost_frames) * self.Ts  # a sample is due at the latest this long after
        loss = sc.channel.loss
        # every drone that asks gets a good sample: no stale plans, no deadline to miss
        everyone = scheduler is None and loss == 0

        def close(rows, t_end, phase):
            if rows.size:
                acc.intervals.append((rows.copy(), phase, phase_start[rows],
                                      np.broadcast_to(t_end, rows.shape).astype(float)))

        def update_links(link_on, t0):
            """A drone's link is on while any of its axes is: record starts and stops."""
            want, started, first, stopped, last = link_changes(on, link_on, phase_start, t0, S)
            if started.size:  # at the earliest switch-on of its axes
                link_start[started] = first
                acc.link_ons[started] += 1
                link_frames(started)
                if frames is not None:
                    frames.link_on(started, first)
            if stopped.size:  # at the latest switch-off of its axes
                acc.link_intervals.append((stopped, link_start[stopped], last))
                acc.link_offs[stopped] += 1
                waiting = ~np.isnan(miss_from[stopped])
                if waiting.any():  # the link went off during a deadline miss: it ends with it
                    acc.end_misses(stopped[waiting], last[waiting], miss_from)
                link_frames(stopped)
                if frames is not None:
                    frames.link_off(stopped, last)
            return want

        def link_frames(ids):
            """COMMAND_LONG down and COMMAND_ACK up for each switched link (airtime in the next tick)."""
            chan.reserve(up=(ids, L["COMMAND_ACK"]), down=(ids, L["COMMAND_LONG"]), next_tick=True)

        def extra_commands(rows, times, plan):
            """A command frame per plan switch or arrival between two samples (next tick's airtime)."""
            if rows.size:
                drones_ = self.drone_of[rows]
                acc.commands += np.bincount(drones_, minlength=D)
                chan.reserve(down=(drones_, L["SET_POSITION_TARGET_LOCAL_NED"]), next_tick=True)
                if frames is not None:
                    frames.commands(rows, times, plan)

        def install(rows, sg, ts_, te_, final):
            """Plans take effect; an on-phase whose plan reaches the origin before the
            next command ends at the planned arrival, and its off-time starts there."""
            ends, start, end = install_plans(rows, sg, ts_, te_, final, off_time, self.plan_sign, self.plan_ts,
                                             self.plan_te, self.entered, on, phase_start, off_until)
            if ends.size:
                acc.intervals.append((ends, "on", start, end))

        def wake(rows, at):
            began = wake_rows(rows, at, on, phase_start, off_until, self.trigger)
            acc.intervals.append((rows, "off", began, at))

        pending = None
        for tick, k0 in enumerate(range(0, steps, m)):
            t0 = k0 * dt
            n_steps = min(m, steps - k0)
            t1 = t0 + n_steps * dt
            # -- 1. link policy: wake-ups (timer, onboard trigger, policy window)
            rows, at = waking_axes(on, off_until, self.trigger, self.policy.turn_on(t0, self.gauge), link_on,
                                   wake_together, t0, S, phase_start)  # a starting link brings all axes along
            if rows.size:
                wake(rows, at)
            force = on & self.policy.turn_off(t0)
            if force.any():
                rows = np.flatnonzero(force)
                close(rows, t0, "on")
                on[rows] = False
                phase_start[rows] = t0
                off_until[rows] = np.inf
                np.minimum(self.plan_te, t0, out=self.plan_te, where=force)
            link_on = update_links(link_on, t0)
            # -- 2. commands computed one tick ago take effect now (with a latency)
            if self.delay_ticks:  # the plan that ran over the last period, for the estimate of d
                prev_plan = (self.plan_sign.copy(), self.plan_ts.copy(), self.plan_te.copy())
            if pending is not None:
                rows, sg, ts_, te_, fin = pending
                live = on[rows]  # axes switched off meanwhile keep u = 0
                install(rows[live], sg[live], ts_[live], te_[live], fin[live])
                pending = None
                link_on = update_links(link_on, t0)  # a plan that arrives now ends its on-phase
            # -- 3. the channel grants samples; the ground station plans from the fresh ones
            hb = _heartbeats_in(t0, t1, self.hb_phase)
            acc.heartbeats += hb
            if chan.constrained and hb.any():
                chan.reserve(up=(np.repeat(np.arange(D), hb[1:]), L["HEARTBEAT"]))
                for _ in range(int(hb[0])):
                    chan.reserve(down=(None, L["HEARTBEAT"]))
            chan.open_tick()  # the reserved frames are in: what is left goes to samples
            if not everyone:
                deadline = np.where(link_on, _deadline(link_start, last_ok, slack, self.Ts), np.inf)
            if scheduler is None:
                fields = tel_len = None
                granted = np.flatnonzero(link_on)
                offsets = np.zeros(granted.size)
            else:  # the scheduler needs every drone's telemetry length
                fields = self._frame_fields(self.batch.to_state(self.xi), D)  # every drone's position, velocity
                tel_len = mavlink.telemetry_lengths(*fields, signed=self.signed).astype(float)
                due = _due(link_start, last_ok, self.Ts)
                off_end = _by_drone(np.minimum, np.where(on, np.inf, off_until), S)
                req = Requests(t0, tick, link_on, deadline, np.where(link_on, due, np.inf),
                               np.where(link_on, np.inf, off_end))
                granted = scheduler.grant(req, lambda order: chan.fit(order, tel_len))
                early = granted[~link_on[granted]]
                if early.size:  # early wake-up: every axis of these drones switches on now
                    rows = self._axis_rows(early)
                    rows = rows[~on[rows]]
                    wake(rows, np.full(rows.size, t0))
                    acc.early_wakes[early] += 1
                    link_on = update_links(link_on, t0)
                    deadline[early] = t0 + slack
                due = _due(link_start[granted], last_ok[granted], self.Ts)  # early ones: due now
                offsets = chan.uplink_offsets(granted, tel_len)
                chan.add_delays(t0 - due + offsets)
            if loss > 0 and granted.size:
                tel_ok = self.rng_channel.random(granted.size) >= loss
                cmd_ok = self.rng_channel.random(granted.size) >= loss
            else:
                tel_ok = cmd_ok = np.ones(granted.size, dtype=bool)
            ok_mask = np.zeros(D, dtype=bool)
            ok_mask[granted[tel_ok & cmd_ok]] = True
            if tel_len is None:
                tel_len = np.zeros(D)
            if granted.size:
                acc.samples[granted] += 1
                if loss > 0:
                    acc.lost_telemetry[granted[~tel_ok]] += 1
                    acc.lost_commands[granted[tel_ok & ~cmd_ok]] += 1
                rows = self._axis_rows(granted)
                if fields is None:  # the lengths of the frames sent (lost ones took airtime too)
                    pos, vel = self._frame_fields(self.batch.rows_state(self.xi, rows), granted.size)
                    tel_len[granted] = mavlink.telemetry_lengths(pos, vel, signed=self.signed)
                else:
                    pos, vel = fields[0][granted], fields[1][granted]
                if loss > 0:  # the ground station has the fresh state of ids, and answers those
                    ids = granted[tel_ok]
                    rows, pos, vel = rows[np.repeat(tel_ok, S)], pos[tel_ok], vel[tel_ok]
                    keep = on[rows] & np.repeat(cmd_ok[tel_ok], S)
                else:
                    ids = granted
                    keep = on[rows]
                acc.telemetry_bytes[ids] += tel_len[ids].astype(np.int64)
                acc.answers[ids] += 1
                plan_rows = rows[keep]
                t_apply = t0 + self.delay_ticks * self.Ts
                if self.delay_ticks:  # plan from the state predicted for when the command acts
                    d_hat = self._estimate_d(plan_rows, t0, prev_plan)
                    x_plan = self.batch.to_state(self._predict(plan_rows, t0, d_hat), plan_rows)
                    fresh = rows[on[rows]]
                    self.gs_xi[fresh] = self.xi[fresh]
                    self.gs_t[fresh] = t0
                else:
                    x_plan = self.batch.rows_state(self.xi, plan_rows)
                started = time.perf_counter()
                sg, tsw, tgo = self._plan(plan_rows, x_plan)
                self.timing["plan"] += time.perf_counter() - started
                # the plans' switch and arrival times become absolute (s)
                gone, final, switch, arrive = settle_plans(plan_rows, sg, tsw, tgo, self.Ts, self.t_max_used,
                                                           self.entered, t_apply)
                if gone.any():
                    acc.outside_X0.update(plan_rows[gone].tolist())
                plan = (plan_rows, sg, tsw, tgo)
                if frames is not None:
                    frames.sample(ids, pos, vel, t0, plan, cmd_ok[tel_ok], granted[~tel_ok], offsets[tel_ok])
                # extra commands: a switch or an arrival (u -> 0) between two samples
                extra_commands(plan_rows[switch], tsw[switch], plan)
                extra_commands(plan_rows[arrive], tgo[arrive], plan)
                if self.delay_ticks:
                    pending = (plan_rows, sg, tsw, tgo, final)
                else:
                    install(plan_rows, sg, tsw, tgo, final)
            if loss > 0:  # lost frames took airtime: the telemetry, and the commands answering it
                acc.lost_bytes += int(tel_len[granted[~tel_ok]].sum())
                acc.lost_bytes += int(np.count_nonzero(tel_ok & ~cmd_ok)) * L["SET_POSITION_TARGET_LOCAL_NED"]
            # drones without a fresh plan keep the last one: its switch and arrival commands
            stale = np.zeros(0, dtype=np.int64) if everyone else np.flatnonzero(np.repeat(link_on & ~ok_mask, S) & on)
            if stale.size:
                lo, hi = t0 + self.delay_ticks * self.Ts, t0 + (self.delay_ticks + 1) * self.Ts
                ts_, te_ = self.plan_ts[stale], self.plan_te[stale]
                plan = (stale, self.plan_sign[stale], ts_, te_)
                sw = (ts_ >= lo) & (ts_ < hi) & (ts_ < te_)
                ar = (te_ >= lo) & (te_ < hi) & (self.plan_sign[stale] != 0)
                extra_commands(stale[sw], ts_[sw], plan)
                extra_commands(stale[ar], te_[ar], plan)
            # deadlines: a good sample ends a miss; none by the last tick starts one
            if everyone:
                last_ok[granted] = t0
            else:
                if ok_mask.any():
                    done = ok_mask & ~np.isnan(miss_from)
                    if done.any():
                        acc.end_misses(np.flatnonzero(done), t0, miss_from)
                    last_ok[ok_mask] = t0
                late = link_on & ~ok_mask & (deadline <= t0 + 1e-9 * self.Ts) & np.isnan(miss_from)
                if late.any():
                    miss_from[late] = deadline[late]
                    acc.misses[late] += 1
            link_on = update_links(link_on, t0)
            chan.close_tick(granted, tel_len, tel_ok)
            # -- 4. integrate the steps up to the next sample
            self._integrate(k0, n_steps, on)
            if frames is not None:
                frames.heartbeats(t0, t1)
                frames.flush(until=t0 - self.Ts)
            if progress is not None:
                progress(k0 + n_steps, steps)
        t_end = steps * dt
        chan.finish()
        open_miss = np.flatnonzero(~np.isnan(miss_from))
        if open_miss.size:
            acc.end_misses(open_miss, t_end, miss_from)
        close(np.flatnonzero(on), t_end, "on")
        close(np.flatnonzero(~on), t_end, "off")
        still = np.flatnonzero(link_on)
        acc.link_intervals.append((still, link_start[still], np.full(still.size, t_end)))
        if frames is not None:
            frames.flush()
        return self._result()

    def _integrate(self, k0: int, n_steps: int, on: np.ndarray) -> None:
        """Advance every axis ``n_steps`` steps from step ``k0``, with metrics."""
        dt, acc = self.dt, self.acc
        started = time.perf_counter()
        if self.worst:
            wind = np.zeros((1, 1, 3))
        else:
            wind = self.wind.sample_block(k0 * dt, n_steps)  # (steps, drones, 3) m/s
        b = self.batch
        self.timing["wind"] += time.perf_counter() - started
        started = time.perf_counter()
        rec_index = acc.rec_rows_for(k0, n_steps, dt)
        integrate_tick(
            self.xi, b.lam, b.E, b.F, b.P, self.umax, self.dmax, self.plan_sign, self.plan_ts, self.plan_te,
            k0, n_steps, dt, self.worst, wind, self.drone_of, self.wind_comp, self.wind_gain, acc.clipped,
            self.wc_flip, self.wc_sign0,
            self.inv_scale, self.box_axis, self.entered, on, self.trigger, self.threshold,
            self.gauge, acc.max_gauge, acc.excursions, acc.time_outside, acc.worst_excess, acc.effort,
            acc.outside_prev, self.rec_slot, rec_index, acc.rec_x)
        acc.add_gauges(self.gauge, self.entered)
        self.timing["dynamics"] += time.perf_counter() - started

    # ------------------------------------------------------------- details
    def _predict(self, rows, t0, d):
        """The ground station's prediction: eigen-states (k, 2) of the axes ``rows`` one
        sample period after ``t0`` (s), when the command sent now acts, along their
        running plans under the constant disturbances ``d`` ((k,), input units)."""
        return predict(rows, self.xi, self.batch.lam, self.umax, self.plan_sign, self.plan_ts, self.plan_te,
                       d, float(t0), float(t0 + self.Ts), self.e_Ts, self.psi_Ts)

    def _estimate_d(self, rows, t0, prev_plan):
        """Ground-station disturbance estimate of the axes ``rows`` sampled at ``t0``:
        the constant ``d`` (clipped to ``dmax``) that best explains, by least squares,
        how the state moved since a sample one period before under the plan then
        running (``prev_plan``, arrays over all axes); 0 without such a sample. Any
        ``|d| <= dmax`` keeps the prediction error within the design's ``2 A_D(horizon)``
        margin."""
        return estimate_d(rows, self.xi, self.gs_xi, self.gs_t, self.batch.lam, self.umax, self.dmax,
                          *prev_plan, self.e_Ts, self.psi_Ts, self.psi_Ts_sq, float(t0), self.Ts)

    def _frame_fields(self, x_rows: np.ndarray, drones: int):
        """LOCAL_POSITION_NED position/velocity (k, 3) of the sampled drones."""
        pos = np.zeros((drones, 3))
        vel = np.zeros((drones, 3))
        xs = x_rows.reshape(drones, self.S, 2)
        for slot, f in enumerate(self._ned_slots):
            if f >= 0:
                pos[:, f] = xs[:, slot, 0]
                vel[:, f] = xs[:, slot, 1]
        return pos.astype(np.float32).astype(float), vel.astype(np.float32).astype(float)

    def _result(self) -> RunResult:
        sc, D, acc = self.sc, self.D, self.acc
        dur = sc.steps * sc.dt
        chunks = acc.link_intervals or [(np.zeros(0, dtype=np.int64), np.zeros(0), np.zeros(0))]
        link_drone, link_a, link_b = (np.concatenate(c) for c in zip(*chunks))
        link_time = np.bincount(link_drone, weights=link_b - link_a, minlength=D)
        link_intervals = list(zip(link_drone.tolist(), link_a.tolist(), link_b.tolist()))
        tel = acc.samples - acc.lost_telemetry  # telemetry frames delivered
        n_cmd = acc.answers - acc.lost_commands + acc.commands  # command frames delivered
        links = acc.link_ons + acc.link_offs  # one COMMAND_LONG and one COMMAND_ACK each
        hb = acc.heartbeats[1:]  # the drones'; acc.heartbeats[0] is the ground station's
        n_hb = int(acc.heartbeats.sum())
        frames = {
            "LOCAL_POSITION_NED": int(tel.sum()),
            "SET_POSITION_TARGET_LOCAL_NED": int(n_cmd.sum()),
            "COMMAND_LONG": int(links.sum()),
            "COMMAND_ACK": int(links.sum()),
            "HEARTBEAT": n_hb,
        }
        L = self.frame_len
        frame_bytes = {
            "LOCAL_POSITION_NED": int(acc.telemetry_bytes.sum()),
            "SET_POSITION_TARGET_LOCAL_NED": int(n_cmd.sum()) * L["SET_POSITION_TARGET_LOCAL_NED"],
            "COMMAND_LONG": int(links.sum()) * L["COMMAND_LONG"],
            "COMMAND_ACK": int(links.sum()) * L["COMMAND_ACK"],
            "HEARTBEAT": n_hb * L["HEARTBEAT"],
        }
        per_drone_bytes = (acc.telemetry_bytes + n_cmd * L["SET_POSITION_TARGET_LOCAL_NED"]
                           + links * (L["COMMAND_LONG"] + L["COMMAND_ACK"]) + hb * L["HEARTBEAT"])
        chan = self.chan
        tx_time, rx_time = chan.tx_air * chan.byte_time, chan.rx_air * chan.byte_time
        if chan.constrained:
            energy = sc.energy.tx_power * tx_time + sc.energy.rx_power * rx_time
        else:  # no airtime without a bitrate: the transmitter for the whole link-on time
            energy = link_time * sc.energy.tx_power
        per_drone = {"comm_time": link_time, "samples": acc.samples.copy(),
                     "messages": tel + n_cmd + 2 * links + hb, "bytes": per_drone_bytes,
                     "energy": energy, "tx_airtime": tx_time, "rx_airtime": rx_time,
                     "deadline_misses": acc.misses.copy(), "miss_delay": acc.miss_delay.copy(),
                     "max_miss_delay": acc.miss_max.copy(), "early_wakes": acc.early_wakes.copy(),
                     "lost_frames": acc.lost_telemetry + acc.lost_commands}
        lost = {"LOCAL_POSITION_NED": int(acc.lost_telemetry.sum()),
                "SET_POSITION_TARGET_LOCAL_NED": int(acc.lost_commands.sum())}
        channel = {
            "constrained": chan.constrained, "budget_bytes": chan.budget, "byte_time": chan.byte_time,
            "air_bytes": chan.air_total, "overhead_bytes": chan.overhead, "utilisation": chan.utilisation,
            "backlog_ticks": chan.backlog_ticks, "Ts": self.Ts, "samples_per_tick": self.samples_per_tick,
            "delay_hist": chan.delay_hist, "delay_mean": chan.delay_sum / chan.delay_count
            if chan.delay_count else None, "delay_max": chan.delay_max if chan.delay_count else None,
            "delay_quantiles": {q: chan.delay_quantile(q) for q in (0.5, 0.95, 0.99)},
            "miss_delays": np.concatenate(acc.miss_delays) if acc.miss_delays else np.zeros(0),
            "lost_bytes": acc.lost_bytes,
        }
        per_axis = {
            "excursions": acc.excursions, "time_outside": acc.time_outside,
            "worst_excess": acc.worst_excess, "max_gauge": acc.max_gauge,
            "control_effort": acc.effort, "clipped_steps": acc.clipped,
            "entered_S_star": self.entered.copy(),
        }
        intervals = _interval_table(acc.intervals, self.drone_of, self.slot_of, self.names)
        n_rec = acc.rec_count
        rec = acc.rec_x[:n_rec]
        return RunResult(
            scenario=sc, seed=self.seed, axis_names=self.names, drone_of=self.drone_of,
            slot_of=self.slot_of, intervals=intervals, link_intervals=link_intervals,
            per_axis=per_axis, per_drone=per_drone,
            totals={"duration": dur, "outside_X0": sorted(acc.outside_X0)},
            trajectories={int(r): rec[:, i] for i, r in enumerate(self.rec_rows)},
            trajectory_time=acc.rec_t[:n_rec].copy(), gauge_hist=acc.hist, gauge_edges=acc.edges,
            frames=frames, frame_bytes=frame_bytes, lost=lost, channel=channel,
        )


def _signing_key(name: str, seed: int) -> bytes:
    """The simulation's 32-byte MAVLink 2 signing key, from the scenario name and seed."""
    import hashlib

    return hashlib.sha256(f"fleet-sim signing key: {name} / {seed}".encode()).digest()


def _interval_table(chunks, drone_of, slot_of, names) -> pd.DataFrame:
    """``drone, axis, phase, start, end`` from the recorded (rows, phase, start, end) chunks:
    phases of positive length, by drone, axis and start time."""
    if not chunks:
        return pd.DataFrame({"drone": [], "axis": [], "phase": [], "start": [], "end": []})
    rows = np.concatenate([c[0] for c in chunks])
    on = np.concatenate([np.full(c[0].size, c[1] == "on") for c in chunks])
    start = np.concatenate([c[2] for c in chunks])
    end = np.concatenate([c[3] for c in chunks])
    keep = np.flatnonzero(end > start)
    # Each axis's phases were recorded as they ended, so in time order: a stable
    # sort by drone and axis name keeps it.
    S = len(names)
    name_rank = np.argsort(np.argsort(np.asarray(names)))
    key = drone_of[rows[keep]] * S + name_rank[slot_of[rows[keep]]]
    keep = keep[np.argsort(key.astype(np.uint16) if S * (drone_of.max() + 1) <= 1 << 16 else key, kind="stable")]
    return pd.DataFrame({
        "drone": drone_of[rows[keep]],
        "axis": _strings(names, slot_of[rows[keep]]),
        "phase": _strings(["off", "on"], on[keep].astype(np.int64)),
        "start": start[keep],
        "end": end[keep],
    })


def _strings(values, codes: np.ndarray) -> pd.Series:
    """The strings ``values[codes]`` as a pandas column (taken by index, not converted one by one)."""
    return pd.Series(list(values)).take(codes).reset_index(drop=True)


def _by_drone(ufunc, values: np.ndarray, S: int) -> np.ndarray:
    """``ufunc`` (``np.logical_or``, ``np.minimum``, ...) over each drone's ``S`` axes:
    (k S,) -> (k,), axes stored drone by drone (column by column: numpy reduces a
    short last axis slowly)."""
    out = values[0::S].copy()
    for s in range(1, S):
        ufunc(out, values[s::S], out=out)
    return out


def _heartbeats_in(t0: float, t1: float, phase: np.ndarray) -> np.ndarray:
    """Heartbeats each system sends in ``[t0, t1)`` (s): 1 Hz at ``phase + k`` s, k >= 0."""
    return np.ceil(t1 - phase - 1e-9).astype(np.int64) - np.ceil(t0 - phase - 1e-9).astype(np.int64)


def _heartbeat_times(t0: float, t1: float, phase: np.ndarray):
    """(system, time) of every heartbeat in ``[t0, t1)``, in time order."""
    out = []
    for k in range(math.ceil(t0 - 1.0 - 1e-9), math.ceil(t1 + 1e-9)):
        times = k + phase
        for i in np.flatnonzero((times >= t0 - 1e-9) & (times < t1 - 1e-9) & (times >= 0)).tolist():
            out.append((i, float(times[i])))
    return sorted(out, key=lambda it: it[1])


def _deadline(link_start: np.ndarray, last_ok: np.ndarray, slack: float, Ts: float) -> np.ndarray:
    """Last tick (s) at which a sample keeps the guarantee: ``slack`` after the later of
    the link's switch-on and the last good sample, rounded down to the tick grid."""
    return np.floor((np.maximum(link_start, last_ok) + slack) / Ts + 1e-9) * Ts


def _due(link_start: np.ndarray, last_ok: np.ndarray, Ts: float) -> np.ndarray:
    """Tick (s) at which each drone's pending sample became due: the first tick of its
    link-on phase, or one period after its last good sample."""
    return np.maximum(np.ceil(link_start / Ts - 1e-9) * Ts, last_ok + Ts)


class _Accumulators:
    """Running metrics of a run (arrays over axes ``N`` or drones ``D``)."""

    def __init__(self, N: int, D: int, steps: int, n_rec: int):
        self.excursions = np.zeros(N, dtype=np.int64)
        self.time_outside = np.zeros(N)
        self.worst_excess = np.zeros(N)
        self.max_gauge = np.zeros(N)
        self.effort = np.zeros(N)
        self.clipped = np.zeros(N, dtype=np.int64)
        self.outside_prev = np.zeros(N, dtype=bool)
        self.samples = np.zeros(D, dtype=np.int64)
        self.commands = np.zeros(D, dtype=np.int64)
        self.link_ons = np.zeros(D, dtype=np.int64)
        self.link_offs = np.zeros(D, dtype=np.int64)
        self.telemetry_bytes = np.zeros(D, dtype=np.int64)
        self.answers = np.zeros(D, dtype=np.int64)  # samples the ground station answered
        self.lost_telemetry = np.zeros(D, dtype=np.int64)
        self.lost_commands = np.zeros(D, dtype=np.int64)
        self.early_wakes = np.zeros(D, dtype=np.int64)
        self.lost_bytes = 0  # bytes of the lost frames (they took airtime)
        self.misses = np.zeros(D, dtype=np.int64)
        self.miss_delay = np.zeros(D)
        self.miss_max = np.zeros(D)
        self.miss_delays: list[np.ndarray] = []
        self.heartbeats = np.zeros(D + 1, dtype=np.int64)  # per system, ground station first
        self.outside_X0: set[int] = set()
        self.intervals: list[tuple[np.ndarray, str, np.ndarray, np.ndarray]] = []  # rows, phase, start, end
        self.link_intervals: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []  # drones, start, end (s)
        self.edges = np.linspace(0.0, 1.5, 151)  # W-gauge bins; the last one holds >= 1.5
        self.hist = np.zeros(self.edges.size, dtype=np.int64)
        self.rec_every = max(1, steps // 20000)
        self.steps = steps
        self.rec_count = 0
        capacity = steps // self.rec_every + 3
        self.rec_t = np.zeros(capacity)
        self.rec_x = np.zeros((capacity, n_rec, 2))

    def end_misses(self, drones: np.ndarray, t, miss_from: np.ndarray) -> None:
        """Close the deadline misses of ``drones`` at ``t`` (s, one time or one per drone);
        ``miss_from`` holds their deadlines."""
        delay = np.maximum(t - miss_from[drones], 0.0)
        self.miss_delay[drones] += delay
        np.maximum.at(self.miss_max, drones, delay)
        self.miss_delays.append(delay)
        miss_from[drones] = np.nan

    def record(self, t: float, x: np.ndarray) -> None:
        self.rec_t[self.rec_count] = t
        self.rec_x[self.rec_count] = x
        self.rec_count += 1

    def rec_rows_for(self, k0: int, n_steps: int, dt: float) -> np.ndarray:
        """Row of the trajectory buffer for the state after each step of a tick (-1: none)."""
        index = np.full(n_steps, -1, dtype=np.int64)
        for j, k in enumerate(range(k0, k0 + n_steps)):  # a tick has a few steps
            if k % self.rec_every == 0 or k == self.steps - 1:
                index[j] = self.rec_count
                self.rec_t[self.rec_count] = (k + 1) * dt
                self.rec_count += 1
        return index

    def add_gauges(self, gauge: np.ndarray, entered: np.ndarray) -> None:
        """Add the W-gauges of the axes that entered S* (once per sample tick) to the
        histogram (bins of 0.01)."""
        count_gauges(gauge, entered, 0.01, self.hist)


class _FrameLog:
    """The frames of a run for the tlog, encoded in time order.

    Frames are queued as (time, how to encode) and encoded when written, so each
    system's sequence numbers advance in the order its frames go on air.
    """

    def __init__(self, engine: "Engine"):
        self.e = engine
        self.mav = engine.mav
        self.pending: list[tuple[float, int, object]] = []
        self._order = 0

    def _add(self, t: float, encode) -> None:
        self.pending.append((float(t), self._order, encode))
        self._order += 1

    def link_on(self, ids, times) -> None:
        rate = self.e.sc.channel.sample_rate
        for d, t in zip(ids.tolist(), np.asarray(times).tolist()):
            self._add(t, lambda d=d, t=t: self.mav.link_on(d, t, rate))

    def link_off(self, ids, times) -> None:
        for d, t in zip(ids.tolist(), np.asarray(times).tolist()):
            self._add(t, lambda d=d, t=t: self.mav.link_off(d, t))

    def sample(self, ids, pos, vel, t, plan, delivered, lost, offsets) -> None:
        """Telemetry from each sampled drone ``ids`` (fields ``pos``, ``vel``) at ``t`` +
        its uplink offset; the ground station's command at ``t + latency``, written
        where ``delivered``. Lost frames advance their sender's sequence number but
        are not written (the receiver never saw them): ``lost`` drones' telemetry."""
        e = self.e
        lat = e.sc.channel.latency
        t_apply = t + e.delay_ticks * e.Ts
        zero = np.zeros(3)
        for d in lost.tolist():
            self._add(t, lambda d=d: self._drop(self.mav.telemetry(d, t, zero, zero)))
        for i, d in enumerate(ids.tolist()):
            a = self._accel(plan, d, t_apply)
            ti = t + float(offsets[i])
            tc = ti + lat  # the answer goes out once the telemetry is in
            self._add(ti, lambda d=d, p=pos[i], v=vel[i], ti=ti: [self.mav.telemetry(d, ti, p, v)])
            if delivered[i]:
                self._add(tc, lambda d=d, a=a, tc=tc: [self.mav.command(d, tc, a)])
            else:
                self._add(tc, lambda d=d, a=a, tc=tc: self._drop(self.mav.command(d, tc, a)))

    @staticmethod
    def _drop(frame) -> list:
        return []

    def commands(self, axis_rows, times, plan) -> None:
        """A command frame per plan switch or arrival, with the acceleration after it."""
        e = self.e
        lead = e.sc.channel.latency  # sent one latency ahead, so that it acts on time
        for r, t in zip(axis_rows.tolist(), np.asarray(times).tolist()):
            d = int(e.drone_of[r])
            a = self._accel(plan, d, t + 1e-12)
            ts = max(t - lead, 0.0)
            self._add(ts, lambda d=d, ts=ts, a=a: [self.mav.command(d, ts, a)])

    def _accel(self, plan, drone: int, t: float) -> np.ndarray:
        """Commanded acceleration (m/s^2, NED fields) of ``drone``'s planned axes at ``t``."""
        e = self.e
        rows, sign, ts, te = plan
        acc = np.zeros(3)
        for k in np.flatnonzero(e.drone_of[rows] == drone).tolist():
            f = e._ned_slots[e.slot_of[rows[k]]]
            if f >= 0 and t < te[k]:
                acc[f] = e.umax[rows[k]] * (sign[k] if t < ts[k] else -sign[k])
        return acc

    def heartbeats(self, t0: float, t1: float) -> None:
        for system, t in _heartbeat_times(t0, t1, self.e.hb_phase):
            d = None if system == 0 else system - 1
            self._add(t, lambda d=d, t=t: [self.mav.heartbeat(d, t)])

    def flush(self, until: float = math.inf) -> None:
        """Encode and write, in time order, the frames stamped before ``until`` (s).

        A tick can still add frames up to one sample period in the past (a link
        that switched on between ticks), so the engine flushes up to the previous
        tick, and everything at the end.
        """
        self.pending.sort(key=lambda f: (f[0], f[1]))
        n = 0
        for t, _, encode in self.pending:
            if t >= until:
                break
            for frame in encode():
                self.e.tlog.write(t, frame)
            n += 1
        del self.pending[:n]
