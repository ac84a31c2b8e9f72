"""Bookkeeping of final plans of several sample periods (3-state axes, ``arrival_samples = 3``).

A final plan runs open loop to its arrival; its switches and arrival are command
frames of their own, each sent (and counted) once, in the tick where it acts, with
the accelerations of every axis of the drone; an axis woken while its final plan
runs continues its on-phase (docs/theory.md, Sections 6.2 and 6.4).
"""

from __future__ import annotations

import struct
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from fleet_sim.api import load
from fleet_sim.engine import Engine
from fleet_sim.ledger import TYPES, FrameBuffer
from fleet_sim.records import Record

ROOT = Path(__file__).resolve().parents[1]
MSG_IDS = {0: "HEARTBEAT", 32: "LOCAL_POSITION_NED", 76: "COMMAND_LONG", 77: "COMMAND_ACK",
           84: "SET_POSITION_TARGET_LOCAL_NED"}
LONG = TYPES.index("COMMAND_LONG")


class _Ticks:
    """Observer: each tick's start (s), the link switches (COMMAND_LONG) counted by then,
    and the axes on in an on-phase that a wake-up during its final plan continued."""

    def __init__(self):
        self.t0, self.long, self.continued = [], [], 0

    def __call__(self, view):
        st = view.state
        self.t0.append(view.clock.t0)
        self.long.append(int(view.engine.ledger.frames[LONG].sum()))
        self.continued += int(np.count_nonzero(st.on & ~np.isnan(st.on_from)))


def _run(overrides):
    scenario = load(ROOT / "scenarios" / "quadrotor-actuator-lag.toml", {"duration": 2.0, **overrides})
    sink, ticks = FrameBuffer(), _Ticks()
    engine = Engine(scenario, tlog=sink, observers=[ticks], record=Record(drones=scenario.fleet.drones, every=1))
    result = engine.run()
    return engine, result, sink.take(), ticks


def _kind(frame: bytes) -> str:
    return MSG_IDS[frame[7] | frame[8] << 8 | frame[9] << 16]


def _command_fields(frame: bytes):
    """(target drone, afx, afy, afz) of a SET_POSITION_TARGET_LOCAL_NED frame (MAVLink 2)."""
    payload = frame[10:10 + frame[1]]
    accel = struct.unpack_from("<3f", payload, 28)
    return payload[50] - 1, accel


@pytest.fixture(scope="module")
def alone():
    """The example on its unconstrained channel (every link-on drone sampled, wake_together)."""
    return _run({})


@pytest.fixture(scope="module")
def shared():
    """The example on a shared channel: a bitrate, the stagger scheduler's early wake-ups,
    no latency and no packet overhead (airtime = frame bytes), no backlog."""
    return _run({"channel.bitrate": 3e6, "channel.packet_overhead": 0, "scheduler.kind": "stagger"})


@pytest.mark.parametrize("case", ["alone", "shared"])
def test_every_frame_once(case, request):
    """The ledger's frames are the frames written, by type; no command is sent twice."""
    engine, result, frames, _ = request.getfixturevalue(case)
    assert result.frames == dict(Counter(_kind(f) for _, f in frames))
    commands = Counter((t, _command_fields(f)[0]) for t, f in frames if _kind(f) == "SET_POSITION_TARGET_LOCAL_NED")
    assert max(commands.values()) == 1
    assert int(result.per_axis["excursions"].sum()) == 0
    # the plans' own command frames exist: a final plan of 3 periods has switches past the first
    assert result.frames["SET_POSITION_TARGET_LOCAL_NED"] > result.frames["LOCAL_POSITION_NED"]


@pytest.mark.parametrize("case", ["alone", "shared"])
def test_phases_tile_the_run(case, request):
    """Each axis's on- and off-phases alternate and tile the run without overlap; each
    drone's link intervals never overlap."""
    engine, result, _, ticks = request.getfixturevalue(case)
    assert ticks.continued > 0  # axes were woken while their final plans ran
    duration = result.totals["duration"]
    for _, g in result.intervals.groupby(["drone", "axis"], observed=True):
        start, end, phase = g.start.to_numpy(), g.end.to_numpy(), g.phase.astype(str).to_numpy()
        assert start[0] == 0.0 and end[-1] == duration
        np.testing.assert_array_equal(start[1:], end[:-1])
        assert (phase[1:] != phase[:-1]).all()
    links = np.array(result.link_intervals)
    for d in range(result.scenario.fleet.drones):
        mine = links[links[:, 0] == d]
        assert (mine[:, 2] >= mine[:, 1]).all()
        assert (mine[1:, 1] >= mine[:-1, 2] - 1e-9 * engine.Ts).all()  # (t0 + Ts: the next tick, rounded)


@pytest.mark.parametrize("case", ["alone", "shared"])
def test_commands_carry_every_axis(case, request):
    """Every command frame carries the acceleration each axis of its drone runs until the
    drone's next command acts (with ``exact`` commands every change of the control is
    one): its new plan, the final plan another axis runs open loop, 0 after an arrival."""
    engine, result, frames, _ = request.getfixturevalue(case)
    Ts, dt, S = engine.Ts, engine.dt, engine.S
    delay = engine.delay_ticks * Ts
    telemetry = {(t, f[5] - 1) for t, f in frames if _kind(f) == "LOCAL_POSITION_NED"}
    acts = {}  # drone -> {time the command acts: its accelerations (the last frame of equal times)}
    for t, f in frames:
        if _kind(f) != "SET_POSITION_TARGET_LOCAL_NED":
            continue
        drone, accel = _command_fields(f)
        # an answer goes out with its sample (no latency here) and acts at the next command time
        at = np.floor(t / Ts + 1e-9) * Ts + delay if (t, drone) in telemetry else t
        acts.setdefault(drone, {})[at] = accel
    rows, u = result.inputs["rows"], result.inputs["u"]
    step_start = result.trajectory_time[1:] - dt  # u of a row is the control at its step's start
    ned = engine.ned_slots
    checked = 0
    for drone, by_time in acts.items():
        times = np.array(sorted(by_time))
        which = np.searchsorted(times, step_start + 1e-12, side="right") - 1
        inside = which >= 0
        for s in range(S):
            column = int(np.flatnonzero(rows == drone * S + s)[0])
            expect = np.array([by_time[times[k]][ned[s]] for k in which[inside]], dtype=np.float32)
            got = u[1:, column][inside].astype(np.float32)
            np.testing.assert_array_equal(got, expect)
            checked += int(np.count_nonzero(expect))
    assert checked > 0


def test_airtime_in_the_tick_of_each_frame(shared):
    """On the shared channel the airtime of a tick is the bytes of the frames sent in it:
    those stamped in the tick, with the link switches (COMMAND_LONG and its ACK) of the
    tick before (a final plan's later switches take their airtime in their own ticks)."""
    engine, result, frames, ticks = shared
    channel = result.channel
    assert channel["constrained"] and channel["backlog_ticks"] == 0
    t0 = np.array(ticks.t0)
    expect = np.zeros(t0.size)
    for t, f in frames:
        if _kind(f) in ("COMMAND_LONG", "COMMAND_ACK"):
            continue
        if t < result.totals["duration"]:  # (the commands acting after the run go on air as it ends)
            expect[int(np.searchsorted(t0, t, side="right")) - 1] += len(f)
    L = engine.frame_len
    switches = np.diff(np.concatenate([[0], ticks.long]))
    expect[1:] += switches[:-1] * (L["COMMAND_LONG"] + L["COMMAND_ACK"])
    got = channel["utilisation"].astype(float) * channel["budget_bytes"]
    np.testing.assert_allclose(got, expect, rtol=1e-6, atol=1e-3)
