"""The shared half-duplex radio: airtime per sample tick, packets, backlog, delays.

Model
-----
Time is the engine's grid of sample ticks ``[t, t + Ts)``. In a tick the drones'
radios send their frames (telemetry, COMMAND_ACK, HEARTBEAT), then the ground
station's radio sends its frames (the commands answering the samples, COMMAND_LONG,
its HEARTBEAT); one medium carries both directions, one transmitter at a time. A
tick holds ``budget = (Ts - 2 latency) * bitrate / 8`` bytes of airtime (the round
trip's two latencies leave the rest), so every command answering a sample is on
the drone before the next tick, where it acts.

A transmitter sends the frames it has in one tick in radio packets: with
``packing`` as few packets as ``max_packet`` bytes each allow (``ceil(bytes /
max_packet)``), otherwise one per frame; every packet adds ``packet_overhead``
bytes of airtime. Airtime (s) = air bytes x 8 / bitrate.

Frames that do not answer a sample (heartbeats, link switching, a plan's switch
and arrival commands) are *reserved*: their airtime is taken from the tick first
(the reserved uplink frames go on air before the telemetry). The scheduler then
grants samples into what is left (:meth:`Channel.fit`, which charges each sample's
telemetry in packets of its own and the commands packed together: never less than
the exact airtime, so a granted sample always fits). Reserved frames beyond the
budget stay queued and take the start of the next ticks (the backlog); samples
get only what the backlog leaves.

Without a bitrate the channel is unconstrained: every request fits, and there
is no radio (no airtime, packets or overhead) to account, so reserving and
closing a tick do nothing.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["Channel", "QUEUE_DELAY_BINS"]

QUEUE_DELAY_BINS = 400
"""Queueing-delay histogram: bins of ``Ts / 20`` up to ``20 Ts``, the last one open."""


class Channel:
    """Airtime accounting of one run.

    Parameters
    ----------
    spec : ChannelSpec
    drones : int
    Ts : float
        Sample period, s.
    command_len : int
        Bytes of one command frame (SET_POSITION_TARGET_LOCAL_NED, signature included).
    ticks : int
        Number of ticks of the run (sizes the utilisation record).
    """

    def __init__(self, spec, drones: int, Ts: float, command_len: int, ticks: int):
        self.spec = spec
        self.D = drones
        self.Ts = Ts
        self.cmd = command_len
        self.oh = spec.packet_overhead
        self.maxp = spec.max_packet
        self.constrained = spec.bitrate is not None
        self.budget = (Ts - 2 * spec.latency) * spec.bitrate / 8.0 if self.constrained else math.inf
        self.byte_time = 8.0 / spec.bitrate if self.constrained else 0.0  # s per air byte
        # frames of the current tick and of the next one (reserved)
        self._now = _Frames(drones)
        self._next = _Frames(drones)
        self.backlog = 0.0  # air bytes still queued from earlier ticks
        self.tx_air = np.zeros(drones)  # air bytes each drone's radio sent
        self.rx_air = np.zeros(drones)  # air bytes of the frames sent to each drone
        self.overhead = 0.0  # packet-overhead bytes in all
        self.air_total = 0.0
        self.utilisation = np.zeros(ticks, dtype=np.float32)
        self.drones_on = np.zeros(ticks, dtype=np.int32)  # per tick: drones whose link is on
        self.granted = np.zeros(ticks, dtype=np.int32)  # per tick: samples granted
        self.backlog_ticks = 0
        self.delay_hist = np.zeros(QUEUE_DELAY_BINS, dtype=np.int64)
        self.delay_max = 0.0
        self.delay_sum = 0.0
        self.delay_count = 0
        self._tick = 0
        self._reserved_up = 0.0
        self._free = self.budget

    # ------------------------------------------------------------ air bytes
    def _air(self, nbytes, nframes):
        """Air bytes of ``nbytes`` frame bytes in ``nframes`` frames from one transmitter."""
        if self.spec.packing:
            packets = np.ceil(np.asarray(nbytes, dtype=float) / self.maxp)
        else:
            packets = np.asarray(nframes, dtype=float)
        return nbytes + self.oh * packets

    # ------------------------------------------------------------- reserving
    def reserve(self, *, up=None, down=None, next_tick: bool = False) -> None:
        """Reserve frames of ``nbytes`` bytes each: ``up = (drones, nbytes)`` sent by
        ``drones`` (one frame per entry), ``down = (drones, nbytes)`` sent by the ground
        station to ``drones`` (``None``: one broadcast frame); in this tick or, with
        ``next_tick``, in the next one."""
        if not self.constrained:
            return
        frames = self._next if next_tick else self._now
        if up is not None:
            drones, nbytes = up  # nbytes: bytes of each frame (one length for all)
            if len(drones):
                count = np.bincount(drones, minlength=self.D)
                frames.up_bytes += nbytes * count
                frames.up_frames += count
        if down is not None:
            drones, nbytes = down
            if drones is None:  # a broadcast
                frames.down_bytes += nbytes
                frames.down_frames += 1
            elif len(drones):
                frames.down_bytes += nbytes * len(drones)
                frames.down_frames += len(drones)
                frames.rx_bytes += nbytes * np.bincount(drones, minlength=self.D)

    def open_tick(self) -> float:
        """Start a tick (after its reserved frames are in); returns the air bytes
        left for samples (``inf`` when unconstrained)."""
        if not self.constrained:
            return self._free
        f = self._now
        self._reserved_up = float(self._air(f.up_bytes, f.up_frames).sum())
        reserved = self._reserved_up + float(self._air(f.down_bytes, f.down_frames))
        self._free = self.budget - self.backlog - reserved
        return self._free

    def _own_packets(self, tel_len):
        """Air bytes of telemetry frames sent in packets of their own."""
        packets = np.ceil(np.asarray(tel_len, dtype=float) / self.maxp) if self.spec.packing else 1.0
        return tel_len + self.oh * packets

    def fit(self, order: np.ndarray, tel_len: np.ndarray) -> int:
        """How many of the drones ``order`` (taken from the front) fit in this tick.

        ``tel_len`` (D,) are the bytes of each drone's telemetry frame now.
        """
        if not self.constrained or order.size == 0:
            return int(order.size)
        free = self._free
        if free <= 0:
            return 0
        k = np.arange(1, order.size + 1)
        up = np.cumsum(self._own_packets(tel_len[order]))
        down = k * self.cmd + self.oh * (np.ceil(k * self.cmd / self.maxp) if self.spec.packing else k)
        return int(np.searchsorted(up + down, free * (1 + 1e-12), side="right"))

    def slots(self, tel_len: float, commands: int, background: float) -> int:
        """Samples a tick always holds (at least 1): each with a ``tel_len``-byte
        telemetry packet and ``commands`` command frames, next to ``background``
        air bytes of other traffic; one spare downlink packet allows for the
        reserved and the new commands starting separate packets."""
        if not self.constrained:
            return self.D
        k = np.arange(1, self.D + 1)
        down = k * commands * self.cmd
        packets = np.ceil(down / self.maxp) + 1 if self.spec.packing else k * commands
        need = k * self._own_packets(float(tel_len)) + down + self.oh * packets + background
        return max(1, int(np.count_nonzero(need <= self.budget)))

    def uplink_offsets(self, granted: np.ndarray, tel_len: np.ndarray) -> np.ndarray:
        """Time (s) from the tick until each granted drone's telemetry goes on air."""
        if not self.constrained:
            return np.zeros(granted.size)
        ahead = self.backlog + self._reserved_up + np.concatenate(
            [[0.0], np.cumsum(self._own_packets(tel_len[granted]))[:-1]])
        return ahead * self.byte_time

    def close_tick(self, granted: np.ndarray, tel_len: np.ndarray, answered: np.ndarray) -> None:
        """End the tick: the granted drones sent their telemetry (``tel_len`` bytes),
        and the ground station answered those flagged in ``answered`` with a command."""
        if not self.constrained:
            self._tick += 1
            return
        f = self._now
        f.up_bytes[granted] += tel_len[granted]  # a drone is granted once a tick
        f.up_frames[granted] += 1
        answer = granted[answered]
        f.down_bytes += answer.size * self.cmd
        f.down_frames += answer.size
        f.rx_bytes[answer] += self.cmd
        up_air = self._air(f.up_bytes, f.up_frames)
        down_air = float(self._air(f.down_bytes, f.down_frames))
        self.tx_air += up_air
        if f.down_bytes > 0:
            self.rx_air += f.rx_bytes * (down_air / f.down_bytes)
        tick_air = float(up_air.sum()) + down_air
        self.overhead += tick_air - float(f.up_bytes.sum()) - f.down_bytes
        self.air_total += tick_air
        if self.constrained:
            on_air = self.backlog + tick_air
            carried = min(on_air, self.budget)
            self.backlog = on_air - carried
            if self._tick < self.utilisation.size:  # not the frames sent as the run ends
                self.utilisation[self._tick] = carried / self.budget
                self.backlog_ticks += self.backlog > 0
        self._tick += 1
        self._now, self._next = self._next, f
        f.clear()

    def finish(self) -> None:
        """Account the frames reserved for the tick after the last one (sent as the
        run ends: they count in the airtime, not in the utilisation record)."""
        self.open_tick()
        self.close_tick(np.zeros(0, dtype=np.int64), np.zeros(self.D), np.zeros(0, dtype=bool))

    def count_tick(self, drones_on: int, granted: int) -> None:
        """Occupancy of the current tick: drones whose link is on (after the early
        wake-ups) and samples granted."""
        if self._tick < self.drones_on.size:
            self.drones_on[self._tick] = drones_on
            self.granted[self._tick] = granted

    # --------------------------------------------------------------- delays
    def add_delays(self, delays: np.ndarray) -> None:
        """Queueing delays (s) of the samples of this tick: from when each request
        became due until its telemetry went on air."""
        if not delays.size:
            return
        bins = np.minimum((delays / (self.Ts / 20.0)).astype(np.int64), QUEUE_DELAY_BINS - 1)
        self.delay_hist += np.bincount(bins, minlength=QUEUE_DELAY_BINS)
        self.delay_max = max(self.delay_max, float(delays.max()))
        self.delay_sum += float(delays.sum())
        self.delay_count += delays.size

    def delay_quantile(self, q: float) -> float | None:
        """Quantile ``q`` of the queueing delay, s (upper edge of its histogram bin)."""
        if self.delay_count == 0:
            return None
        k = int(np.searchsorted(np.cumsum(self.delay_hist), q * self.delay_count))
        if k >= QUEUE_DELAY_BINS - 1:  # the open last bin: all that is known is the maximum
            return self.delay_max
        return min((k + 1) * self.Ts / 20.0, self.delay_max)


class _Frames:
    """Frames of one tick: per-drone uplink bytes and frames, the downlink totals and
    the downlink bytes addressed to each drone."""

    def __init__(self, drones: int):
        self.up_bytes = np.zeros(drones)
        self.up_frames = np.zeros(drones, dtype=np.int64)
        self.rx_bytes = np.zeros(drones)
        self.down_bytes = 0.0
        self.down_frames = 0

    def clear(self) -> None:
        self.up_bytes[:] = 0
        self.up_frames[:] = 0
        self.rx_bytes[:] = 0
        self.down_bytes = 0.0
        self.down_frames = 0
