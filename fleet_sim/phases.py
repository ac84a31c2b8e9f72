"""The phases of one sample tick, in the order the engine runs them.

A tick ``[t0, t1)`` is one sample period (a whole number of steps ``dt``) on the
fleet-wide grid. Each phase is a function of the run (``run``: the
:class:`fleet_sim.engine.Engine`, whose ``st`` is the :class:`~fleet_sim.state.FleetState`)
and the :class:`Clock`:

1. :func:`wake_and_sleep` - the link policy: off-times that ran out, onboard
   triggers, the policy's windows; a drone's link is on while any of its axes is;
2. :func:`apply_commands` - plans computed one tick ago take effect (a command delay);
3. :func:`schedule` - heartbeats take their airtime, then the channel grants the
   samples (every drone that asks on an unconstrained channel; the scheduler's
   choice on a shared one, with early wake-ups), and frame loss is drawn;
4. :func:`plan` - the ground station: telemetry in, predict and estimate ``d``
   (with a command delay), plan each on-axis's min-max time-optimal control, or the
   nominal one (``d = 0`` assumed, from the prediction with ``d̂ = 0``) as the final
   plan when that arrives within k periods (or the level of the saturated linear law),
   commands out (``[channel] commands``: with
   ``"exact"`` also one per switch and arrival between samples; with ``"at-samples"``
   those move to the next tick; with ``"plan"`` the drone runs them on board);
   drones without a fresh plan keep their last one, and a final plan's switches and
   arrival past its first period go out in the ticks where they act;
5. :func:`track_deadlines` - a good sample ends a deadline miss, none by the
   deadline starts one; the channel closes the tick;
6. :func:`integrate` - wind, then the exact dynamics of every axis up to ``t1``.

On an unconstrained channel without frame loss or a frame log the drones are
independent, and :mod:`fleet_sim.fused` runs the same phases for many ticks in one
compiled pass (the same primitives, :mod:`fleet_sim.kernels`).
"""

from __future__ import annotations

import time
from typing import NamedTuple

import numpy as np

from . import mavlink
from .kernels import (AT_SAMPLES, FINAL_TOL, PLAN, closing_axes, estimate_d, install_plans, integrate_tick,
                      link_changes, predict, settle_plans, wake_rows, waking_axes)
from .scheduler import Requests

__all__ = ["Clock", "Grants", "ticks", "wake_and_sleep", "apply_commands", "schedule", "plan", "track_deadlines",
           "integrate", "update_links", "wake", "install", "on_phase_starts", "deadline_of", "due_of"]


class Clock(NamedTuple):
    """One sample tick: its index, first step, number of steps, start and end (s)."""

    tick: int
    k0: int
    n_steps: int
    t0: float
    t1: float


class Grants(NamedTuple):
    """What the channel granted at a tick.

    Attributes
    ----------
    granted : int64 array
        Drones sampled, in transmission order.
    offsets : array
        Time (s) from the tick until each granted drone's telemetry goes on air.
    tel_ok, cmd_ok : bool arrays
        Per granted drone: its telemetry, and the command answering it, arrived.
    tel_len : array (D,)
        Bytes of each drone's telemetry frame (0 where not needed).
    fields : tuple or None
        Every drone's LOCAL_POSITION_NED position and velocity (D, 3), when made.
    deadline : array (D,) or None
        Each drone's deadline (s; ``inf`` where its link is off), when tracked.
    """

    granted: np.ndarray
    offsets: np.ndarray
    tel_ok: np.ndarray
    cmd_ok: np.ndarray
    tel_len: np.ndarray
    fields: tuple | None
    deadline: np.ndarray | None


def deadline_of(link_start: np.ndarray, last_ok: np.ndarray, slack: float, Ts: float) -> np.ndarray:
    """Last tick (s) at which a sample keeps the guarantee: ``slack`` after the later of
    the link's switch-on and the last good sample, rounded down to the tick grid."""
    return np.floor((np.maximum(link_start, last_ok) + slack) / Ts + 1e-9) * Ts


def due_of(link_start: np.ndarray, last_ok: np.ndarray, Ts: float) -> np.ndarray:
    """Tick (s) at which each drone's pending sample became due: the first tick of its
    link-on phase, or one period after its last good sample."""
    return np.maximum(np.ceil(link_start / Ts - 1e-9) * Ts, last_ok + Ts)


# ---------------------------------------------------------------------------- link changes
def update_links(run, t0: float, tick_end: bool = False, commanded: bool = False) -> None:
    """A drone's link is on while any of its axes is: record starts and stops (and their frames).

    A stop that lies ahead of the tick (the period of the last sample, or a final plan's
    arrival, is not over) is recorded at the tick's end (``tick_end``): a drone woken
    early in the same tick keeps its link, which never stopped. Each switch costs a
    COMMAND_LONG and its COMMAND_ACK, but with ``[channel] switching = "onboard"`` only
    the starts that the ground station chose (``commanded``: early wake-ups); a link on
    when the run starts (``t0 = 0``, not commanded) was switched on before it and costs
    nothing."""
    st = run.st
    started, first, stopped, since, last = link_changes(st.on, st.link_on, st.phase_start, st.link_start, t0, run.S,
                                                        run.Ts)
    if started.size:  # at the earliest switch-on of its axes
        kept = st.stopping[started]
        if kept.any():  # it was to stop ahead: it goes on
            st.link_start[started[kept]] = st.stop_since[started[kept]]
            st.stopping[started[kept]] = False
            started, first = started[~kept], first[~kept]
        # a link on when the run starts was switched on before it (no frames); later starts
        # are the ground station's unless the drones switch themselves
        sent = commanded or (not run.onboard and t0 > 0.0)
        run.ledger.link_switch(started, first, on=True, frames=sent)
    if stopped.size and not tick_end:
        ahead = last > t0
        st.stopping[stopped[ahead]] = True
        st.stop_since[stopped[ahead]] = since[ahead]
        stopped, since, last = stopped[~ahead], since[~ahead], last[~ahead]
    if tick_end and st.stopping.any():
        later = np.flatnonzero(st.stopping)
        st.stopping[later] = False
        stopped = np.concatenate([later, stopped])
        since = np.concatenate([st.stop_since[later], since])
        last = np.concatenate([st.link_start[later], last])
    if stopped.size:  # at the latest switch-off of its axes
        run.links.add(stopped, since, last)
        waiting = ~np.isnan(st.miss_from[stopped])
        if waiting.any():  # the link went off during a deadline miss: it ends with it
            run.misses.end(stopped[waiting], last[waiting], st.miss_from)
        run.ledger.link_switch(stopped, last, on=False, frames=not run.onboard)


def wake(run, rows: np.ndarray, at: np.ndarray) -> None:
    """Switch the axes ``rows`` on at ``at`` (s); their off-phases end there, after the
    on-phases their final plans ended. An axis woken while its final plan still runs
    continues its on-phase (docs/theory.md, Section 6.4)."""
    st = run.st
    on_start, off_start = wake_rows(rows, at, st.on, st.phase_start, st.off_until, st.trigger, st.on_from)
    ended = ~np.isnan(on_start)
    if ended.any():
        run.intervals.add(rows[ended], True, on_start[ended], off_start[ended])
    ended = ~np.isnan(off_start)
    run.intervals.add(rows[ended], False, off_start[ended], at[ended])


def install(run, rows, u, t, final) -> None:
    """Plans (segments ``u``, ``t`` (k, K): input units, absolute s) take effect; an
    on-phase whose plan reaches the origin before the next command ends at the planned
    arrival, and its off-time starts there (the on-phase is recorded when the axis
    wakes: :func:`wake`)."""
    st = run.st
    install_plans(rows, u, t, final, run.tab.off_time, st.plan_u, st.plan_t, st.entered, st.on, st.phase_start,
                  st.off_until, st.on_from)


def on_phase_starts(st, rows: np.ndarray) -> np.ndarray:
    """The starts (s) of the on-phases of the axes ``rows``, which end now (one that an
    early wake-up continued started before ``phase_start``: :func:`wake`)."""
    start = np.where(np.isnan(st.on_from[rows]), st.phase_start[rows], st.on_from[rows])
    st.on_from[rows] = np.nan
    return start


# ---------------------------------------------------------------------------- 1. the link policy
def wake_and_sleep(run, clock: Clock) -> None:
    """Wake-ups (timer, onboard trigger, policy window; a starting link brings all of a
    drone's axes along with ``wake_together``), then the policy's forced switch-offs."""
    st, t0 = run.st, clock.t0
    rows, at = waking_axes(st.on, st.off_until, st.trigger, st.gauge, run.rule, st.link_on, run.together, t0,
                           run.S, st.phase_start)
    if rows.size:
        wake(run, rows, at)
    rows = closing_axes(st.on, run.rule, t0)
    if rows.size:
        run.intervals.add(rows, True, on_phase_starts(st, rows), np.full(rows.size, t0))
        st.on[rows] = False
        st.phase_start[rows] = t0
        st.off_until[rows] = np.inf
        st.plan_t[rows, -1] = np.minimum(st.plan_t[rows, -1], t0)  # the plan ends now
        st.final_open[rows] = -np.inf
    update_links(run, t0)


# ---------------------------------------------------------------------------- 2. commands take effect
def apply_commands(run, clock: Clock):
    """Plans computed one tick ago take effect now (axes switched off meanwhile keep
    ``u = 0``). Returns the plans that ran over the last period (for the ground
    station's estimate of ``d``), or None without a command delay."""
    st = run.st
    if not run.delay_ticks:
        return None
    previous = (st.plan_u.copy(), st.plan_t.copy())
    rows = np.flatnonzero(st.pend)
    if rows.size:
        live = rows[st.on[rows]]
        install(run, live, st.pend_u[live], st.pend_t[live], st.pend_final[live])
        st.pend[rows] = False
        update_links(run, clock.t0)  # a plan that arrives now ends its on-phase
    return previous


# ---------------------------------------------------------------------------- 3. the channel
def schedule(run, clock: Clock) -> Grants:
    """Heartbeats take their airtime; then the channel grants the samples of this tick."""
    st, t0, D = run.st, clock.t0, run.D
    run.ledger.heartbeats(t0, clock.t1)
    chan = run.chan
    chan.open_tick()  # the reserved frames are in: what is left goes to samples
    deadline = None
    if not run.everyone:
        deadline = np.where(st.link_on, deadline_of(st.link_start, st.last_ok, run.slack, run.Ts), np.inf)
    fields = None
    tel_len = np.zeros(D)
    if run.scheduler is None:
        granted = np.flatnonzero(st.link_on)
        offsets = np.zeros(granted.size)
    else:  # the scheduler needs every drone's telemetry length
        fields = run.frame_fields(run.batch.to_state(st.xi), D)  # every drone's position, velocity
        tel_len = mavlink.telemetry_lengths(*fields, signed=run.signed).astype(float)
        due = due_of(st.link_start, st.last_ok, run.Ts)
        off_end = _by_drone(np.minimum, np.where(st.on, np.inf, st.off_until), run.S)
        busy = _by_drone(np.maximum, np.where(st.on, st.plan_t[:, -1], -np.inf), run.S)  # planned arrivals
        req = Requests(t0, clock.tick, st.link_on.copy(), deadline, np.where(st.link_on, due, np.inf),
                       np.where(st.link_on, np.inf, off_end), np.where(st.link_on, busy, -np.inf))
        granted = run.scheduler.grant(req, lambda order: chan.fit(order, tel_len))
        early = granted[~st.link_on[granted]]
        if early.size:  # early wake-up: every axis of these drones switches on now
            rows = run.axis_rows(early)
            rows = rows[~st.on[rows]]
            wake(run, rows, np.full(rows.size, t0))
            run.early_wakes[early] += 1
            update_links(run, t0, commanded=True)
            deadline[early] = t0 + run.slack
        due = due_of(st.link_start[granted], st.last_ok[granted], run.Ts)  # early ones: due now
        offsets = chan.uplink_offsets(granted, tel_len)
        chan.add_delays(t0 - due + offsets)
        chan.count_tick(int(np.count_nonzero(st.link_on)), granted.size)
    if run.loss_chain is not None:  # Gilbert-Elliott: every drone's chain steps at every tick
        tel_ok, cmd_ok = run.loss_chain.frames_ok(clock.tick, granted)
    elif run.loss > 0 and granted.size:
        tel_ok = run.rng_channel.random(granted.size) >= run.loss
        cmd_ok = run.rng_channel.random(granted.size) >= run.loss
    else:
        tel_ok = cmd_ok = np.ones(granted.size, dtype=bool)
    return Grants(granted, offsets, tel_ok, cmd_ok, tel_len, fields, deadline)


def _by_drone(ufunc, values: np.ndarray, S: int) -> np.ndarray:
    """``ufunc`` (``np.logical_or``, ``np.minimum``, ...) over each drone's ``S`` axes:
    (k S,) -> (k,), axes stored drone by drone (column by column: numpy reduces a
    short last axis slowly)."""
    out = values[0::S].copy()
    for s in range(1, S):
        ufunc(out, values[s::S], out=out)
    return out


# ---------------------------------------------------------------------------- 4. the ground station
def plan(run, clock: Clock, g: Grants, previous) -> None:
    """Telemetry of the granted drones; the ground station plans each on-axis of the
    ones that arrived from the state it predicts for when its command acts; commands
    out. Drones without a fresh plan keep their last one (its switch and arrival
    commands still go out)."""
    st, tab, t0, S = run.st, run.tab, clock.t0, run.S
    granted, tel_ok, cmd_ok, tel_len = g.granted, g.tel_ok, g.cmd_ok, g.tel_len
    the_plan = (np.zeros(0, dtype=np.int64), np.zeros((0, st.plan_t.shape[1])), np.zeros((0, st.plan_t.shape[1])))
    if granted.size:
        rows = run.axis_rows(granted)
        if g.fields is None:  # the lengths of the frames sent (lost ones took airtime too)
            pos, vel = run.frame_fields(run.batch.rows_state(st.xi, rows), granted.size)
            tel_len[granted] = mavlink.telemetry_lengths(pos, vel, signed=run.signed)
        else:
            pos, vel = g.fields[0][granted], g.fields[1][granted]
        run.ledger.samples_sent(granted, tel_len, tel_ok, cmd_ok)
        if run.lossy:  # the ground station has the fresh state of ids, and answers those
            ids = granted[tel_ok]
            rows, pos, vel = rows[np.repeat(tel_ok, S)], pos[tel_ok], vel[tel_ok]
            keep = st.on[rows] & np.repeat(cmd_ok[tel_ok], S)
        else:
            ids = granted
            keep = st.on[rows]
        plan_rows = rows[keep]
        t_apply = t0 + run.delay_ticks * run.Ts
        if run.delay_ticks:  # plan from the state predicted for when the command acts
            d_hat = estimate_d(plan_rows, st.xi, st.gs_xi, st.gs_t, tab.order, tab.lam, tab.dmax, *previous,
                               tab.e_Ts, tab.psi_Ts, tab.psi_Ts_sq, float(t0), run.Ts)
            ahead = predict(plan_rows, st.xi, tab.order, tab.lam, st.plan_u, st.plan_t, d_hat, float(t0),
                            float(t0 + run.Ts), tab.e_Ts, tab.psi_Ts)
            x_plan = run.batch.to_state(ahead, plan_rows)
            # the prediction with d̂ = 0, for the nominal plan of the final stretch
            x_nominal = run.batch.to_state(predict(plan_rows, st.xi, tab.order, tab.lam, st.plan_u, st.plan_t,
                                                   np.zeros(plan_rows.size), float(t0), float(t0 + run.Ts),
                                                   tab.e_Ts, tab.psi_Ts), plan_rows)
            fresh = rows[st.on[rows]]
            st.gs_xi[fresh] = st.xi[fresh]
            st.gs_t[fresh] = t0
        else:
            x_plan = x_nominal = run.batch.rows_state(st.xi, plan_rows)
        started = time.perf_counter()
        K = st.plan_t.shape[1]
        if run.linear is None:
            p = run.plan_axes(plan_rows, x_plan)
            nominal = run.nominal_axes(plan_rows, x_nominal, p.switches.shape[1])
            run.timing["plan"] += time.perf_counter() - started
            # the plans as segments with absolute times (s): the nominal one if it is final, else the min-max one
            U, T, gone, final, cmd = settle_plans(plan_rows, p.sign, np.ascontiguousarray(p.switches, dtype=float),
                                                  p.t_go, nominal, tab.order, tab.umax, run.Ts, tab.final_span,
                                                  tab.t_max_used, st.entered, t_apply, K, run.mode)
            st.gone[plan_rows[gone]] = True
        else:  # one level held until the next command: a first segment that never ends
            level, _, _ = run.linear_plans(plan_rows, x_plan, run.batch.rows_state(st.xi, plan_rows))
            run.timing["plan"] += time.perf_counter() - started
            U, T = np.zeros((plan_rows.size, K)), np.full((plan_rows.size, K), np.inf)
            U[:, 0] = tab.umax[plan_rows] * level
            final, cmd = np.zeros(plan_rows.size, dtype=bool), np.zeros((plan_rows.size, K), dtype=bool)
        the_plan = (plan_rows, U, T)
        if run.ledger.log is not None:
            run.ledger.log.sample(ids, pos, vel, t0, the_plan, cmd_ok[tel_ok], granted[~tel_ok], g.offsets[tel_ok])
        # a final plan's switches and arrival past the first period go out in their own ticks
        st.final_open[plan_rows] = np.where(final, t_apply + run.Ts * (1 + FINAL_TOL), -np.inf)
        cmd &= ~final[:, None] | (T <= st.final_open[plan_rows, None])
        # extra commands: each switch, then the arrival (u -> 0), between two samples
        for j in range(K):
            run.ledger.plan_commands(plan_rows[cmd[:, j]], tab.drone_of, T[cmd[:, j], j], the_plan)
        if run.delay_ticks:
            st.pend[plan_rows] = True
            st.pend_u[plan_rows], st.pend_t[plan_rows] = U, T
            st.pend_final[plan_rows] = final
        else:
            install(run, plan_rows, U, T, final)
    if run.mode == PLAN:  # with plan frames the drones run the switches and arrivals on board
        return
    lo, hi = t0 + run.delay_ticks * run.Ts, t0 + (run.delay_ticks + 1) * run.Ts  # when this tick's commands act
    if run.mode == AT_SAMPLES:  # switches and arrivals on the tick grid: a tick is in one window only
        lo, hi = lo - 1e-9 * run.Ts, hi - 1e-9 * run.Ts
    if not run.everyone:  # drones without a fresh plan keep the last one: its switch and arrival commands
        ok = np.zeros(run.D, dtype=bool)
        ok[granted[tel_ok & cmd_ok]] = True
        _running_commands(run, np.flatnonzero(np.repeat(st.link_on & ~ok, S) & st.on), lo, hi, the_plan)
    if run.long_finals:  # final plans running open loop: their switches and arrival in this window
        waiting = ~st.on & (st.final_open > -np.inf) & (st.plan_t[:, -1] >= lo)
        waiting[the_plan[0]] = False  # (planned now: the first window's commands went out above)
        _running_commands(run, np.flatnonzero(waiting), lo, hi, the_plan)


def _running_commands(run, rows: np.ndarray, lo: float, hi: float, fresh) -> None:
    """The command frames of the running plans of the axes ``rows`` whose switches or
    arrival act in ``[lo, hi)`` (s; those of a final plan after its ``final_open``);
    ``fresh``: this tick's new plans (for the accelerations of the drones' other axes)."""
    if not rows.size:
        return
    st = run.st
    U, T, sent = st.plan_u[rows], st.plan_t[rows], st.final_open[rows]
    te_ = T[:, -1]
    for j in range(T.shape[1] - 1):
        sw = (T[:, j] >= lo) & (T[:, j] < hi) & (T[:, j] < te_) & (T[:, j] > sent)
        run.ledger.plan_commands(rows[sw], run.tab.drone_of, T[sw, j], fresh)
    ar = (te_ >= lo) & (te_ < hi) & (U[:, 0] != 0) & (te_ > sent)
    run.ledger.plan_commands(rows[ar], run.tab.drone_of, te_[ar], fresh)


# ---------------------------------------------------------------------------- 5. deadlines
def track_deadlines(run, clock: Clock, g: Grants) -> None:
    """A good sample ends a deadline miss; no good sample by the deadline starts one.
    Then the links that changed are recorded and the channel closes the tick."""
    st, t0 = run.st, clock.t0
    granted = g.granted
    if run.everyone:
        st.last_ok[granted] = t0
    else:
        ok = np.zeros(run.D, dtype=bool)
        ok[granted[g.tel_ok & g.cmd_ok]] = True
        if ok.any():
            done = ok & ~np.isnan(st.miss_from)
            if done.any():
                run.misses.end(np.flatnonzero(done), t0, st.miss_from)
            st.last_ok[ok] = t0
        late = st.link_on & ~ok & (g.deadline <= t0 + 1e-9 * run.Ts) & np.isnan(st.miss_from)
        if late.any():
            st.miss_from[late] = g.deadline[late]
            run.misses.count[late] += 1
    update_links(run, t0, tick_end=True)
    run.ledger.close_tick(granted, g.tel_len, g.tel_ok)


# ---------------------------------------------------------------------------- 6. dynamics
def integrate(run, clock: Clock) -> None:
    """Advance every axis to ``t1``: the wind of the tick's steps, then the exact
    dynamics (compiled), then the gauge histogram."""
    started = time.perf_counter()
    wind = run.wind_block(clock.k0, clock.n_steps)
    run.timing["wind"] += time.perf_counter() - started
    started = time.perf_counter()
    rec = run.recorder.block(clock.k0, clock.n_steps)
    integrate_tick(clock.k0, clock.n_steps, run.dt, run.worst, run.clip, wind, run.tab, run.st, rec, run.threads)
    run.gauges.add(run.st.gauge, run.st.entered)
    run.timing["dynamics"] += time.perf_counter() - started


def ticks(steps: int, m: int, dt: float):
    """The one clock: the sample ticks of a run of ``steps`` steps, ``m`` steps each
    (the last one may be shorter)."""
    for tick, k0 in enumerate(range(0, steps, m)):
        t0 = k0 * dt
        n_steps = min(m, steps - k0)
        yield Clock(tick, k0, n_steps, t0, t0 + n_steps * dt)

