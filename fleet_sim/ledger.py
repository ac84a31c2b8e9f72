"""The traffic ledger: every frame of a run passes here once.

A frame is entered once, when it is sent; the ledger turns it into everything
that depends on it: the frame and byte counts by message type and drone, the lost
frames, the channel's airtime (:class:`fleet_sim.channel.Channel`), and, when a run
writes one, the frame itself for the tlog or a live stream (a :class:`FrameLog`).
Radio energy follows from the airtime (or, without a bitrate, from the link-on
time) when the run ends.

Message types and who sends them:

=================================  =========  =============================================
``LOCAL_POSITION_NED``             drone      telemetry: one per granted sample (all axes)
``SET_POSITION_TARGET_LOCAL_NED``  ground     the command answering a sample (``[channel]
                                              commands``: with ``"exact"`` one more at a plan's
                                              switch or arrival between two samples; with
                                              ``"at-samples"`` one at a tick where a stale plan
                                              switches; with ``"plan"`` none), and those of a
                                              final plan (in the tick where each acts)
``COMMAND_LONG``                   ground     link switch (SET_MESSAGE_INTERVAL; none for
                                              a link on when the run starts; with
                                              ``[channel] switching = "onboard"`` only an
                                              early wake-up)
``COMMAND_ACK``                    drone      its answer
``HEARTBEAT``                      both       1 Hz per system, staggered over the second
=================================  =========  =============================================
"""

from __future__ import annotations

import math

import numpy as np

from . import mavlink
from .kernels import control_level
from .loss import BurstLog
from .kernels import PLAN

__all__ = ["Ledger", "FrameLog", "TYPES", "heartbeats_in", "heartbeat_times"]

TELEMETRY, COMMAND, LONG, ACK, HEARTBEAT = range(5)
TYPES = ("LOCAL_POSITION_NED", "SET_POSITION_TARGET_LOCAL_NED", "COMMAND_LONG", "COMMAND_ACK", "HEARTBEAT")


def heartbeats_in(t0: float, t1: float, phase: np.ndarray) -> np.ndarray:
    """Heartbeats each system sends in ``[t0, t1)`` (s): 1 Hz at ``phase + k`` s, k >= 0
    (``t0``, ``t1`` broadcast against ``phase``: a column of intervals gives a row each)."""
    return np.ceil(t1 - phase - 1e-9).astype(np.int64) - np.ceil(t0 - phase - 1e-9).astype(np.int64)


def heartbeat_times(t0: float, t1: float, phase: np.ndarray):
    """(system, time) of every heartbeat in ``[t0, t1)``, in time order."""
    out = []
    for k in range(math.ceil(t0 - 1.0 - 1e-9), math.ceil(t1 + 1e-9)):
        times = k + phase
        for i in np.flatnonzero((times >= t0 - 1e-9) & (times < t1 - 1e-9) & (times >= 0)).tolist():
            out.append((i, float(times[i])))
    return sorted(out, key=lambda it: it[1])


class Ledger:
    """Counts, bytes, airtime and (optionally) the frames of one run.

    Parameters
    ----------
    drones : int
    channel : Channel
        Takes the airtime of every frame.
    frame_len : dict
        Bytes of the frames whose length does not depend on their values, by type.
    log : FrameLog, optional
        Receives every frame for the tlog or a live stream.
    hb_phase : ndarray (drones + 1,)
        Heartbeat phase of each system (s past the second; 0: the ground station).
    slack : int
        The design's ``lost_frames``: :attr:`bursts` counts the bursts of lost samples
        longer than it apart.
    """

    def __init__(self, drones: int, channel, frame_len: dict, log=None, hb_phase=None, slack: int = 0):
        self.D = drones
        self.channel = channel
        self.len = frame_len
        self.log = log
        self.hb_phase = np.arange(drones + 1) / (drones + 1) if hb_phase is None else hb_phase
        # frames and bytes delivered, and frames lost, by type and drone (the drone
        # sent it, or it was sent to the drone); the ground station's heartbeats apart
        self.frames = np.zeros((len(TYPES), drones), dtype=np.int64)
        self.bytes = np.zeros((len(TYPES), drones), dtype=np.int64)
        self.lost = np.zeros((len(TYPES), drones), dtype=np.int64)
        self.lost_bytes = 0  # bytes of the lost frames (they took airtime)
        self.samples = np.zeros(drones, dtype=np.int64)  # samples granted (telemetry sent)
        self.gcs_heartbeats = 0
        self.bursts = BurstLog(drones, slack)  # runs of consecutive lost samples

    # ------------------------------------------------------------------ frames
    def heartbeats(self, t0: float, t1: float) -> None:
        """Every system's heartbeats in ``[t0, t1)`` (s); airtime in this tick."""
        hb = heartbeats_in(t0, t1, self.hb_phase)
        self.count_heartbeats(hb)
        if self.channel.constrained and hb.any():
            L = self.len["HEARTBEAT"]
            self.channel.reserve(up=(np.repeat(np.arange(self.D), hb[1:]), L))
            for _ in range(int(hb[0])):
                self.channel.reserve(down=(None, L))

    def count_heartbeats(self, hb: np.ndarray) -> None:
        """Heartbeats per system (ground station first), delivered."""
        self.gcs_heartbeats += int(hb[0])
        self.frames[HEARTBEAT] += hb[1:]
        self.bytes[HEARTBEAT] += hb[1:] * self.len["HEARTBEAT"]

    def link_switch(self, drones: np.ndarray, times, on: bool, frames: bool = True) -> None:
        """Links of ``drones`` switched on or off at ``times`` (s): with ``frames`` (the
        ground station commands the switch), a COMMAND_LONG down and a COMMAND_ACK up for
        each (airtime in the next tick); without, the drones switched themselves."""
        if not drones.size:
            return
        if not on:  # a burst of lost samples ends with the link-on phase
            self.bursts.end(drones)
        if not frames:
            return
        self.count_link_switches(np.bincount(drones, minlength=self.D))
        self.channel.reserve(up=(drones, self.len["COMMAND_ACK"]), down=(drones, self.len["COMMAND_LONG"]),
                             next_tick=True)
        if self.log is not None:
            (self.log.link_on if on else self.log.link_off)(drones, times)

    def count_link_switches(self, per_drone: np.ndarray) -> None:
        for kind in (LONG, ACK):
            self.frames[kind] += per_drone
            self.bytes[kind] += per_drone * self.len[TYPES[kind]]

    def samples_sent(self, granted: np.ndarray, tel_len: np.ndarray, tel_ok: np.ndarray, cmd_ok: np.ndarray) -> None:
        """The telemetry of the granted drones (``tel_len`` (D,) bytes) and the commands
        answering the ones that arrived; ``tel_ok``, ``cmd_ok`` (per granted drone): not
        lost. Lost frames took airtime too. (Their airtime is taken by :meth:`close_tick`.)"""
        if not granted.size:
            return
        self.samples[granted] += 1
        ok = tel_ok & cmd_ok
        self.bursts.samples(granted[~ok], granted[ok])
        delivered = granted[tel_ok]
        answered = granted[tel_ok & cmd_ok]
        self.frames[TELEMETRY, delivered] += 1
        self.bytes[TELEMETRY, delivered] += tel_len[delivered].astype(np.int64)
        self.frames[COMMAND, answered] += 1
        self.bytes[COMMAND, answered] += self.len["SET_POSITION_TARGET_LOCAL_NED"]
        lost_tel = granted[~tel_ok]
        lost_cmd = granted[tel_ok & ~cmd_ok]
        if lost_tel.size or lost_cmd.size:
            self.lost[TELEMETRY, lost_tel] += 1
            self.lost[COMMAND, lost_cmd] += 1
            self.lost_bytes += int(tel_len[lost_tel].sum()) + lost_cmd.size * self.len["SET_POSITION_TARGET_LOCAL_NED"]

    def count_samples(self, samples: np.ndarray, tel_bytes: np.ndarray) -> None:
        """Samples per drone with their telemetry bytes, all delivered and answered."""
        self.samples += samples
        self.frames[TELEMETRY] += samples
        self.bytes[TELEMETRY] += tel_bytes
        self.frames[COMMAND] += samples
        self.bytes[COMMAND] += samples * self.len["SET_POSITION_TARGET_LOCAL_NED"]

    def plan_commands(self, rows: np.ndarray, drone_of: np.ndarray, times, plan) -> None:
        """A command frame per plan switch or arrival acting in the next tick (its airtime
        is that tick's)."""
        if not rows.size:
            return
        drones = drone_of[rows]
        self.count_plan_commands(np.bincount(drones, minlength=self.D))
        self.channel.reserve(down=(drones, self.len["SET_POSITION_TARGET_LOCAL_NED"]), next_tick=True)
        if self.log is not None:
            self.log.commands(rows, times, plan)

    def count_plan_commands(self, per_drone: np.ndarray) -> None:
        self.frames[COMMAND] += per_drone
        self.bytes[COMMAND] += per_drone * self.len["SET_POSITION_TARGET_LOCAL_NED"]

    def close_tick(self, granted: np.ndarray, tel_len: np.ndarray, answered: np.ndarray) -> None:
        """End the tick on the channel: the granted samples' telemetry and their answers."""
        self.channel.close_tick(granted, tel_len, answered)

    def after_tick(self, t0: float, t1: float, Ts: float) -> None:
        """The tick ``[t0, t1)`` is integrated: its heartbeats go to the frame log, and the
        frames stamped before the previous tick are written."""
        if self.log is not None:
            self.log.heartbeats(t0, t1)
            self.log.flush(until=t0 - Ts)

    def finish(self) -> None:
        """The run ended: the channel accounts the frames reserved past its last tick,
        and the frame log writes what it holds."""
        self.channel.finish()
        self.bursts.end(np.arange(self.D))
        if self.log is not None:
            self.log.flush()

    # ----------------------------------------------------------------- results
    def per_type(self) -> tuple[dict, dict, dict]:
        """Frames delivered, their bytes, and frames lost, by message type."""
        frames = {name: int(self.frames[k].sum()) for k, name in enumerate(TYPES)}
        frames["HEARTBEAT"] += self.gcs_heartbeats
        nbytes = {name: int(self.bytes[k].sum()) for k, name in enumerate(TYPES)}
        nbytes["HEARTBEAT"] += self.gcs_heartbeats * self.len["HEARTBEAT"]
        lost = {TYPES[k]: int(self.lost[k].sum()) for k in (TELEMETRY, COMMAND)}
        return frames, nbytes, lost

    def per_drone(self) -> dict[str, np.ndarray]:
        """Per drone: samples, frames and bytes delivered (sent by it or to it), lost frames."""
        return {"samples": self.samples.copy(), "messages": self.frames.sum(0), "bytes": self.bytes.sum(0),
                "lost_frames": self.lost.sum(0)}

    def burst_columns(self) -> dict[str, np.ndarray]:
        """Per drone: bursts of lost samples, the longest (samples), those longer than the slack."""
        b = self.bursts
        return {"loss_bursts": b.count.copy(), "longest_loss_burst": b.longest.copy(),
                "loss_bursts_beyond_slack": b.beyond.copy()}


class FrameLog:
    """The frames of a run for the tlog, encoded in time order.

    Frames are queued as (time, how to encode) and encoded when written, so each
    system's sequence numbers advance in the order its frames go on air. The plan
    commands of the last samples may be stamped up to one sample period after the
    end of the run (with a latency or a bitrate); they are written, and counted,
    like every other frame (README, "Outputs of fleet-sim run").

    Parameters
    ----------
    mav : MavlinkFleet
    tlog : TlogWriter-like
        ``write(t_s, frame)``.
    engine : Engine
        For the plans' axes (drone, NED field, ``umax``), the sample rate and latency.
    """

    def __init__(self, mav, tlog, engine):
        self.e = engine
        self.mav = mav
        self.tlog = tlog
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
            ti = t + float(offsets[i])
            tc = ti + lat  # the answer goes out once the telemetry is in
            if e.mode == PLAN:  # the whole plan in the frame
                fields = self._plan_fields(plan, d, t_apply)
                encode = lambda d=d, f=fields, tc=tc: self.mav.plan_command(d, tc, *f)  # noqa: E731
            else:
                a = self._accel(plan, d, t_apply)
                encode = lambda d=d, a=a, tc=tc: self.mav.command(d, tc, a)  # noqa: E731
            self._add(ti, lambda d=d, p=pos[i], v=vel[i], ti=ti: [self.mav.telemetry(d, ti, p, v)])
            if delivered[i]:
                self._add(tc, lambda encode=encode: [encode()])
            else:
                self._add(tc, lambda encode=encode: self._drop(encode()))

    @staticmethod
    def _drop(frame) -> list:
        return []

    def commands(self, axis_rows, times, plan) -> None:
        """A command frame per plan switch or arrival, with the acceleration after it."""
        e = self.e
        lead = e.sc.channel.latency  # sent one latency ahead, so that it acts on time
        for r, t in zip(axis_rows.tolist(), np.asarray(times).tolist()):
            d = int(e.tab.drone_of[r])
            a = self._accel(plan, d, t + 1e-12)
            ts = max(t - lead, 0.0)
            self._add(ts, lambda d=d, ts=ts, a=a: [self.mav.command(d, ts, a)])

    def _accel(self, plan, drone: int, t: float) -> np.ndarray:
        """Commanded acceleration (m/s^2, NED fields) of every axis of ``drone`` at ``t``
        (s): the new plans ``plan`` (axis rows and their segments ``(rows, plan_u,
        plan_t)``, acting by ``t``) where the drone has them, the running ones elsewhere
        (a final plan that runs open loop, an arrived one: 0)."""
        e = self.e
        rows, plan_u, plan_t = plan
        new = dict(zip(rows.tolist(), range(rows.size)))
        acc = np.zeros(3)
        for r in range(drone * e.S, (drone + 1) * e.S):
            f = e.ned_slots[e.tab.slot_of[r]]
            if f < 0:
                continue
            k = new.get(r)
            u, c, i = (e.st.plan_u, e.st.plan_t, r) if k is None else (plan_u, plan_t, k)
            if t < c[i, -1]:
                acc[f] = control_level(t, u, c, i, e.tab.order[r])
        return acc

    def _plan_fields(self, plan, drone: int, t_apply: float):
        """Per NED field of ``drone``'s planned axes: first-arc acceleration (m/s^2), switch
        and arrival instants (s after ``t_apply``, when the command acts; ``inf``: never),
        as :meth:`MavlinkFleet.plan_command` takes them; ``plan``: axis rows and their
        segments ``(rows, plan_u, plan_t)``, of 2-state axes (one switch each: the only
        plans the frame holds)."""
        e = self.e
        rows, plan_u, plan_t = plan
        acc, t_sw, t_arr = np.zeros(3), np.zeros(3), np.zeros(3)
        for k in np.flatnonzero(e.tab.drone_of[rows] == drone).tolist():
            f = e.ned_slots[e.tab.slot_of[rows[k]]]
            if f >= 0 and plan_t[k, -1] > t_apply:
                acc[f] = plan_u[k, 0]
                t_sw[f] = max(plan_t[k, 0] - t_apply, 0.0)
                t_arr[f] = plan_t[k, -1] - t_apply
        return acc, t_sw, t_arr

    def heartbeats(self, t0: float, t1: float) -> None:
        for system, t in heartbeat_times(t0, t1, self.e.hb_phase):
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
                self.tlog.write(t, frame)
            n += 1
        del self.pending[:n]


class FrameBuffer:
    """A frame sink that keeps the frames written to it until they are taken: how a live
    stream gets each tick's channel frames (an engine observer takes them after the tick).

    It receives exactly what a tlog would (:class:`FrameLog` writes to it), and adds
    nothing to the run's counts: frames are counted by the :class:`Ledger` whether or not
    anything is written.
    """

    def __init__(self):
        self._frames: list[tuple[float, bytes]] = []

    def write(self, t_s: float, frame: bytes) -> None:
        """Keep ``frame`` (bytes), stamped ``t_s`` (s of simulation time)."""
        self._frames.append((t_s, frame))

    def take(self) -> list[tuple[float, bytes]]:
        """The frames written since the last call, in time order, as ``(t_s, bytes)``."""
        frames, self._frames = self._frames, []
        return frames


class FrameSinks:
    """Several frame sinks as one (a tlog and a live stream's :class:`FrameBuffer`): each
    frame is written to every sink, in the order given."""

    def __init__(self, sinks):
        self.sinks = tuple(sinks)

    def write(self, t_s: float, frame: bytes) -> None:
        for sink in self.sinks:
            sink.write(t_s, frame)
