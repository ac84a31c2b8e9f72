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
from dataclasses import dataclass, field

import numpy as np

from policies.continuous import Continuous
from policies.event_triggered import EventTriggered
from policies.intermittent import Intermittent
from policies.link import LinkPolicy
from policies.periodic import Periodic
from policies.time_optimal import MinMaxFeedback

from . import mavlink
from .dynamics import AxisBatch
from .errors import InputError
from .scenario import COMPONENTS, Scenario

__all__ = ["Engine", "RunResult", "make_policy"]

_NED = {"north": 0, "east": 1, "down": 2}
_GAUGE_TOL = 1e-9  # relative tolerance of the W test (floating point)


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
    intervals: list[tuple[int, str, str, float, float]]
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
        self.delay_steps = int(math.ceil(2 * scenario.channel.latency / self.dt - 1e-9))
        self.component = [s.component for s in specs]
        self._ned_slots = self._frame_slots()
        self.tlog = tlog
        self.mav = mavlink.MavlinkFleet(D) if tlog is not None else None
        self.record_drones = min(record_drones, D)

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
            g = lambda tau: float(np.exp(lam * tau) @ c)  # noqa: E731
            sign0.append(1.0 if g(d.t_contact) >= 0 else -1.0)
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
        y0 = np.abs(x[:, 0] * self.inv_scale[:, 0])
        y1 = np.abs(x[:, 1] * self.inv_scale[:, 1])
        g = np.hypot(y0, y1)
        if self.box_axis.any():
            g = np.where(self.box_axis, np.maximum(y0, y1), g)
        return g

    def _plan(self, rows: np.ndarray, x: np.ndarray):
        """Plans for axes ``rows`` from states ``x`` (k, 2): (sign, t_switch, t_go)."""
        sign = np.zeros(rows.size)
        t_sw = np.zeros(rows.size)
        t_go = np.zeros(rows.size)
        slots = self.slot_of[rows]
        for slot, fb in enumerate(self.feedback):
            sel = slots == slot
            if sel.any():
                p = fb.plan(x[sel])
                sign[sel], t_sw[sel], t_go[sel] = p.sign, p.t_switch, p.t_go
        return sign, t_sw, t_go

    def _control_sign(self, t: float | np.ndarray, rows=None) -> np.ndarray:
        """Planned control sign at time(s) ``t`` for all axes (or ``rows``)."""
        sg = self.plan_sign if rows is None else self.plan_sign[rows]
        ts = self.plan_ts if rows is None else self.plan_ts[rows]
        te = self.plan_te if rows is None else self.plan_te[rows]
        return np.where(t < ts, sg, -sg) * (t < te)

    def _adversary(self, t: np.ndarray, rows=None) -> np.ndarray:
        """Worst-case disturbance at time(s) ``t``: ``f_d*`` along the plan, the tight
        off-phase signal once the plan has ended (``u = 0``)."""
        sl = slice(None) if rows is None else rows
        c = self._control_sign(t, rows)
        s = t - self.plan_te[sl]
        off = np.where(s < self.wc_flip[sl], self.wc_sign0[sl], -self.wc_sign0[sl])
        return self.dmax[sl] * np.where(c != 0, -c, off)

    # ------------------------------------------------------------------- run
    def run(self, progress=None) -> RunResult:
        sc, N, D, S, dt = self.sc, self.N, self.D, self.S, self.dt
        steps = sc.steps
        worst = sc.wind.get("model") == "worst-case"
        wind = None
        if not worst:
            from .wind import make_wind

            wind = make_wind(sc.wind, drones=D, dt=dt, rng=self.rng_wind)
        comp_index = np.array([_NED.get(c, -1) for c in self.component])[self.slot_of]
        wind_driven = comp_index >= 0

        x0 = self._initial_states()
        xi = self.batch.to_eigen(x0)
        # plan state (absolute times); u = umax * control_sign
        self.plan_sign = np.zeros(N)
        self.plan_ts = np.zeros(N)
        self.plan_te = np.zeros(N)
        final = np.zeros(N, dtype=bool)
        on = np.ones(N, dtype=bool)  # every axis starts with its link on
        phase_start = np.zeros(N)
        off_until = np.full(N, np.inf)
        entered = self._plan(np.arange(N), x0)[2] <= self.t_max_used * (1 + 1e-12)
        drone_on = np.zeros(D, dtype=bool)
        link_start = np.zeros(D)
        # metrics
        outside_prev = np.zeros(N, dtype=bool)
        excursions = np.zeros(N, dtype=np.int64)
        time_outside = np.zeros(N)
        worst_excess = np.zeros(N)
        max_gauge = np.zeros(N)
        effort = np.zeros(N)
        clipped = np.zeros(N, dtype=np.int64)
        samples = np.zeros(D, dtype=np.int64)
        switch_cmds = np.zeros(D, dtype=np.int64)
        link_ons = np.zeros(D, dtype=np.int64)
        link_offs = np.zeros(D, dtype=np.int64)
        heartbeats = 0
        telemetry_bytes = np.zeros(D, dtype=np.int64)
        intervals: list[tuple[int, str, str, float, float]] = []
        link_intervals: list[tuple[int, float, float]] = []
        edges = np.linspace(0.0, 1.5, 151)
        hist = np.zeros(edges.size, dtype=np.int64)  # last bin: >= 1.5
        hist_every = max(1, steps // 4000)
        rec_rows = np.flatnonzero(self.drone_of < self.record_drones)
        rec_every = max(1, steps // 20000)
        rec_t, rec_x = [0.0], [x0[rec_rows].copy()]
        gauge = self._gauge(x0)
        tlog_frames: list[tuple[float, bytes]] = []

        def close_phase(rows, t_end, phase):
            for r, te in zip(rows.tolist(), np.broadcast_to(t_end, rows.shape).tolist()):
                intervals.append((int(self.drone_of[r]), self.names[self.slot_of[r]], phase,
                                  float(phase_start[r]), float(te)))

        def update_links(t_now, t_change):
            """Recompute drone links; start/stop samples; record link intervals."""
            nonlocal drone_on
            want = np.zeros(D, dtype=bool)
            np.logical_or.at(want, self.drone_of, on)
            started = want & ~drone_on
            stopped = drone_on & ~want
            if started.any():
                ids = np.flatnonzero(started)
                link_start[ids] = t_now
                link_ons[ids] += 1
                if self.mav is not None:
                    for dr in ids.tolist():
                        for fr in self.mav.link_on(dr, t_now, sc.channel.sample_rate):
                            tlog_frames.append((t_now, fr))
            if stopped.any():
                ids = np.flatnonzero(stopped)
                ends = t_change[ids] if np.ndim(t_change) else np.full(ids.size, t_change)
                for dr, te in zip(ids.tolist(), ends.tolist()):
                    link_intervals.append((dr, float(link_start[dr]), float(te)))
                    if self.mav is not None:
                        for fr in self.mav.link_off(dr, te):
                            tlog_frames.append((te, fr))
                link_offs[ids] += 1
            drone_on = want

        update_links(0.0, 0.0)
        last_hb = -1
        for k in range(steps):
            t = k * dt
            # -- 1. link policy: off -> on, forced on -> off
            wake = ~on & ((off_until < t + dt) | self.policy.turn_on(t, gauge))
            force_off = on & self.policy.turn_off(t)
            if wake.any() or force_off.any():
                rows = np.flatnonzero(wake)
                close_phase(rows, t, "off")
                on[rows] = True
                phase_start[rows] = t
                off_until[rows] = np.inf
                self.plan_te[rows] = np.minimum(self.plan_te[rows], t)
                rows = np.flatnonzero(force_off)
                if rows.size:
                    close_phase(rows, t, "on")
                    on[rows] = False
                    phase_start[rows] = t
                    off_until[rows] = np.inf
                    self.plan_te[rows] = np.minimum(self.plan_te[rows], t)
                    final[rows] = False
                per_drone_time = np.full(D, t)
                update_links(t, per_drone_time)
            # -- heartbeats (1 Hz per system) go into the tlog
            if math.floor(t + 1e-9) > last_hb:
                last_hb = math.floor(t + 1e-9)
                heartbeats += 1
                if self.mav is not None:
                    for dr in range(D):
                        tlog_frames.append((t, self.mav.heartbeat(dr, t)))
                    tlog_frames.append((t, self.mav.heartbeat(None, t)))
            # -- 2. samples and plans (unconstrained channel: every due drone is served)
            due = drone_on if k % self.period_steps == 0 else None
            if due is not None and due.any():
                ids = np.flatnonzero(due)
                samples[ids] += 1
                rows = (ids[:, None] * S + np.arange(S)).ravel()
                x_rows = self.batch.to_state(xi[rows], rows)
                tb = mavlink.telemetry_lengths(*self._frame_fields(x_rows, ids.size))
                telemetry_bytes[ids] += tb
                plan_rows = rows[on[rows]]
                if plan_rows.size:
                    x_plan = self.batch.to_state(xi[plan_rows], plan_rows)
                    t_apply = t + self.delay_steps * dt
                    if self.delay_steps:
                        x_plan = self._predict(xi[plan_rows], plan_rows, t, t_apply)
                    sg, tsw, tgo = self._plan(plan_rows, x_plan)
                    if np.any(~np.isfinite(tgo)):
                        bad = plan_rows[~np.isfinite(tgo)]
                        # outside X_0: no plan can bring it back (Lemma 12); u = 0
                        sg[~np.isfinite(tgo)] = 0.0
                        tgo[~np.isfinite(tgo)] = 0.0
                        self.outside_X0 = getattr(self, "outside_X0", set()) | set(bad.tolist())
                    self.plan_sign[plan_rows] = sg
                    self.plan_ts[plan_rows] = t_apply + tsw
                    self.plan_te[plan_rows] = t_apply + tgo
                    final[plan_rows] = tgo <= self.Ts * (1 + 1e-9)
                    entered[plan_rows] |= tgo <= self.t_max_used[plan_rows] * (1 + 1e-12)
                if self.mav is not None:
                    self._tlog_sample(tlog_frames, ids, rows, x_rows, t)
            # -- 3. disturbance
            if worst:
                d = self._adversary(np.full(N, t))
            else:
                v = wind.sample(t)[self.drone_of, np.maximum(comp_index, 0)]
                d_raw = np.where(wind_driven, self.drag * v, 0.0)
                d = np.clip(d_raw, -self.dmax, self.dmax)
                clipped += d != d_raw
            # -- 4. dynamics with intra-step switching
            tau_s = self.plan_ts - t
            tau_e = self.plan_te - t
            ev = ((tau_s > 0) & (tau_s < dt)) | ((tau_e > 0) & (tau_e < dt))
            if worst:
                tau_w = self.plan_te + self.wc_flip - t
                ev |= (tau_w > 0) & (tau_w < dt)
            c = self._control_sign(t)
            w = self.umax * c + d
            effort += self.umax * np.clip(tau_e, 0.0, dt)
            xi_next = self.batch.step(xi, w)
            if ev.any():
                rows = np.flatnonzero(ev)
                cuts = [np.clip(tau_s[rows], 0, dt), np.clip(tau_e[rows], 0, dt)]
                if worst:
                    cuts.append(np.clip(tau_w[rows], 0, dt))
                breaks = np.sort(np.stack(cuts, axis=1), axis=1)
                edges_t = np.concatenate([np.zeros((rows.size, 1)), breaks, np.full((rows.size, 1), dt)], 1)
                mid = t + 0.5 * (edges_t[:, :-1] + edges_t[:, 1:])
                u_pieces = self.umax[rows, None] * self._piece_sign(mid, rows)
                if worst:
                    d_pieces = np.stack([self._adversary(mid[:, p], rows) for p in range(mid.shape[1])], 1)
                else:
                    d_pieces = np.repeat(d[rows, None], mid.shape[1], axis=1)
                xi_next[rows] = self.batch.advance(xi[rows], rows, breaks, u_pieces + d_pieces, dt)
                sw_rows = rows[(tau_s[rows] > 0) & (tau_s[rows] < dt) & on[rows]]
                if sw_rows.size:
                    np.add.at(switch_cmds, np.unique(self.drone_of[sw_rows]), 1)
            xi = xi_next
            # -- 5. arrivals: on-phases whose final plan ends inside this step
            arrived = on & final & (tau_e < dt)
            if arrived.any():
                rows = np.flatnonzero(arrived)
                te = np.maximum(self.plan_te[rows], t)
                entered[rows] = True
                final[rows] = False
                off_len = self.policy.off_time()[rows]
                go_off = off_len > 0
                if go_off.any():
                    r_off, te_off = rows[go_off], te[go_off]
                    close_phase(r_off, te_off, "on")
                    on[r_off] = False
                    phase_start[r_off] = te_off
                    off_until[r_off] = te_off + off_len[go_off]
                    t_change = np.full(D, t)
                    np.maximum.at(t_change, self.drone_of[r_off], te_off)  # the drone's last arrival
                    update_links(t + dt, t_change)
            # -- 6. metrics at t + dt
            x = self.batch.to_state(xi)
            gauge = self._gauge(x)
            np.maximum(max_gauge, np.where(entered, gauge, 0.0), out=max_gauge)
            outside = entered & (gauge > 1.0 + _GAUGE_TOL)
            if outside.any():
                excursions += outside & ~outside_prev
                time_outside += outside * dt
                np.maximum(worst_excess, np.where(outside, gauge - 1.0, 0.0), out=worst_excess)
            outside_prev = outside
            if k % hist_every == 0:
                hist += np.bincount(np.minimum((gauge[entered] / 0.01).astype(np.int64), edges.size - 1),
                                    minlength=edges.size)
            if k % rec_every == 0 or k == steps - 1:
                rec_t.append(t + dt)
                rec_x.append(x[rec_rows].copy())
            if self.tlog is not None and tlog_frames:
                tlog_frames.sort(key=lambda f: f[0])
                for ts_, fr in tlog_frames:
                    self.tlog.write(ts_, fr)
                tlog_frames.clear()
            if progress is not None and k % 1000 == 0:
                progress(k, steps)
        t_end = steps * dt
        # close open phases and links
        close_phase(np.flatnonzero(on), t_end, "on")
        close_phase(np.flatnonzero(~on), t_end, "off")
        for dr in np.flatnonzero(drone_on).tolist():
            link_intervals.append((dr, float(link_start[dr]), t_end))
        if progress is not None:
            progress(steps, steps)
        return self._result(locals())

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

    def _tlog_sample(self, frames, ids, rows, x_rows, t):
        pos, vel = self._frame_fields(x_rows, ids.size)
        u = self.umax[rows] * self._control_sign(t + 1e-12, rows)
        acc = np.zeros((ids.size, 3))
        us = u.reshape(ids.size, self.S)
        for slot, f in enumerate(self._ned_slots):
            if f >= 0:
                acc[:, f] = us[:, slot]
        lat = self.sc.channel.latency
        for i, dr in enumerate(ids.tolist()):
            frames.append((t, self.mav.telemetry(dr, t, pos[i], vel[i])))
            frames.append((t + lat, self.mav.command(dr, t + lat, acc[i])))

    def _result(self, v: dict) -> RunResult:
        sc, D, S = self.sc, self.D, self.S
        dur = sc.steps * sc.dt
        link_time = np.zeros(D)
        for dr, a, b in v["link_intervals"]:
            link_time[dr] += b - a
        samples = v["samples"]
        n_cmd = samples + v["switch_cmds"]
        link_msgs = v["link_ons"] + v["link_offs"]  # one COMMAND_LONG and one COMMAND_ACK each
        hb = v["heartbeats"]
        cmd_bytes = n_cmd * mavlink.COMMAND_LEN
        link_bytes = link_msgs * (mavlink.COMMAND_LONG_LEN + mavlink.COMMAND_ACK_LEN)
        per_drone_bytes = v["telemetry_bytes"] + cmd_bytes + link_bytes + hb * mavlink.HEARTBEAT_LEN
        per_drone_msgs = samples + n_cmd + 2 * link_msgs + hb
        frames = {
            "LOCAL_POSITION_NED": int(samples.sum()),
            "SET_POSITION_TARGET_LOCAL_NED": int(n_cmd.sum()),
            "COMMAND_LONG": int(link_msgs.sum()),
            "COMMAND_ACK": int(link_msgs.sum()),
            "HEARTBEAT": int(hb * (D + 1)),
        }
        frame_bytes = {
            "LOCAL_POSITION_NED": int(v["telemetry_bytes"].sum()),
            "SET_POSITION_TARGET_LOCAL_NED": int(cmd_bytes.sum()),
            "COMMAND_LONG": int(link_msgs.sum() * mavlink.COMMAND_LONG_LEN),
            "COMMAND_ACK": int(link_msgs.sum() * mavlink.COMMAND_ACK_LEN),
            "HEARTBEAT": int(hb * (D + 1) * mavlink.HEARTBEAT_LEN),
        }
        energy = link_time * sc.energy.tx_power
        per_axis = {
            "excursions": v["excursions"], "time_outside": v["time_outside"],
            "worst_excess": v["worst_excess"], "max_gauge": v["max_gauge"],
            "control_effort": v["effort"], "clipped_steps": v["clipped"],
            "entered_S_star": v["entered"],
        }
        per_drone = {"comm_time": link_time, "samples": samples, "messages": per_drone_msgs,
                     "bytes": per_drone_bytes, "energy": energy}
        totals = {"duration": dur, "outside_X0": sorted(getattr(self, "outside_X0", set()))}
        return RunResult(
            scenario=sc, seed=self.seed, axis_names=self.names, drone_of=self.drone_of,
            slot_of=self.slot_of, intervals=v["intervals"], link_intervals=v["link_intervals"],
            per_axis=per_axis, per_drone=per_drone, totals=totals,
            trajectories={int(r): np.array([xx[i] for xx in v["rec_x"]]) for i, r in enumerate(v["rec_rows"])},
            trajectory_time=np.array(v["rec_t"]), gauge_hist=v["hist"], gauge_edges=v["edges"],
            frames=frames, frame_bytes=frame_bytes,
        )
