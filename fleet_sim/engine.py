"""The simulation engine: one clock, every axis of every drone in arrays.

Per step ``[t, t + dt)`` (the engine owns ``t``; nothing else keeps time):

1. the link policy switches axes on and off (a drone's link is on while any of
   its axes is on);
2. at every sample tick (every ``1/sample_rate`` s on one fleet-wide grid) each
   drone whose link is on sends one telemetry sample (all its axes); a link that
   switches on waits at most one sample period for its first tick, which the
   design's reaction time allows for. The ground station, which only knows the last received
   sample, plans each on-axis's min-max time-optimal control from it
   (first-arc sign, switch time, arrival time) and sends the command;
3. the wind gives the disturbance ``d`` of each axis (bounded by ``dmax``);
4. the dynamics advance exactly, splitting the step where the plan switches the
   control or where the worst-case adversary switches;
5. an on-phase whose plan arrives at the origin before the next sample ends at
   the planned arrival instant, and the policy's off-time starts there;
6. metrics accumulate.

The channel here is unconstrained: every drone that wants feedback gets it at the
scenario's sample rate. Step 2 is the seam for a shared-channel scheduler.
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
from policies.time_optimal import MinMaxFeedback

from . import mavlink
from .dynamics import AxisBatch
from .kernels import integrate_tick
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
        self.rng_wind, self.rng_init, _ = (np.random.default_rng(s) for s in seeds)

        def per_axis(values):
            return np.asarray(values)[self.slot_of]

        self.feedback = [MinMaxFeedback(s.model) for s in specs]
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
        # Telemetry up and the command down take 2 latency <= one sample period (the
        # scenario checks it): a command then acts at the next sample tick.
        self.delay_ticks = 1 if scenario.channel.latency > 0 else 0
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

    def _plan(self, rows: np.ndarray, x: np.ndarray, t_guess: np.ndarray | None = None):
        """Plans for axes ``rows`` from states ``x`` (k, 2): (sign, t_switch, t_go)."""
        sign = np.zeros(rows.size)
        t_sw = np.zeros(rows.size)
        t_go = np.zeros(rows.size)
        slots = self.slot_of[rows]
        for slot, fb in enumerate(self.feedback):
            sel = slots == slot
            if sel.any():
                p = fb.plan(x[sel], None if t_guess is None else t_guess[sel])
                sign[sel], t_sw[sel], t_go[sel] = p.sign, p.t_switch, p.t_go
        return sign, t_sw, t_go

    def _control_sign(self, t: float | np.ndarray, rows=None) -> np.ndarray:
        """Planned control sign at time(s) ``t`` for all axes (or ``rows``)."""
        sg = self.plan_sign if rows is None else self.plan_sign[rows]
        ts = self.plan_ts if rows is None else self.plan_ts[rows]
        te = self.plan_te if rows is None else self.plan_te[rows]
        return np.where(t < ts, sg, -sg) * (t < te)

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
        on = np.ones(N, dtype=bool)  # every axis starts with its link on
        phase_start = np.zeros(N)
        off_until = np.full(N, np.inf)
        self.trigger = np.full(N, np.inf)  # event-triggered: when the onboard test fired
        self.entered = self._plan(np.arange(N), x0)[2] <= self.t_max_used * (1 + 1e-12)
        self.gauge = self._gauge(x0)
        self.threshold = np.broadcast_to(
            self.policy.threshold if isinstance(self.policy, EventTriggered) else np.inf, (N,)).astype(float)
        acc = _Accumulators(N, D, steps, self.rec_rows.size)
        self.acc = acc
        acc.record(0.0, x0[self.rec_rows])
        link_on = np.zeros(D, dtype=bool)
        link_start = np.zeros(D)
        off_time = self.policy.off_time()
        wake_together = sc.policy.wake_together
        frames = _FrameLog(self) if self.mav is not None else None

        def close(rows, t_end, phase):
            if rows.size:
                acc.intervals.append((rows.copy(), phase, phase_start[rows].copy(),
                                      np.broadcast_to(t_end, rows.shape).astype(float)))

        def update_links(link_on, t0):
            """A drone's link is on while any of its axes is: record starts and stops."""
            want = on.reshape(D, S).any(axis=1)  # axes are stored drone by drone
            started = want & ~link_on
            if started.any():  # at the earliest switch-on of its axes
                first = np.minimum(np.where(on, phase_start, np.inf).reshape(D, S).min(axis=1), t0)
                ids = np.flatnonzero(started)
                link_start[ids] = first[ids]
                acc.link_ons[ids] += 1
                if frames is not None:
                    frames.link_on(ids, first[ids])
            stopped = link_on & ~want
            if stopped.any():  # at the latest switch-off of its axes
                last = np.where(on, -np.inf, phase_start).reshape(D, S).max(axis=1)
                ids = np.flatnonzero(stopped)
                for d_, a, b in zip(ids.tolist(), link_start[ids].tolist(), last[ids].tolist()):
                    acc.link_intervals.append((d_, a, b))
                acc.link_offs[ids] += 1
                if frames is not None:
                    frames.link_off(ids, last[ids])
            return want

        def install(rows, sg, ts_, te_, final):
            """Plans take effect; an on-phase whose plan reaches the origin before the
            next command ends at the planned arrival, and its off-time starts there."""
            self.plan_sign[rows], self.plan_ts[rows], self.plan_te[rows] = sg, ts_, te_
            ends = rows[final & (off_time[rows] > 0)]
            if ends.size:
                te = self.plan_te[ends]
                self.entered[ends] = True
                close(ends, te, "on")
                on[ends] = False
                phase_start[ends] = te
                off_until[ends] = te + off_time[ends]

        pending = None
        for k0 in range(0, steps, m):
            t0 = k0 * dt
            n_steps = min(m, steps - k0)
            # -- 1. link policy: wake-ups (timer, onboard trigger, policy window)
            wake_at = np.minimum(off_until, self.trigger)
            wake = ~on & ((wake_at <= t0 + 1e-12) | self.policy.turn_on(t0, self.gauge))
            if wake_together:  # a drone whose link starts brings all its axes along
                starting = wake.reshape(D, S).any(axis=1) & ~link_on
                wake |= ~on & np.repeat(starting, S)
            if wake.any():
                rows = np.flatnonzero(wake)
                at = np.clip(wake_at[rows], phase_start[rows], t0)
                close(rows, at, "off")
                on[rows] = True
                phase_start[rows] = at
                off_until[rows] = np.inf
                self.trigger[rows] = np.inf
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
            if pending is not None:
                rows, sg, ts_, te_, fin = pending
                live = on[rows]  # axes switched off meanwhile keep u = 0
                install(rows[live], sg[live], ts_[live], te_[live], fin[live])
                pending = None
            # -- 3. samples and plans (unconstrained channel: every drone that wants one)
            ids = np.flatnonzero(link_on)
            if ids.size:
                acc.samples[ids] += 1
                rows = (ids[:, None] * S + np.arange(S)).ravel()
                x_rows = self.batch.to_state(self.xi[rows], rows)
                acc.telemetry_bytes[ids] += mavlink.telemetry_lengths(*self._frame_fields(x_rows, ids.size),
                                                                      signed=self.signed)
                plan_rows = rows[on[rows]]
                t_apply = t0 + self.delay_ticks * self.Ts
                x_plan = x_rows[on[rows]]
                if self.delay_ticks:
                    x_plan = self._predict(self.xi[plan_rows], plan_rows, t0, t_apply)
                started = time.perf_counter()
                left = self.plan_te[plan_rows] - t_apply  # warm start from the running plan
                sg, tsw, tgo = self._plan(plan_rows, x_plan, np.where(left > 0, left, np.nan))
                self.timing["plan"] += time.perf_counter() - started
                far = ~np.isfinite(tgo) & (sg != 0)
                if far.any():  # in X_0 but past the plan horizon: the first arc until the next sample
                    tsw[far] = tgo[far] = 1.000001 * self.Ts
                lost = ~np.isfinite(tgo)
                if lost.any():  # outside X_0: nothing brings it back (Lemma 12); u = 0
                    acc.outside_X0.update(plan_rows[lost].tolist())
                    sg[lost], tsw[lost], tgo[lost] = 0.0, 0.0, 0.0
                self.entered[plan_rows] |= tgo <= self.t_max_used[plan_rows] * (1 + 1e-12)
                final = tgo <= self.Ts * (1 + 1e-9)  # the plan arrives before the next command
                # extra commands: a switch or an arrival (u -> 0) between two samples
                switch = (tsw > 0) & (tsw < tgo) & (tsw < self.Ts)
                arrive = final & (tgo > 0)
                acc.commands += np.bincount(self.drone_of[plan_rows[switch | arrive]], minlength=D)
                acc.commands += np.bincount(self.drone_of[plan_rows[switch & arrive]], minlength=D)
                if frames is not None:
                    plan = (plan_rows, sg, t_apply + tsw, t_apply + tgo)
                    frames.sample(ids, x_rows, t0, plan)
                    frames.commands(plan_rows[switch], t_apply + tsw[switch], plan)
                    frames.commands(plan_rows[arrive], t_apply + tgo[arrive], plan)
                if self.delay_ticks:
                    pending = (plan_rows, sg, t_apply + tsw, t_apply + tgo, final)
                else:
                    install(plan_rows, sg, t_apply + tsw, t_apply + tgo, final)
            link_on = update_links(link_on, t0)
            # -- 4. integrate the steps up to the next sample
            self._integrate(k0, n_steps, on)
            acc.heartbeats += _heartbeats_in(t0, t0 + n_steps * dt)
            if frames is not None:
                frames.heartbeats(t0, t0 + n_steps * dt)
                frames.flush(until=t0 - self.Ts)
            if progress is not None:
                progress(k0 + n_steps, steps)
        t_end = steps * dt
        close(np.flatnonzero(on), t_end, "on")
        close(np.flatnonzero(~on), t_end, "off")
        for d_ in np.flatnonzero(link_on).tolist():
            acc.link_intervals.append((d_, float(link_start[d_]), t_end))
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
        acc.add_gauges(self.gauge[self.entered])
        self.timing["dynamics"] += time.perf_counter() - started

    # ------------------------------------------------------------- details
    def _piece_sign(self, t_mid: np.ndarray, rows: np.ndarray) -> np.ndarray:
        out = np.empty_like(t_mid)
        for p in range(t_mid.shape[1]):
            out[:, p] = self._control_sign(t_mid[:, p], rows)
        return out

    def _predict(self, xi_rows, rows, t0, t1):
        """Ground-station prediction of the state at ``t1`` from the sample at ``t0``
        along the running plan, assuming the worst case ``v = ±v_max``."""
        span = t1 - t0
        ts = np.clip(self.plan_ts[rows] - t0, 0, span)
        te = np.clip(self.plan_te[rows] - t0, 0, span)
        breaks = np.sort(np.stack([ts, te], 1), 1)
        edges = np.concatenate([np.zeros((rows.size, 1)), breaks, np.full((rows.size, 1), span)], 1)
        mid = t0 + 0.5 * (edges[:, :-1] + edges[:, 1:])
        v = (self.umax - self.dmax)[rows, None] * self._piece_sign(mid, rows)
        return self.batch.to_state(self.batch.advance(xi_rows, rows, breaks, v, span), rows)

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
        link_time = np.zeros(D)
        for dr, a, b in acc.link_intervals:
            link_time[dr] += b - a
        n_cmd = acc.samples + acc.commands
        links = acc.link_ons + acc.link_offs  # one COMMAND_LONG and one COMMAND_ACK each
        hb = acc.heartbeats
        frames = {
            "LOCAL_POSITION_NED": int(acc.samples.sum()),
            "SET_POSITION_TARGET_LOCAL_NED": int(n_cmd.sum()),
            "COMMAND_LONG": int(links.sum()),
            "COMMAND_ACK": int(links.sum()),
            "HEARTBEAT": int(hb * (D + 1)),
        }
        L = self.frame_len
        frame_bytes = {
            "LOCAL_POSITION_NED": int(acc.telemetry_bytes.sum()),
            "SET_POSITION_TARGET_LOCAL_NED": int(n_cmd.sum()) * L["SET_POSITION_TARGET_LOCAL_NED"],
            "COMMAND_LONG": int(links.sum()) * L["COMMAND_LONG"],
            "COMMAND_ACK": int(links.sum()) * L["COMMAND_ACK"],
            "HEARTBEAT": int(hb * (D + 1)) * L["HEARTBEAT"],
        }
        per_drone_bytes = (acc.telemetry_bytes + n_cmd * L["SET_POSITION_TARGET_LOCAL_NED"]
                           + links * (L["COMMAND_LONG"] + L["COMMAND_ACK"]) + hb * L["HEARTBEAT"])
        per_drone = {"comm_time": link_time, "samples": acc.samples.copy(),
                     "messages": acc.samples + n_cmd + 2 * links + hb, "bytes": per_drone_bytes,
                     "energy": link_time * sc.energy.tx_power}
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
            slot_of=self.slot_of, intervals=intervals, link_intervals=acc.link_intervals,
            per_axis=per_axis, per_drone=per_drone,
            totals={"duration": dur, "outside_X0": sorted(acc.outside_X0)},
            trajectories={int(r): rec[:, i] for i, r in enumerate(self.rec_rows)},
            trajectory_time=acc.rec_t[:n_rec].copy(), gauge_hist=acc.hist, gauge_edges=acc.edges,
            frames=frames, frame_bytes=frame_bytes,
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
    phase = np.concatenate([np.full(c[0].size, c[1] == "on") for c in chunks])
    df = pd.DataFrame({
        "drone": drone_of[rows],
        "axis": np.asarray(names, dtype=object)[slot_of[rows]],
        "phase": np.where(phase, "on", "off"),
        "start": np.concatenate([c[2] for c in chunks]),
        "end": np.concatenate([c[3] for c in chunks]),
    })
    df = df[df["end"] > df["start"]].sort_values(["drone", "axis", "start"], kind="stable")
    return df.reset_index(drop=True)


def _heartbeats_in(t0: float, t1: float) -> int:
    """Number of whole seconds in ``[t0, t1)``: 1 Hz heartbeats per system."""
    return max(0, math.ceil(t1 - 1e-9) - math.ceil(t0 - 1e-9))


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
        self.heartbeats = 0
        self.outside_X0: set[int] = set()
        self.intervals: list[tuple[np.ndarray, str, np.ndarray, np.ndarray]] = []  # rows, phase, start, end
        self.link_intervals: list[tuple[int, float, float]] = []
        self.edges = np.linspace(0.0, 1.5, 151)  # W-gauge bins; the last one holds >= 1.5
        self.hist = np.zeros(self.edges.size, dtype=np.int64)
        self.rec_every = max(1, steps // 20000)
        self.steps = steps
        self.rec_count = 0
        capacity = steps // self.rec_every + 3
        self.rec_t = np.zeros(capacity)
        self.rec_x = np.zeros((capacity, n_rec, 2))

    def record(self, t: float, x: np.ndarray) -> None:
        self.rec_t[self.rec_count] = t
        self.rec_x[self.rec_count] = x
        self.rec_count += 1

    def rec_rows_for(self, k0: int, n_steps: int, dt: float) -> np.ndarray:
        """Row of the trajectory buffer for the state after each step of a tick (-1: none)."""
        k = k0 + np.arange(n_steps)
        keep = (k % self.rec_every == 0) | (k == self.steps - 1)
        index = np.full(n_steps, -1, dtype=np.int64)
        index[keep] = self.rec_count + np.arange(np.count_nonzero(keep))
        self.rec_t[index[keep]] = (k[keep] + 1) * dt
        self.rec_count += int(np.count_nonzero(keep))
        return index

    def add_gauges(self, gauge: np.ndarray) -> None:
        """Add W-gauges (once per sample tick) to the histogram (bins of 0.01)."""
        bins = np.minimum((gauge / 0.01).astype(np.int64), self.edges.size - 1)
        self.hist += np.bincount(bins, minlength=self.edges.size)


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

    def sample(self, ids, x_rows, t, plan) -> None:
        """Telemetry from each sampled drone at ``t``; the ground station's command at ``t + latency``."""
        e = self.e
        pos, vel = e._frame_fields(x_rows, ids.size)
        lat = e.sc.channel.latency
        t_apply = t + e.delay_ticks * e.Ts
        for i, d in enumerate(ids.tolist()):
            a = self._accel(plan, d, t_apply)
            self._add(t, lambda d=d, p=pos[i], v=vel[i]: [self.mav.telemetry(d, t, p, v)])
            self._add(t + lat, lambda d=d, a=a: [self.mav.command(d, t + lat, a)])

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
        for s in range(math.ceil(t0 - 1e-9), math.ceil(t1 - 1e-9)):
            t = float(s)
            for d in range(self.e.D):
                self._add(t, lambda d=d, t=t: [self.mav.heartbeat(d, t)])
            self._add(t, lambda t=t: [self.mav.heartbeat(None, t)])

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
