"""The fused pass: the tick phases of independent drones, many ticks in one compiled call.

On an unconstrained channel without frame loss and without a frame log, every
drone that asks for a sample gets one and nothing couples the drones: a drone's
tick depends only on its own axes. So the engine runs blocks of ticks (a
*chunk*) in one compiled call, drone by drone on all cores, each drone through
the same phases in the same order as :mod:`fleet_sim.phases` (link policy,
commands taking effect, its sample and plan (min-max, or the nominal final one),
the dynamics), built from the same primitives of :mod:`fleet_sim.kernels`; the
results are equal to the tick-by-tick run, bit for bit (tested). Per chunk, Python makes the wind, counts the
heartbeats and collects the records the kernel left in small per-axis buffers.
"""

from __future__ import annotations

import math
import time

import numpy as np
import numba
from numba import njit, parallel_chunksize, prange

from policies._kernels import INNER, NO_REFCOUNT, serial_and_parallel
from policies.link import wants_off

from . import mavlink
from .kernels import (PARALLEL_WORK, advance_2, advance_3, advance_4, end_on_phase, estimate_d_one,
                      fleet_order, install_one, link_change, plan_one, predict_one, segments, settle_one, state_of,
                      wake_drone, wake_one, with_globals, write_plan)
from .ledger import heartbeats_in
from .phases import Clock

__all__ = ["run_fused", "chunk_ticks", "block_size"]

CHUNK_BYTES = 16 << 20  # wind of one chunk, at most (bytes)
BLOCK = 16  # drones per parallel work item, at most


def chunk_ticks(drones: int, period_steps: int, ticks: int, observers: bool) -> int:
    """Ticks per compiled call: as many as keep a chunk's wind within ``CHUNK_BYTES``
    (one tick when observers must see every tick)."""
    if observers:
        return 1
    per_tick = drones * 3 * 8 * period_steps
    return int(max(1, min(ticks, CHUNK_BYTES // max(per_tick, 1))))


def block_size(drones: int, threads: int) -> int:
    """Drones per parallel work item: ``BLOCK``, or fewer so that a small fleet still
    makes about four items per thread (10 drones on one block would run on one core)."""
    return int(min(BLOCK, max(1, drones // (4 * threads))))


def _drone_ticks(d, c0, n_ticks, m, steps, k_base, dt, Ts, S, delay, mode, together, worst, clip, overhead,
                 ned_slots, wind, tab, rule, st, rec, plans, out, scratch):
    """Drone ``d`` through the ticks ``c0 .. c0 + n_ticks - 1`` of a chunk whose wind row 0
    is step ``k_base``. ``plans``: the planner's tables; ``out``: the chunk's records
    and counters (see :func:`run_fused`); ``scratch``: arrays of the caller's to work in
    (this function allocates none, so it is compiled without reference counting:
    :data:`policies._kernels.NO_REFCOUNT`). Returns False if a telemetry value overflowed."""
    Z, la, lb, orient, span, Z0 = plans  # Z0: the nominal plans' coordinates (the full umax)
    (iv_n, iv_on, iv_start, iv_end, ln_n, ln_key, ln_start, ln_end, counts, hist, prev_u, prev_t, rows,
     at) = out
    # counts columns: samples, telemetry bytes, plan commands, link switches
    # the sample's position and velocity (3,) and the ground station's predictions with d̂ and with 0
    # (2, M: eigen-coordinates)
    pos, vel, ahead = scratch
    M, K = st.xi.shape[1], st.plan_t.shape[1]
    first = d * S
    for tk in range(n_ticks):
        tick = c0 + tk
        k0 = tick * m
        n_steps = min(m, steps - k0)
        t0 = k0 * dt
        # -- 1. the link policy: wake-ups, then the policy's switch-offs
        n = wake_drone(d, S, st.on, st.off_until, st.trigger, st.gauge, rule, st.link_on, together, t0,
                       st.phase_start, rows, at, first)
        for q in range(first, n):
            r = rows[q]
            on_start, off_start = wake_one(r, at[q], st.on, st.phase_start, st.off_until, st.trigger, st.on_from)
            if not math.isnan(on_start):  # the on-phase that its final plan ended
                _interval(r, True, on_start, off_start, iv_n, iv_on, iv_start, iv_end)
            if not math.isnan(off_start):
                _interval(r, False, off_start, at[q], iv_n, iv_on, iv_start, iv_end)
        if rule.window_period < math.inf:
            for i in range(first, first + S):
                if st.on[i] and wants_off(t0, rule.window_phase[i], rule.window_on, rule.window_period):
                    began = end_on_phase(i, st.phase_start, st.on_from)
                    _interval(i, True, began, t0, iv_n, iv_on, iv_start, iv_end)
                    st.on[i] = False
                    st.phase_start[i] = t0
                    st.off_until[i] = math.inf
                    st.plan_t[i, K - 1] = min(st.plan_t[i, K - 1], t0)
        _link(d, S, t0, Ts, tick * 3, st, ln_n, ln_key, ln_start, ln_end, counts)
        # -- 2. plans computed one tick ago take effect
        if delay:
            for i in range(first, first + S):
                for k in range(K):
                    prev_u[i, k], prev_t[i, k] = st.plan_u[i, k], st.plan_t[i, k]
            any_pend = False
            for i in range(first, first + S):
                if st.pend[i]:
                    any_pend = True
                    st.pend[i] = False
                    if st.on[i]:
                        u, c = segments(st.pend_u, st.pend_t, i)
                        write_plan(st.plan_u, st.plan_t, i, u, c)
                        install_one(i, c[3], st.pend_final[i], tab.off_time, st.entered, st.on, st.phase_start,
                                    st.off_until, st.on_from)
            if any_pend:
                _link(d, S, t0, Ts, tick * 3 + 1, st, ln_n, ln_key, ln_start, ln_end, counts)
        # -- 3./4. every drone that asks gets a sample; the ground station plans its on-axes
        if st.link_on[d]:
            pos[:] = 0.0
            vel[:] = 0.0
            for s in range(S):
                f = ned_slots[s]
                if f >= 0:
                    x0, x1 = state_of(tab.P, first + s, st.xi, first + s, tab.order[first + s])
                    pos[f] = np.float32(x0)
                    vel[f] = np.float32(x1)
            length = mavlink.telemetry_length(0, pos, vel, overhead)
            if length < 0:
                return False
            counts[d, 0] += 1
            counts[d, 1] += length
            t_apply = t0 + delay * Ts
            for i in range(first, first + S):
                if not st.on[i]:
                    continue
                if delay:  # plan from the state predicted for when the command acts
                    u, c = segments(prev_u, prev_t, i)  # the plan over the last period
                    d_hat = estimate_d_one(i, st.xi, st.gs_xi, st.gs_t, tab.order, tab.lam, tab.dmax, u, c, tab.e_Ts,
                                           tab.psi_Ts, tab.psi_Ts_sq, t0, Ts)
                    u, c = segments(st.plan_u, st.plan_t, i)  # the plan running now
                    predict_one(i, st.xi, tab.order, tab.lam, u, c, d_hat, t0, t0 + Ts, tab.e_Ts, tab.psi_Ts, ahead, 0)
                    predict_one(i, st.xi, tab.order, tab.lam, u, c, 0.0, t0, t0 + Ts, tab.e_Ts, tab.psi_Ts, ahead, 1)
                    x0, x1 = state_of(tab.P, i, ahead, 0, tab.order[i])
                    y0, y1 = state_of(tab.P, i, ahead, 1, tab.order[i])
                    for q in range(M):
                        st.gs_xi[i, q] = st.xi[i, q]
                    st.gs_t[i] = t0
                else:
                    x0, x1 = state_of(tab.P, i, st.xi, i, tab.order[i])
                    y0, y1 = x0, x1
                sg, tsw, tgo = plan_one(tab.model_of[i], x0, x1, Z, la, lb, orient, span)
                sg0, tsw0, tgo0 = 0.0, math.inf, math.inf  # a nominal plan only where an on-phase can end
                if tab.off_time[i] > 0:
                    sg0, tsw0, tgo0 = plan_one(tab.model_of[i], y0, y1, Z0, la, lb, orient, span)
                u, c, gone, final, entered, switch, arrive = settle_one(
                    sg, (tsw, math.inf, math.inf), tgo, (sg0, (tsw0, math.inf, math.inf), tgo0), tab.order[i],
                    tab.umax[i], Ts, tab.final_span[i], tab.t_max_used[i], t_apply, mode)
                if entered:
                    st.entered[i] = True
                if gone:
                    st.gone[i] = True
                counts[d, 2] += switch[0] + switch[1] + switch[2] + arrive
                if delay:
                    st.pend[i] = True
                    st.pend_final[i] = final
                    write_plan(st.pend_u, st.pend_t, i, u, c)
                else:
                    write_plan(st.plan_u, st.plan_t, i, u, c)
                    install_one(i, c[3], final, tab.off_time, st.entered, st.on, st.phase_start, st.off_until,
                                st.on_from)
            # -- 5. deadlines: every drone that asks gets its sample
            st.last_ok[d] = t0
        _link(d, S, t0, Ts, tick * 3 + 2, st, ln_n, ln_key, ln_start, ln_end, counts)
        # -- 6. the dynamics up to the next tick
        for i in range(first, first + S):
            order = tab.order[i]
            if order == 2:
                advance_2(i, k0, n_steps, k0 - k_base, dt, worst, clip, wind, tab, st, rec)
            elif order == 3:
                advance_3(i, k0, n_steps, k0 - k_base, dt, worst, clip, wind, tab, st, rec)
            else:
                advance_4(i, k0, n_steps, k0 - k_base, dt, worst, clip, wind, tab, st, rec)
            if st.entered[i]:
                hist[min(np.int64(st.gauge[i] / 0.01), hist.size - 1)] += 1
    return True


@njit(cache=True, **INNER)
def _interval(r, on, start, end, n, phase, starts, ends):
    """Record a phase of axis ``r`` that ended (into its row of the chunk's buffers)."""
    k = n[r]
    phase[r, k], starts[r, k], ends[r, k] = on, start, end
    n[r] = k + 1


@njit(cache=True, **INNER)
def _link(d, S, t0, Ts, key, st, n, keys, starts, ends, counts):
    """Record drone ``d``'s link switch, if any (``key`` orders the records as the
    tick-by-tick run makes them); a switch costs a COMMAND_LONG and a COMMAND_ACK, except
    a link on when the run starts (``t0 = 0``), which was switched on before it."""
    change, at, since = link_change(d, S, st.on, st.link_on, st.phase_start, st.link_start, t0, Ts)
    if change > 0 and t0 > 0.0:
        counts[d, 3] += 1
    elif change < 0:
        k = n[d]
        keys[d, k], starts[d, k], ends[d, k] = key, since, at
        n[d] = k + 1
        counts[d, 3] += 1


def _chunk(c0, n_ticks, m, steps, k_base, dt, Ts, S, delay, mode, together, worst, clip, overhead, ned_slots,
           wind, tab, rule, st, rec, plans, out, block, block_hist, ok):
    """Every drone through a chunk of ticks, blocks of ``block`` drones in parallel."""
    D = st.link_on.size
    n_blocks = (D + block - 1) // block
    for b in prange(n_blocks):
        iv_n, iv_on, iv_start, iv_end, ln_n, ln_key, ln_start, ln_end, counts, hist, prev_u, prev_t, rows, at = out
        mine = (iv_n, iv_on, iv_start, iv_end, ln_n, ln_key, ln_start, ln_end, counts, block_hist[b], prev_u, prev_t,
                rows, at)
        scratch = (np.zeros(3), np.zeros(3), np.zeros((2, st.xi.shape[1])))
        for d in range(b * block, min(D, (b + 1) * block)):
            if not _drone_ticks(d, c0, n_ticks, m, steps, k_base, dt, Ts, S, delay, mode, together, worst, clip,
                                overhead, ned_slots, wind, tab, rule, st, rec, plans, mine, scratch):
                ok[0] = False


_drone_ticks_2 = njit(cache=True, error_model="numpy", **NO_REFCOUNT)(
    with_globals(_drone_ticks, "_2", advance_3=advance_2, advance_4=advance_2))
"""The build of :func:`_drone_ticks` that the pass runs: it takes fleets whose axes all
have order 2 (:class:`~fleet_sim.engine.Engine`), so the builds of ``_advance`` for
orders 3 and 4 would never run and are not compiled."""
_chunk_serial, _chunk_parallel = serial_and_parallel(with_globals(_chunk, "_2", _drone_ticks=_drone_ticks_2))


def run_fused(run, progress=None) -> None:
    """Run the whole scenario of ``run`` (an :class:`~fleet_sim.engine.Engine` whose state
    is set up) in chunks of ticks (see the module docstring)."""
    sc, st, tab = run.sc, run.st, run.tab
    if fleet_order(tab) != 2:
        raise ValueError("the compiled pass runs fleets whose axes all have order 2")
    steps, m, dt, D, S, N = sc.steps, run.period_steps, run.dt, run.D, run.S, run.N
    ticks = -(-steps // m)
    per_chunk = chunk_ticks(D, m, ticks, bool(run.observers))
    cap = 2 * per_chunk + 2  # phases an axis can end in a chunk (at most two a tick)
    iv_n, iv_on = np.zeros(N, dtype=np.int64), np.zeros((N, cap), dtype=np.bool_)
    iv_start, iv_end = np.zeros((N, cap)), np.zeros((N, cap))
    ln_n, ln_key = np.zeros(D, dtype=np.int64), np.zeros((D, cap), dtype=np.int64)
    ln_start, ln_end = np.zeros((D, cap)), np.zeros((D, cap))
    counts = np.zeros((D, 4), dtype=np.int64)
    threads = run.threads and N * m * per_chunk >= PARALLEL_WORK
    block = block_size(D, numba.get_num_threads() if threads else 1)
    n_blocks = -(-D // block)
    block_hist = np.zeros((n_blocks, run.gauges.counts.size), dtype=np.int64)
    prev_u, prev_t = np.zeros_like(st.plan_u), np.zeros_like(st.plan_t)  # the plans of the last period
    rows, at = np.zeros(N, dtype=np.int64), np.zeros(N)
    out = (iv_n, iv_on, iv_start, iv_end, ln_n, ln_key, ln_start, ln_end, counts, block_hist[0], prev_u, prev_t,
           rows, at)
    planner = run.planner
    plans = (planner._Z, planner._la, planner._lb, planner._orient, planner._span, run.nominal._Z)
    ned = np.asarray(run.ned_slots, dtype=np.int64)
    overhead = mavlink.HEADER_LEN + mavlink.CRC_LEN + (mavlink.SIGNATURE_LEN if run.signed else 0)
    ok = np.ones(1, dtype=np.bool_)
    kernel = _chunk_parallel if threads else _chunk_serial
    for c0 in range(0, ticks, per_chunk):
        n_ticks = min(per_chunk, ticks - c0)
        k_base = c0 * m
        n_steps = min(n_ticks * m, steps - k_base)
        started = time.perf_counter()
        wind = run.wind_block(k_base, n_steps)
        run.timing["wind"] += time.perf_counter() - started
        started = time.perf_counter()
        rec = run.recorder.block(k_base, n_steps)
        iv_n[:] = 0
        ln_n[:] = 0
        counts[:] = 0
        with parallel_chunksize(1):
            kernel(c0, n_ticks, m, steps, k_base, dt, run.Ts, S, run.delay_ticks, run.mode, run.together,
                   run.worst, run.clip, overhead, ned, wind, tab, run.rule, st, rec, plans, out, block, block_hist, ok)
        run.timing["dynamics"] += time.perf_counter() - started
        if not ok[0]:
            raise ValueError("LOCAL_POSITION_NED: a state value exceeds float32: the fleet diverged")
        _collect(run, c0, n_ticks, m, steps, dt, out)
        if run.observers:  # one tick a chunk then
            run.observe(Clock(c0, k_base, n_steps, k_base * dt, k_base * dt + n_steps * dt), None)
        if progress is not None:
            progress(k_base + n_steps, steps)
    run.gauges.counts += block_hist.sum(0)


def _collect(run, c0, n_ticks, m, steps, dt, out) -> None:
    """A chunk's records into the run's logs and ledger."""
    iv_n, iv_on, iv_start, iv_end, ln_n, ln_key, ln_start, ln_end, counts = out[:9]
    N = iv_n.size
    cap = iv_on.shape[1]
    if iv_n.any():
        mask = np.arange(cap)[None, :] < iv_n[:, None]
        rows = np.broadcast_to(np.arange(N)[:, None], mask.shape)[mask]
        run.intervals.add_records(rows, iv_on[mask], iv_start[mask], iv_end[mask])
    if ln_n.any():
        mask = np.arange(cap)[None, :] < ln_n[:, None]
        drones = np.broadcast_to(np.arange(ln_n.size)[:, None], mask.shape)[mask]
        key = ln_key[mask]
        order = np.lexsort((drones, key))  # as the tick-by-tick run records them
        run.links.add(drones[order], ln_start[mask][order], ln_end[mask][order])
    ledger = run.ledger
    ledger.count_samples(counts[:, 0], counts[:, 1])
    ledger.count_plan_commands(counts[:, 2])
    if not run.onboard:  # (no scheduler here: no early wake-up is commanded)
        ledger.count_link_switches(counts[:, 3])
    k0 = np.arange(c0, c0 + n_ticks) * m  # the first step of every tick of the chunk
    t0 = k0 * dt
    t1 = t0 + np.minimum(m, steps - k0) * dt  # as the tick-by-tick run computes them
    ledger.count_heartbeats(heartbeats_in(t0[:, None], t1[:, None], run.hb_phase).sum(0))
