"""MAVLink 2 framing for the simulated radio: the only module that imports pymavlink.

Everything that enters or leaves this module is a plain value (``int``, ``float``,
``bytes``, numpy arrays, named tuples of those); no pymavlink object leaks out.
The wire format is MAVLink 2 with the *common* dialect
(``pymavlink.dialects.v20.common``).

Systems
-------
One ground station (system id ``gcs_system``, default 255, component
``MAV_COMP_ID_MISSIONPLANNER`` = 190) and ``n_drones`` drones. Drones are addressed
by their **0-based index** ``drone``; drone ``i`` has system id ``i + 1`` and
component ``MAV_COMP_ID_AUTOPILOT1`` = 1. Each system owns one pymavlink encoder, so
its sequence number advances by one per frame it sends and wraps 255 -> 0, exactly
as on a real link (the ground station has one counter shared by all its frames).

Frames
------
=====================  ================================  ====================
call                   message (id), sender -> receiver  length, bytes
=====================  ================================  ====================
``telemetry``          LOCAL_POSITION_NED (32),          13..40, value
                       drone -> GCS                      dependent
``command``            SET_POSITION_TARGET_LOCAL_NED     65 (``COMMAND_LEN``)
                       (84), GCS -> drone
``link_on/link_off``   COMMAND_LONG (76), GCS -> drone   44, then
                       + COMMAND_ACK (77), drone -> GCS  22
``heartbeat``          HEARTBEAT (0), either             21
=====================  ================================  ====================

Display frames for ground stations (``global_position``, ``attitude``, and
``heartbeat``) are not part of the simulated channel: :class:`LiveStream` sends
them with its own encoders, next to the channel's frames, and nothing of them is
counted, charged or logged.

Add ``SIGNATURE_LEN`` = 13 bytes to each when signing. A frame is a 10-byte header,
the payload and a 2-byte CRC; MAVLink 2 strips trailing zero bytes of the payload
(never its first byte), so a LOCAL_POSITION_NED frame is 40 bytes in general, 32
with ``vy = vz = 0`` and 13 when every field is zero. The other frames end with a
field that is never zero here (``coordinate_frame``, ``target_component``,
``mavlink_version``), so their lengths do not depend on the values.

Plan commands
-------------
With ``[channel] commands = "plan"`` one downlink frame per sample carries the whole
plan of every axis of the drone, and the drone executes it on board
(:meth:`MavlinkFleet.plan_command`). The frame is the same standard
SET_POSITION_TARGET_LOCAL_NED (84), ``MAV_FRAME_LOCAL_NED``, ``type_mask`` 0x0C3F
(acceleration only), so its length is that of every command (65 bytes) and a tlog
reads with the common dialect (``mavlogdump.py --dialect common``, as every other
frame here); the plan's times travel in the fields that mask ignores:

=================  =======================================================
field              meaning (per NED axis: x/vx/afx north, y/vy/afy east,
                   z/vz/afz down)
=================  =======================================================
``afx, afy, afz``  first-arc acceleration, m/s^2 (``umax`` times the sign)
``x, y, z``        switch instant, s after the command takes effect: the
                   acceleration changes sign there
``vx, vy, vz``     arrival instant, s after the command takes effect: the
                   acceleration is 0 from there on (``inf``: never, a level
                   held until the next command)
``yaw, yaw_rate``  0 (ignored)
=================  =======================================================

An autopilot that knows nothing of plans (ArduCopter in GUIDED, PX4 in offboard)
accepts the frame as the acceleration target it is and applies the first arc until
the next command; an on-board plan executor (a companion computer or an autopilot
script reading the message) applies the switch and the arrival as well. Only axes
of order 2 fit (one switch each): three axes of order 3 would need twelve numbers,
one more than the message's eleven floats.

Switching the feedback link
---------------------------
``link_on`` / ``link_off`` announce the switch with standard common-dialect
messages: the ground station sends COMMAND_LONG with
``MAV_CMD_SET_MESSAGE_INTERVAL`` (511), ``param1`` = 32 (the LOCAL_POSITION_NED
message id) and ``param2`` = the interval in microseconds (``1e6 / rate_hz``) to
switch the stream on, or -1 to switch it off; the drone answers with COMMAND_ACK,
``MAV_RESULT_ACCEPTED``. This is how a GCS asks an ArduPilot or PX4 vehicle to
start or stop a message stream. With ``[channel] switching = "onboard"`` the drone
runs its link policy's timer itself and stops and resumes the stream without these
frames; only a wake-up that the ground station chooses (a scheduler's early wake-up)
is sent as ``link_on``.

Commands
--------
SET_POSITION_TARGET_LOCAL_NED in ``MAV_FRAME_LOCAL_NED`` with ``type_mask`` =
0x0C3F (ignore position, velocity, yaw and yaw rate: acceleration only), the
acceleration in ``afx, afy, afz`` (m/s^2, NED), every ignored field zero.
ArduCopter accepts this in GUIDED mode; drone heartbeats report an armed
ArduCopter in GUIDED.

Time
----
Every frame-producing call takes the simulation time ``t_s`` (s, >= 0, from the
engine's clock). ``time_boot_ms`` defaults to ``boot_ms(t_s)`` (systems boot at
simulation start). With signing, the signature timestamp is ``signing_timestamp(t_s,
epoch_s)``: 10 microsecond units since 2015-01-01T00:00:00Z, where ``epoch_s`` (Unix
s, default ``DEFAULT_EPOCH_S`` = 2026-01-01T00:00:00Z) is the wall-clock time of
simulation start. Timestamps must grow per stream, so when one system signs several
frames within the same 10 microseconds the later ones carry +1, +2, ... (as
pymavlink does). The ``.tlog`` writer uses the same ``epoch_s``.

Fast lengths
------------
``telemetry_lengths`` and ``command_lengths`` give the packed lengths of many frames
at once without encoding them: the values are laid out in a numpy structured array
in wire order (little-endian, floats rounded to float32 exactly as ``struct.pack``
does), each row is viewed as bytes and the last non-zero byte found. The dtype is
built from the pymavlink message classes (``ordered_fieldnames``, ``fieldtypes``,
``array_lengths``) and checked against their ``struct`` format.

Live stream
-----------
:class:`LiveStream` sends frames to a ground station through a ``pymavlink.mavutil``
connection (``udpout:HOST:PORT`` and the other forms mavutil accepts), paced at
``speed`` times real time by their simulation time stamps. It re-sequences every
frame for its own link (see the class).

Reading logs
------------
``read_tlog`` uses ``pymavlink.mavutil``, which picks its wire protocol from the
environment variable ``MAVLINK20`` when a dialect is loaded. It sets
``MAVLINK20=1`` (only if unset; the variable is then also inherited by tools
started as subprocesses, e.g. ``mavlogdump.py``), imports ``mavutil`` lazily and
(re)loads the MAVLink 2 common dialect if ``mavutil`` was imported before in
MAVLink 1 mode. Importing this module has no such side effect.
"""

from __future__ import annotations

import math
import os
import re
import socket
import struct
import time
from collections.abc import Mapping
from pathlib import Path
from types import TracebackType
from typing import Any, NamedTuple

import numpy as np
from numba import njit
from pymavlink.dialects.v20 import common as mavlink2

from policies._kernels import INNER

from .errors import InputError
from .geo import DEFAULT_HOME, check_home, grid_offsets, ned_to_geodetic

__all__ = [
    "DEFAULT_EPOCH_S",
    "SIGNING_EPOCH_S",
    "HEADER_LEN",
    "CRC_LEN",
    "SIGNATURE_LEN",
    "GCS_SYSTEM_ID",
    "GCS_COMPONENT_ID",
    "DRONE_COMPONENT_ID",
    "ACCEL_ONLY_TYPE_MASK",
    "TELEMETRY_MSG_ID",
    "TELEMETRY_MAX_LEN",
    "COMMAND_LEN",
    "HEARTBEAT_LEN",
    "COMMAND_LONG_LEN",
    "COMMAND_ACK_LEN",
    "MavlinkFleet",
    "FrameHeader",
    "TlogRecord",
    "TlogWriter",
    "boot_ms",
    "signing_timestamp",
    "tlog_usec",
    "telemetry_lengths",
    "command_lengths",
    "frame_header",
    "decode",
    "read_tlog",
    "resequence",
    "LiveStream",
]

# --------------------------------------------------------------------------- constants

DEFAULT_EPOCH_S = 1_767_225_600
"""Default wall-clock time of simulation start, Unix s (2026-01-01T00:00:00Z)."""

SIGNING_EPOCH_S = 1_420_070_400
"""Origin of MAVLink 2 signing timestamps, Unix s (2015-01-01T00:00:00Z)."""

HEADER_LEN = 10
"""MAVLink 2 header, bytes."""
CRC_LEN = 2
"""Checksum, bytes."""
SIGNATURE_LEN = mavlink2.MAVLINK_SIGNATURE_BLOCK_LEN
"""Signature block (link id, 48-bit timestamp, 6-byte hash), bytes: 13."""

GCS_SYSTEM_ID = 255
"""Default system id of the ground station."""
GCS_COMPONENT_ID = mavlink2.MAV_COMP_ID_MISSIONPLANNER
"""Component id of the ground station (190)."""
DRONE_COMPONENT_ID = mavlink2.MAV_COMP_ID_AUTOPILOT1
"""Component id of every drone (1)."""

ACCEL_ONLY_TYPE_MASK = 0x0C3F
"""SET_POSITION_TARGET_LOCAL_NED type_mask: ignore position, velocity, yaw, yaw rate."""
TELEMETRY_MSG_ID = mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED
"""Message id of the telemetry frame, LOCAL_POSITION_NED (32)."""

_MAX_DRONES = 254  # system ids 1..254; 0 is broadcast, 255 the usual GCS id

# ArduCopter heartbeat while armed in GUIDED: custom mode 4, base mode 217.
_COPTER_GUIDED = 4
_DRONE_BASE_MODE = (
    mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    | mavlink2.MAV_MODE_FLAG_GUIDED_ENABLED
    | mavlink2.MAV_MODE_FLAG_STABILIZE_ENABLED
    | mavlink2.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    | mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
)

_TS = struct.Struct(">Q")
_HEADER = struct.Struct("<BBBBBBBHB")


# ------------------------------------------------------------------------------ time


def boot_ms(t_s):
    """Milliseconds since boot for simulation time ``t_s`` (systems boot at t = 0).

    Parameters
    ----------
    t_s : float or array_like
        Simulation time, s, >= 0.

    Returns
    -------
    int or numpy.ndarray of uint32
        ``round(1000 t_s)`` modulo 2**32 (the uint32 field wraps after 49.7 days).
    """
    if np.ndim(t_s) == 0:
        return _boot_ms(float(t_s))
    t = np.asarray(t_s, dtype=np.float64)
    if not np.all(t >= 0.0):
        raise ValueError("simulation time must be >= 0 s")
    return (np.rint(t * 1000.0).astype(np.int64) & 0xFFFFFFFF).astype(np.uint32)


def _check_time(t_s: float) -> None:
    """Simulation times are >= 0 s (and not nan)."""
    if not t_s >= 0.0:
        raise ValueError(f"simulation time must be >= 0 s: {t_s!r}")


def _boot_ms(t_s: float) -> int:
    """Scalar ``boot_ms`` (the per-frame fast path)."""
    _check_time(t_s)
    return round(t_s * 1000.0) & 0xFFFFFFFF


def signing_timestamp(t_s: float, epoch_s: float = DEFAULT_EPOCH_S) -> int:
    """MAVLink 2 signing timestamp for simulation time ``t_s``.

    Parameters
    ----------
    t_s : float
        Simulation time, s, >= 0.
    epoch_s : float, optional
        Wall-clock time of simulation start, Unix s.

    Returns
    -------
    int
        10 microsecond units since 2015-01-01T00:00:00Z (48-bit).
    """
    _check_time(t_s)
    ts = round((epoch_s - SIGNING_EPOCH_S) * 100_000) + round(t_s * 100_000)
    if not 0 <= ts < 1 << 48:
        raise ValueError(f"signing timestamp out of range for epoch_s={epoch_s!r}, t_s={t_s!r}")
    return ts


def tlog_usec(t_s: float, epoch_s: float = DEFAULT_EPOCH_S) -> int:
    """``.tlog`` timestamp for simulation time ``t_s``: Unix-epoch microseconds.

    Parameters
    ----------
    t_s : float
        Simulation time, s, >= 0.
    epoch_s : float, optional
        Wall-clock time of simulation start, Unix s.

    Returns
    -------
    int
        ``round(1e6 epoch_s) + round(1e6 t_s)``, microseconds.
    """
    _check_time(t_s)
    return round(epoch_s * 1_000_000) + round(t_s * 1_000_000)


# ----------------------------------------------------------------------------- frames


class MavlinkFleet:
    """Encoders for one ground station and ``n_drones`` drones on a shared radio.

    Parameters
    ----------
    n_drones : int
        Number of drones, 1..254 (a MAVLink system id is 8 bits). Drone ``i``
        (0-based) has system id ``i + 1``. For larger fleets use the fast length
        functions, which need no system ids.
    gcs_system : int, optional
        System id of the ground station, > ``n_drones`` and <= 255.
    signing_key : bytes, optional
        32-byte secret key. When given, every frame is signed (13 bytes more).
    link_ids : mapping of int to int, optional
        Signing link id (0..255) per system id; systems not listed use
        ``system_id % 256``.
    epoch_s : float, optional
        Wall-clock time of simulation start, Unix s, for signing timestamps.

    Notes
    -----
    Each frame-producing method takes the simulation time ``t_s`` (s) and returns
    the packed frame (``bytes``) or a list of frames, advancing the sender's
    sequence number once per frame.
    """

    def __init__(
        self,
        n_drones: int,
        *,
        gcs_system: int = GCS_SYSTEM_ID,
        signing_key: bytes | None = None,
        link_ids: Mapping[int, int] | None = None,
        epoch_s: float = DEFAULT_EPOCH_S,
    ):
        if not isinstance(n_drones, (int, np.integer)) or not 1 <= n_drones <= _MAX_DRONES:
            raise ValueError(f"'n_drones' must be an int in 1..{_MAX_DRONES}: {n_drones!r}")
        if not isinstance(gcs_system, (int, np.integer)) or not n_drones < gcs_system <= 255:
            raise ValueError(
                f"'gcs_system' must be an int in {int(n_drones) + 1}..255 "
                f"(drones use 1..{int(n_drones)}): {gcs_system!r}"
            )
        if signing_key is not None:
            signing_key = bytes(signing_key)
            if len(signing_key) != 32:
                raise ValueError(f"'signing_key' must be 32 bytes: {len(signing_key)}")
        link_ids = dict(link_ids or {})
        for sysid, link in link_ids.items():
            if not 0 <= link <= 255:
                raise ValueError(f"'link_ids[{sysid}]' must be in 0..255: {link!r}")

        self.n_drones = int(n_drones)
        self.gcs_system = int(gcs_system)
        self.epoch_s = epoch_s
        self._key = signing_key
        self._sign_base = round((epoch_s - SIGNING_EPOCH_S) * 100_000)
        self._drones = [self._encoder(i + 1, DRONE_COMPONENT_ID, link_ids) for i in range(self.n_drones)]
        self._gcs = self._encoder(self.gcs_system, GCS_COMPONENT_ID, link_ids)

    def _encoder(self, sysid: int, compid: int, link_ids: dict[int, int]) -> Any:
        mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        if self._key is not None:
            mav.signing.secret_key = self._key
            mav.signing.sign_outgoing = True
            mav.signing.link_id = int(link_ids.get(sysid, sysid % 256))
        return mav

    # -- addressing

    @property
    def signed(self) -> bool:
        """Whether frames are signed."""
        return self._key is not None

    def system_id(self, drone: int | None) -> int:
        """System id of drone index ``drone`` (0-based), or of the GCS for ``None``."""
        return self._mav(drone).srcSystem

    def next_seq(self, drone: int | None) -> int:
        """Sequence number (0..255) the next frame of ``drone`` (``None``: GCS) will carry."""
        return self._mav(drone).seq

    def _mav(self, drone: int | None) -> Any:
        if drone is None:
            return self._gcs
        if not 0 <= drone < self.n_drones:
            raise ValueError(f"drone index must be in 0..{self.n_drones - 1}: {drone!r}")
        return self._drones[drone]

    def _pack(self, mav: Any, msg: Any, t_s: float) -> bytes:
        if self._key is not None:
            _check_time(t_s)
            ts = self._sign_base + round(t_s * 100_000)
            if ts > mav.signing.timestamp:
                mav.signing.timestamp = ts
        try:
            frame = msg.pack(mav)
        except (OverflowError, struct.error) as exc:
            raise ValueError(f"{msg.msgname}: a value exceeds its field range (float32 or integer): {exc}") from None
        # pack() does not advance the sequence number; send() would, so do as send() does
        mav.seq = (mav.seq + 1) & 0xFF
        mav.total_packets_sent += 1
        mav.total_bytes_sent += len(frame)
        return frame

    # -- frames

    def telemetry(self, drone: int, t_s: float, position, velocity, *, time_boot_ms: int | None = None) -> bytes:
        """LOCAL_POSITION_NED from a drone to the ground station.

        Parameters
        ----------
        drone : int
            Drone index, 0-based.
        t_s : float
            Simulation time, s.
        position : array_like, shape (3,)
            x, y, z (north, east, down), m; sent as float32.
        velocity : array_like, shape (3,)
            vx, vy, vz (north, east, down), m/s; sent as float32.
        time_boot_ms : int, optional
            Drone's time since boot, ms; default ``boot_ms(t_s)``.

        Returns
        -------
        bytes
            The packed frame, 13..40 bytes (+13 signed).
        """
        mav = self._mav(drone)
        if time_boot_ms is None:
            time_boot_ms = _boot_ms(t_s)
        x, y, z = position.tolist() if isinstance(position, np.ndarray) else position
        vx, vy, vz = velocity.tolist() if isinstance(velocity, np.ndarray) else velocity
        msg = mavlink2.MAVLink_local_position_ned_message(time_boot_ms, x, y, z, vx, vy, vz)
        return self._pack(mav, msg, t_s)

    def command(self, drone: int, t_s: float, accel, *, time_boot_ms: int | None = None) -> bytes:
        """SET_POSITION_TARGET_LOCAL_NED (acceleration only) from the GCS to a drone.

        Parameters
        ----------
        drone : int
            Target drone index, 0-based.
        t_s : float
            Simulation time, s.
        accel : array_like, shape (3,)
            afx, afy, afz (north, east, down), m/s^2; sent as float32.
        time_boot_ms : int, optional
            Ground station's time since boot, ms; default ``boot_ms(t_s)``.

        Returns
        -------
        bytes
            The packed frame, ``COMMAND_LEN`` = 65 bytes (+13 signed).
        """
        return self.plan_command(drone, t_s, accel, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), time_boot_ms=time_boot_ms)

    def plan_command(self, drone: int, t_s: float, accel, t_switch, t_arrive, *,
                     time_boot_ms: int | None = None) -> bytes:
        """A whole plan in one SET_POSITION_TARGET_LOCAL_NED (``[channel] commands =
        "plan"``; field mapping: module docstring, "Plan commands").

        Parameters
        ----------
        drone : int
            Target drone index, 0-based.
        t_s : float
            Simulation time, s.
        accel : array_like, shape (3,)
            First-arc acceleration of the north, east and down axes (``umax`` times
            the first-arc sign; the level of a linear law), m/s^2; sent in ``afx,
            afy, afz``.
        t_switch, t_arrive : array_like, shape (3,)
            Per axis, when the plan switches to the opposite acceleration and when it
            arrives (acceleration 0 from then on), s after the command takes effect;
            ``inf``: never (the level is held until the next command). Sent in ``x, y,
            z`` and ``vx, vy, vz``.
        time_boot_ms : int, optional
            Ground station's time since boot, ms; default ``boot_ms(t_s)``.

        Returns
        -------
        bytes
            The packed frame, ``COMMAND_LEN`` = 65 bytes (+13 signed), like :meth:`command`.
        """
        target = self._mav(drone).srcSystem
        if time_boot_ms is None:
            time_boot_ms = _boot_ms(t_s)
        a = [float(v) for v in accel]
        ts = [float(v) for v in t_switch]
        te = [float(v) for v in t_arrive]
        msg = mavlink2.MAVLink_set_position_target_local_ned_message(
            time_boot_ms, target, DRONE_COMPONENT_ID, mavlink2.MAV_FRAME_LOCAL_NED,
            ACCEL_ONLY_TYPE_MASK, *ts, *te, *a, 0.0, 0.0,
        )
        return self._pack(self._gcs, msg, t_s)

    def link_on(self, drone: int, t_s: float, rate_hz: float) -> list[bytes]:
        """Switch a drone's telemetry stream on at ``rate_hz``.

        Parameters
        ----------
        drone : int
            Drone index, 0-based.
        t_s : float
            Simulation time, s.
        rate_hz : float
            Telemetry rate, Hz, > 0 (sent as the interval ``1e6 / rate_hz``, us).

        Returns
        -------
        list of bytes
            ``[COMMAND_LONG (GCS -> drone), COMMAND_ACK (drone -> GCS)]``,
            ``COMMAND_LONG_LEN`` and ``COMMAND_ACK_LEN`` bytes (+13 each signed).
        """
        if not (rate_hz > 0.0 and np.isfinite(rate_hz)):
            raise ValueError(f"'rate_hz' must be > 0 Hz: {rate_hz!r}")
        return self._set_interval(drone, t_s, 1e6 / rate_hz)

    def link_off(self, drone: int, t_s: float) -> list[bytes]:
        """Switch a drone's telemetry stream off (interval -1).

        Parameters
        ----------
        drone : int
            Drone index, 0-based.
        t_s : float
            Simulation time, s.

        Returns
        -------
        list of bytes
            ``[COMMAND_LONG (GCS -> drone), COMMAND_ACK (drone -> GCS)]``.
        """
        return self._set_interval(drone, t_s, -1.0)

    def _set_interval(self, drone: int, t_s: float, interval_us: float) -> list[bytes]:
        mav = self._mav(drone)
        cmd = mavlink2.MAVLink_command_long_message(
            mav.srcSystem, DRONE_COMPONENT_ID, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
            float(TELEMETRY_MSG_ID), interval_us, 0.0, 0.0, 0.0, 0.0, 0.0,
        )
        ack = mavlink2.MAVLink_command_ack_message(
            mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink2.MAV_RESULT_ACCEPTED, 0, 0,
            self.gcs_system, GCS_COMPONENT_ID,
        )
        return [self._pack(self._gcs, cmd, t_s), self._pack(mav, ack, t_s)]

    def heartbeat(self, drone: int | None, t_s: float) -> bytes:
        """HEARTBEAT from a drone (armed ArduCopter quadrotor in GUIDED) or the GCS.

        Parameters
        ----------
        drone : int or None
            Drone index, 0-based, or ``None`` for the ground station.
        t_s : float
            Simulation time, s.

        Returns
        -------
        bytes
            The packed frame, ``HEARTBEAT_LEN`` = 21 bytes (+13 signed).
        """
        mav = self._mav(drone)
        if drone is None:
            msg = mavlink2.MAVLink_heartbeat_message(
                mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, mavlink2.MAV_STATE_ACTIVE, 3
            )
        else:
            msg = mavlink2.MAVLink_heartbeat_message(
                mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA, _DRONE_BASE_MODE,
                _COPTER_GUIDED, mavlink2.MAV_STATE_ACTIVE, 3,
            )
        return self._pack(mav, msg, t_s)

    # -- display frames (for ground stations; not part of the simulated channel)

    def _from_drone(self, drone: int, t_s: float, time_boot_ms: int | None) -> tuple[Any, int]:
        """The encoder of ``drone`` and the frame's ``time_boot_ms`` (default ``boot_ms(t_s)``)."""
        return self._mav(drone), _boot_ms(t_s) if time_boot_ms is None else time_boot_ms

    def global_position(self, drone: int, t_s: float, lat_deg: float, lon_deg: float, alt_m: float,
                        relative_alt_m: float, velocity, heading_deg: float | None = 0.0, *,
                        time_boot_ms: int | None = None) -> bytes:
        """GLOBAL_POSITION_INT from a drone: where a ground station puts it on its map.

        Parameters
        ----------
        drone : int
            Drone index, 0-based.
        t_s : float
            Simulation time, s.
        lat_deg, lon_deg : float
            Position, degrees (WGS-84); sent as degrees x 1e7 (int32, about 1 cm).
        alt_m : float
            Altitude above mean sea level, m; sent in mm.
        relative_alt_m : float
            Height above home, m; sent in mm.
        velocity : array_like, shape (3,)
            Ground velocity north, east, down, m/s; sent in cm/s (int16, clipped to
            +-327.67 m/s).
        heading_deg : float or None, optional
            Heading, degrees from north (0..360); ``None`` for unknown (65535).
        time_boot_ms : int, optional
            Default ``boot_ms(t_s)``.

        Returns
        -------
        bytes
            The packed frame.
        """
        mav, time_boot_ms = self._from_drone(drone, t_s, time_boot_ms)
        vx, vy, vz = (int(np.clip(round(100.0 * float(v)), -32767, 32767)) for v in velocity)
        hdg = 65535 if heading_deg is None else round(100.0 * (float(heading_deg) % 360.0)) % 36000
        msg = mavlink2.MAVLink_global_position_int_message(
            time_boot_ms, round(lat_deg * 1e7), round(lon_deg * 1e7), round(alt_m * 1000.0),
            round(relative_alt_m * 1000.0), vx, vy, vz, hdg)
        return self._pack(mav, msg, t_s)

    def attitude(self, drone: int, t_s: float, roll: float = 0.0, pitch: float = 0.0, yaw: float = 0.0,
                 rates=(0.0, 0.0, 0.0), *, time_boot_ms: int | None = None) -> bytes:
        """ATTITUDE from a drone (the heading and horizon a ground station draws).

        Parameters
        ----------
        drone : int
            Drone index, 0-based.
        t_s : float
            Simulation time, s.
        roll, pitch, yaw : float, optional
            Euler angles, rad (yaw from north).
        rates : array_like, shape (3,), optional
            Roll, pitch and yaw rates, rad/s.
        time_boot_ms : int, optional
            As for :meth:`global_position`.

        Returns
        -------
        bytes
        """
        mav, time_boot_ms = self._from_drone(drone, t_s, time_boot_ms)
        p, q, r = (float(w) for w in rates)
        msg = mavlink2.MAVLink_attitude_message(time_boot_ms, float(roll), float(pitch), float(yaw), p, q, r)
        return self._pack(mav, msg, t_s)


# ------------------------------------------------------------------------ fast lengths

_NUMPY_TYPES = {
    "char": "S1", "int8_t": "i1", "uint8_t": "u1", "uint8_t_mavlink_version": "u1",
    "int16_t": "i2", "uint16_t": "u2", "int32_t": "i4", "uint32_t": "u4",
    "int64_t": "i8", "uint64_t": "u8", "float": "f4", "double": "f8",
}


def _wire_dtype(cls: Any) -> np.dtype:
    """Packed little-endian numpy dtype of a message payload, fields in wire order."""
    fields = []
    for i, name in enumerate(cls.ordered_fieldnames):
        ctype = cls.fieldtypes[cls.fieldnames.index(name)]
        n = cls.array_lengths[i]
        if ctype == "char":
            fields.append((name, f"S{max(n, 1)}"))
        elif n:
            fields.append((name, "<" + _NUMPY_TYPES[ctype], (n,)))
        else:
            fields.append((name, "<" + _NUMPY_TYPES[ctype]))
    dtype = np.dtype(fields)
    if dtype.itemsize != cls.unpacker.size:  # must agree with pymavlink's struct format
        raise RuntimeError(f"{cls.msgname}: wire dtype {dtype.itemsize} bytes, struct {cls.unpacker.size}")
    return dtype


_TELEMETRY_DTYPE = _wire_dtype(mavlink2.MAVLink_local_position_ned_message)
_COMMAND_DTYPE = _wire_dtype(mavlink2.MAVLink_set_position_target_local_ned_message)


def _field_values(name: str, values, dtype: np.dtype) -> np.ndarray:
    """Values cast to a wire field type, refusing what ``struct.pack`` would refuse."""
    if dtype.kind == "f":
        v64 = np.asarray(values, dtype=np.float64)
        with np.errstate(over="ignore"):
            v = v64.astype(dtype)
        if np.any(np.isinf(v) & np.isfinite(v64)):
            raise ValueError(f"'{name}' exceeds the float32 range")
        return v
    v = np.asarray(values)
    if v.dtype.kind == "f":
        if not np.all(v == np.rint(v)):
            raise ValueError(f"'{name}' must be integers")
    elif v.dtype.kind not in "iub":
        raise ValueError(f"'{name}' must be integers: dtype {v.dtype}")
    info = np.iinfo(dtype)
    if v.size and (v.min() < info.min or v.max() > info.max):
        raise ValueError(f"'{name}' must be in {info.min}..{info.max}")
    return v.astype(dtype)


def _rows(name: str, values, width: int) -> np.ndarray:
    a = np.asarray(values, dtype=np.float64)
    if a.ndim == 1 and a.shape[0] == width:
        a = a[None, :]
    if a.ndim != 2 or a.shape[1] != width:
        raise ValueError(f"'{name}' must have shape (k, {width}): {a.shape}")
    return a


def _frame_lengths(dtype: np.dtype, k: int, values: Mapping[str, Any], signed: bool) -> np.ndarray:
    """Packed frame lengths of ``k`` messages whose payload fields are ``values``."""
    payload = np.zeros(k, dtype=dtype)
    for name, v in values.items():
        payload[name] = _field_values(name, v, dtype.fields[name][0])
    return _lengths_from_payload(payload.view(np.uint8).reshape(k, dtype.itemsize), signed)


def _lengths_from_payload(raw: np.ndarray, signed: bool) -> np.ndarray:
    """Frame lengths from payload bytes (k, payload_len)."""
    overhead = HEADER_LEN + CRC_LEN + (SIGNATURE_LEN if signed else 0)
    out = np.empty(raw.shape[0], dtype=np.int64)
    _payload_lengths(np.ascontiguousarray(raw), overhead, out)
    return out


@njit(cache=True, **INNER)
def _sent_bytes(payload):
    """Payload bytes a MAVLink 2 frame carries: up to the last non-zero one, at least one."""
    for j in range(payload.size - 1, 0, -1):
        if payload[j] != 0:
            return j + 1
    return 1


@njit(cache=True)
def _payload_lengths(raw, overhead, out):
    for i in range(raw.shape[0]):
        out[i] = _sent_bytes(raw[i]) + overhead


def telemetry_lengths(position, velocity, time_boot_ms=0, *, signed: bool = False) -> np.ndarray:
    """Packed lengths of LOCAL_POSITION_NED frames, without encoding them.

    Parameters
    ----------
    position : array_like, shape (k, 3)
        x, y, z, m.
    velocity : array_like, shape (k, 3)
        vx, vy, vz, m/s.
    time_boot_ms : int or array_like of int, shape (k,), optional
        Time since boot, ms (see ``boot_ms``); it is the first field, so it only
        matters when every other field is zero.
    signed : bool, optional
        Add the 13-byte signature.

    Returns
    -------
    numpy.ndarray of int64, shape (k,)
        Frame lengths, bytes: equal to ``len(MavlinkFleet.telemetry(...))``.
    """
    p = _rows("position", position, 3)
    v = _rows("velocity", velocity, 3)
    if p.shape != v.shape:
        raise ValueError(f"'position' {p.shape} and 'velocity' {v.shape} differ in shape")
    k = p.shape[0]
    if isinstance(time_boot_ms, (int, np.integer)) and 0 <= time_boot_ms < 2**32:
        # Fast path (the engine's, every sample tick), compiled; it declines values
        # beyond float32, which the general path reports.
        out = np.empty(k, dtype=np.int64)
        overhead = HEADER_LEN + CRC_LEN + (SIGNATURE_LEN if signed else 0)
        if _telemetry_lengths(p, v, int(time_boot_ms), overhead, out):
            return out
    values = {"time_boot_ms": np.broadcast_to(time_boot_ms, (k,)),
              "x": p[:, 0], "y": p[:, 1], "z": p[:, 2],
              "vx": v[:, 0], "vy": v[:, 1], "vz": v[:, 2]}
    return _frame_lengths(_TELEMETRY_DTYPE, k, values, signed)


@njit(cache=True, **INNER)
def _word_bytes(value):
    """Bytes of a little-endian 32-bit word up to its last non-zero one (0 for 0)."""
    if value >> 24:
        return 4
    if value >> 16:
        return 3
    if value >> 8:
        return 2
    return 1 if value else 0


@njit(cache=True, **INNER)
def telemetry_length(time_boot_ms, p, v, overhead):
    """Bytes of one LOCAL_POSITION_NED frame (the payload: the uint32 ``time_boot_ms``,
    then the float32 ``p`` and ``v``, (3,) each, m and m/s, little-endian), ``overhead``
    bytes of header, CRC and signature: the payload up to its last non-zero byte, at
    least one (:func:`_sent_bytes`), read from the fields' bits without packing them.
    -1 if a finite value is beyond float32 (the general path reports it)."""
    top = np.finfo(np.float32).max
    for j in range(3):
        if abs(p[j]) > top and math.isfinite(p[j]) or abs(v[j]) > top and math.isfinite(v[j]):
            return -1
    for j in range(5, -1, -1):  # the six float32 fields, last first (payload words 1 to 6)
        x = v[j - 3] if j >= 3 else p[j]
        n = _word_bytes(np.float32(x).view(np.uint32))
        if n:
            return 4 * (j + 1) + n + overhead
    return max(1, _word_bytes(np.uint32(time_boot_ms))) + overhead


@njit(cache=True)
def _telemetry_lengths(p, v, time_boot_ms, overhead, out):
    """LOCAL_POSITION_NED frame lengths into ``out`` (see :func:`telemetry_length`).
    False if a finite value is beyond float32."""
    for i in range(p.shape[0]):
        n = telemetry_length(time_boot_ms, p[i], v[i], overhead)
        if n < 0:
            return False
        out[i] = n
    return True


def command_lengths(accel, time_boot_ms=0, target_system=1, *, signed: bool = False) -> np.ndarray:
    """Packed lengths of acceleration-only SET_POSITION_TARGET_LOCAL_NED frames.

    Parameters
    ----------
    accel : array_like, shape (k, 3)
        afx, afy, afz, m/s^2.
    time_boot_ms : int or array_like of int, shape (k,), optional
        Ground station's time since boot, ms.
    target_system : int or array_like of int, shape (k,), optional
        Target system ids (drone index + 1).
    signed : bool, optional
        Add the 13-byte signature.

    Returns
    -------
    numpy.ndarray of int64, shape (k,)
        Frame lengths, bytes. Always ``COMMAND_LEN`` (+13 signed), since the last
        payload byte (``coordinate_frame`` = MAV_FRAME_LOCAL_NED = 1) is non-zero;
        computed in full anyway so the claim is checked, not assumed.
    """
    a = _rows("accel", accel, 3)
    k = a.shape[0]
    values = {"time_boot_ms": np.broadcast_to(time_boot_ms, (k,)),
              "afx": a[:, 0], "afy": a[:, 1], "afz": a[:, 2],
              "type_mask": ACCEL_ONLY_TYPE_MASK,
              "target_system": np.broadcast_to(target_system, (k,)),
              "target_component": DRONE_COMPONENT_ID,
              "coordinate_frame": mavlink2.MAV_FRAME_LOCAL_NED}
    return _frame_lengths(_COMMAND_DTYPE, k, values, signed)


def _fixed_lengths() -> tuple[int, int, int, int, int]:
    """Lengths of the value-independent frames, measured by packing them once."""
    fleet = MavlinkFleet(1)
    link = fleet.link_on(0, 0.0, 1.0)
    full = fleet.telemetry(0, 0.001, (1.0, 1.0, 1.0), (1.0, 1.0, 1.0))
    return (len(full), len(fleet.command(0, 0.0, (0.0, 0.0, 0.0))),
            len(fleet.heartbeat(0, 0.0)), len(link[0]), len(link[1]))


TELEMETRY_MAX_LEN, COMMAND_LEN, HEARTBEAT_LEN, COMMAND_LONG_LEN, COMMAND_ACK_LEN = _fixed_lengths()
"""Unsigned frame lengths, bytes (add ``SIGNATURE_LEN`` when signed): LOCAL_POSITION_NED
at most 40; SET_POSITION_TARGET_LOCAL_NED 65; HEARTBEAT 21; COMMAND_LONG 44 and
COMMAND_ACK 22 (the two frames of ``link_on`` / ``link_off``)."""


# ---------------------------------------------------------------------------- parsing


class FrameHeader(NamedTuple):
    """Header fields of one MAVLink 2 frame (plain values)."""

    length: int
    """Frame length, bytes."""
    payload_len: int
    """Payload length after trailing-zero truncation, bytes."""
    seq: int
    src_system: int
    src_component: int
    msg_id: int
    signed: bool
    link_id: int | None
    """Signing link id, ``None`` when unsigned."""
    signing_timestamp: int | None
    """Signing timestamp, 10 us units since 2015-01-01, ``None`` when unsigned."""


def frame_header(frame: bytes) -> FrameHeader:
    """Read the header of one MAVLink 2 frame without decoding its payload.

    Parameters
    ----------
    frame : bytes
        One complete frame.

    Returns
    -------
    FrameHeader
    """
    if len(frame) < HEADER_LEN + 1 + CRC_LEN or frame[0] != mavlink2.PROTOCOL_MARKER_V2:
        raise ValueError(f"not a MAVLink 2 frame ({len(frame)} bytes)")
    _, plen, incompat, _, seq, sysid, compid, id_low, id_high = _HEADER.unpack_from(frame)
    signed = bool(incompat & mavlink2.MAVLINK_IFLAG_SIGNED)
    expected = HEADER_LEN + plen + CRC_LEN + (SIGNATURE_LEN if signed else 0)
    if len(frame) != expected:
        raise ValueError(f"frame is {len(frame)} bytes, its header says {expected}")
    link_id = frame[-SIGNATURE_LEN] if signed else None
    stamp = int.from_bytes(frame[-12:-6], "little") if signed else None
    return FrameHeader(len(frame), plen, seq, sysid, compid, id_low | (id_high << 16), signed, link_id, stamp)


def decode(frame: bytes, *, key: bytes | None = None) -> tuple[str, dict[str, Any]]:
    """Decode one frame with a pymavlink parser.

    Parameters
    ----------
    frame : bytes
        One complete MAVLink 2 frame.
    key : bytes, optional
        32-byte signing key. When given, the frame must carry a valid signature
        (unsigned frames are rejected too).

    Returns
    -------
    msg_type : str
        Message name, e.g. ``"LOCAL_POSITION_NED"``.
    fields : dict
        Field name to value (int, float, bytes); floats are the float32 values sent.

    Raises
    ------
    ValueError
        Bad CRC, length or signature.
    """
    parser = mavlink2.MAVLink(None)
    if key is not None:
        parser.signing.secret_key = bytes(key)
    try:
        msg = parser.decode(bytearray(frame))
    except mavlink2.MAVError as exc:
        raise ValueError(f"bad MAVLink frame: {exc.message}") from None
    return msg.get_type(), {name: getattr(msg, name) for name in msg.fieldnames}


# ------------------------------------------------------------------------------- tlog


class TlogWriter:
    """Write frames to a ``.tlog`` file, as MAVProxy and Mission Planner do.

    Each frame is preceded by its timestamp: a big-endian uint64 of Unix-epoch
    microseconds, ``tlog_usec(t_s, epoch_s)``.

    Parameters
    ----------
    path : str or os.PathLike
        File to create (overwritten).
    epoch_s : float, optional
        Wall-clock time of simulation start, Unix s (default 2026-01-01T00:00:00Z);
        use the same value as the ``MavlinkFleet``.
    buffer_size : int, optional
        Write buffer, bytes.

    Attributes
    ----------
    frames : int
        Frames written.
    frame_bytes : int
        Bytes of those frames, without the 8-byte timestamps.
    """

    def __init__(self, path: str | os.PathLike, *, epoch_s: float = DEFAULT_EPOCH_S, buffer_size: int = 1 << 16):
        self.path = Path(path)
        self.epoch_s = epoch_s
        self.frames = 0
        self.frame_bytes = 0
        self._epoch_us = round(epoch_s * 1_000_000)
        self._last_us = -1
        self._file = open(self.path, "wb", buffering=buffer_size)

    @property
    def file_bytes(self) -> int:
        """Bytes written including timestamps: ``frame_bytes + 8 frames``."""
        return self.frame_bytes + _TS.size * self.frames

    @property
    def closed(self) -> bool:
        return self._file.closed

    def write(self, t_s: float, frame: bytes) -> None:
        """Append one frame sent at simulation time ``t_s`` (s, non-decreasing)."""
        _check_time(t_s)
        usec = self._epoch_us + round(t_s * 1_000_000)
        if usec < self._last_us:
            raise ValueError(f"tlog time went backwards: t_s={t_s!r}")
        if not frame or frame[0] != mavlink2.PROTOCOL_MARKER_V2:
            raise ValueError("not a MAVLink 2 frame")
        self._last_us = usec
        self._file.write(_TS.pack(usec))
        self._file.write(frame)
        self.frames += 1
        self.frame_bytes += len(frame)

    def flush(self) -> None:
        self._file.flush()

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> "TlogWriter":
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


class TlogRecord(NamedTuple):
    """One frame read back from a ``.tlog``."""

    timestamp_s: float
    """Unix s, or s since ``epoch_s`` when ``read_tlog`` was given one."""
    src_system: int
    src_component: int
    seq: int
    msg_type: str
    length: int
    """Frame length, bytes (without the timestamp)."""


def _mavutil() -> Any:
    """``pymavlink.mavutil`` set up for MAVLink 2 and the common dialect."""
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    if mavutil.mavlink is None or mavutil.mavlink.WIRE_PROTOCOL_VERSION != "2.0":
        mavutil.set_dialect("common")
    return mavutil


def read_tlog(path: str | os.PathLike, *, epoch_s: float | None = None) -> list[TlogRecord]:
    """Read a ``.tlog`` back with ``pymavlink.mavutil``.

    Parameters
    ----------
    path : str or os.PathLike
        The log.
    epoch_s : float, optional
        When given (Unix s), timestamps are returned relative to it, i.e. as
        simulation time for logs written with that epoch.

    Returns
    -------
    list of TlogRecord
        In file order.

    Raises
    ------
    ValueError
        The log holds data that is not a valid frame.
    """
    mavutil = _mavutil()
    log = mavutil.mavlink_connection(os.fspath(path), dialect="common")
    origin_us = 0 if epoch_s is None else round(epoch_s * 1_000_000)
    records = []
    try:
        while (msg := log.recv_msg()) is not None:
            if msg.get_type() == "BAD_DATA":
                raise ValueError(f"{path}: bad data after {len(records)} frames: {msg.reason}")
            usec = round(msg._timestamp * 1_000_000)  # mavutil stores tusec * 1e-6
            records.append(TlogRecord(
                (usec - origin_us) / 1_000_000, msg.get_srcSystem(), msg.get_srcComponent(),
                msg.get_seq(), msg.get_type(), len(msg.get_msgbuf()),
            ))
    finally:
        log.close()
    return records


# -------------------------------------------------------------------------- live stream


def resequence(frame: bytes, seq: int) -> bytes:
    """The MAVLink 2 ``frame`` with sequence number ``seq`` (0..255) and its checksum redone.

    A signed frame loses its signature (the signature covers the sequence number, and
    re-signing would need the key): the signed flag is cleared and the 13 bytes dropped.
    """
    h = frame_header(frame)
    body = bytearray(frame[: HEADER_LEN + h.payload_len])
    body[2] &= ~mavlink2.MAVLINK_IFLAG_SIGNED & 0xFF
    body[4] = seq & 0xFF
    crc = mavlink2.x25crc(bytes(body[1:]))
    crc.accumulate(struct.pack("B", mavlink2.mavlink_map[h.msg_id].crc_extra))
    return bytes(body) + struct.pack("<H", crc.crc)


_ADDRESS = re.compile(r"(udpout|udpin|udp|udpbcast|tcp|tcpin):([^:\s]+):(\d{1,5})")
_DATAGRAM = 1400
"""Most bytes of frames written at once (one UDP datagram, under a 1500-byte MTU)."""


def _open_connection(address: str) -> Any:
    """A ``mavutil`` connection to ``address``; a bad or unreachable address is an
    :class:`InputError` (key ``--mavlink``)."""
    match = _ADDRESS.fullmatch(address)
    if match is None or not 0 < int(match.group(3)) < 65536:
        raise InputError(f"not a MAVLink address: {address!r}; use udpout:HOST:PORT (a ground station "
                         "listening there), udpin:HOST:PORT, tcp:HOST:PORT or tcpin:HOST:PORT", key="--mavlink")
    scheme, host, port = match.group(1), match.group(2), int(match.group(3))
    try:
        socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM if scheme.startswith("udp") else socket.SOCK_STREAM)
        return _mavutil().mavlink_connection(address, retries=0)
    except (OSError, ValueError) as exc:
        raise InputError(f"cannot open {address}: {exc}", key="--mavlink") from None


class LiveStream:
    """MAVLink frames for a ground station, paced like the simulation, with the display
    frames it needs to show each drone on a map.

    Two kinds of frames go out, through separate calls:

    * the channel's frames (:meth:`forward`): the bytes the simulated radio carried, as
      they are (only their sequence numbers are redone, see below);
    * display frames (:meth:`display`): per drone a HEARTBEAT (the same armed
      ArduCopter quadrotor in GUIDED that the channel's heartbeats announce),
      GLOBAL_POSITION_INT and ATTITUDE, from this stream's own encoders. They belong
      to no channel: nothing of them is counted, charged, logged or drawn from the
      simulation's random streams.

    :meth:`observe` does both for one sample tick; it is meant to be called by the
    engine's per-tick observer.

    Positions on the map: drone ``i`` holds the point ``home + grid_offsets(n)[i]``
    (north, east, on a grid ``spacing`` m apart), ``altitude`` m above home, and its
    simulated NED position (the deviation from that point) is added to it.

    Sequence numbers: a ground station counts a gap in one component's sequence as
    lost frames, and QGroundControl takes positions and heartbeats only from a
    vehicle's autopilot component (1). So display frames come from component 1 of
    each drone, like its channel frames, and the stream gives every frame it sends
    the next number of its (system, component) on this link (:func:`resequence`;
    signed frames are sent unsigned).

    Pacing: a frame stamped with simulation time ``t`` (s) leaves at wall time
    ``start + (t - t_first) / speed``; the stream sleeps when it is ahead and sends at
    once when behind (``lag_s`` says by how much). ``speed = math.inf`` sends as fast
    as possible.

    Parameters
    ----------
    address : str
        A mavutil connection string: ``udpout:HOST:PORT`` (a ground station listening
        on that port, e.g. ``mavproxy.py --master udpin:0.0.0.0:14550``),
        ``udpin:HOST:PORT`` (frames go to whoever sent to that port last), ``tcp:HOST:PORT``
        or ``tcpin:HOST:PORT``.
    n_drones : int
        Drones, 1..254 (drone ``i`` is system ``i + 1``).
    home : sequence of 3 floats, optional
        ``[lat_deg, lon_deg, alt_m]`` of home (alt above mean sea level).
    spacing : float, optional
        Distance between neighbouring drones' hold points, m.
    altitude : float, optional
        Height of the hold points above home, m.
    speed : float, optional
        Times real time, > 0; ``math.inf``: unpaced.
    display_rate : float, optional
        GLOBAL_POSITION_INT and ATTITUDE per drone per second (simulated), Hz.
    heartbeat_rate : float, optional
        Display HEARTBEATs per drone per second (simulated), Hz.
    clock, sleep : callable, optional
        Wall clock (s) and sleep; for tests.

    Attributes
    ----------
    frames, bytes : int
        Frames and bytes sent.
    display_frames : int
        Of those, display frames.
    lag_s : float
        How far behind its pacing the stream was at its last send, s of wall time (0
        when on time or ahead).
    """

    def __init__(self, address: str, n_drones: int, *, home=DEFAULT_HOME, spacing: float = 5.0,
                 altitude: float = 10.0, speed: float = 1.0, display_rate: float = 4.0,
                 heartbeat_rate: float = 1.0, clock=time.monotonic, sleep=time.sleep):
        if not 1 <= n_drones <= _MAX_DRONES:
            raise InputError(f"a live stream carries 1..{_MAX_DRONES} drones (MAVLink system ids): {n_drones!r}",
                             key="fleet.drones")
        if not speed > 0:
            raise InputError(f"must be > 0 (times real time; inf for as fast as possible): {speed!r}", key="--speed")
        for name, rate in (("display_rate", display_rate), ("heartbeat_rate", heartbeat_rate)):
            if not (rate > 0 and math.isfinite(rate)):
                raise ValueError(f"'{name}' must be > 0 Hz: {rate!r}")
        try:
            self.home = check_home(home)
        except ValueError as exc:
            raise InputError(str(exc), key="fleet.home") from None
        self.n_drones = int(n_drones)
        self.speed = float(speed)
        self.altitude = float(altitude)
        self._encoders = MavlinkFleet(self.n_drones)  # display frames only; never the channel's
        self._hold = np.zeros((self.n_drones, 3))
        self._hold[:, :2] = grid_offsets(self.n_drones, spacing)
        self._hold[:, 2] = -self.altitude
        self._display_period = 1.0 / display_rate
        self._heartbeat_period = 1.0 / heartbeat_rate
        self._next_display = self._next_heartbeat = -math.inf
        self._seq: dict[tuple[int, int], int] = {}
        self._clock, self._sleep = clock, sleep
        self._origin: tuple[float, float] | None = None
        self.frames = self.bytes = self.display_frames = 0
        self.lag_s = 0.0
        self._conn = _open_connection(address)

    # -- where the drones are

    def hold_points(self) -> np.ndarray:
        """Each drone's hold point, NED from home, m, shape (n_drones, 3)."""
        return self._hold.copy()

    def geodetic(self, positions) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Latitude, longitude (degrees) and altitude (m MSL) of the drones at simulated
        ``positions`` (NED deviations from their hold points, m, shape (n_drones, 3))."""
        return ned_to_geodetic(self._hold + np.asarray(positions, dtype=float), self.home)

    # -- sending

    def forward(self, frames) -> None:
        """Send the channel's frames: an iterable of ``(t_s, frame bytes)``, in time order."""
        frames = list(frames)
        if frames:
            self._pace(frames[0][0])
            self._write(frame for _, frame in frames)

    def display(self, t_s: float, positions, velocities, *, heartbeat: bool = True) -> None:
        """Send every drone's display frames for simulation time ``t_s`` (s).

        Parameters
        ----------
        t_s : float
            Simulation time, s.
        positions : array_like, shape (n_drones, 3)
            NED deviations from the hold points, m.
        velocities : array_like, shape (n_drones, 3)
            NED velocities, m/s.
        heartbeat : bool, optional
            Include a HEARTBEAT per drone.
        """
        p = np.asarray(positions, dtype=float)
        v = np.asarray(velocities, dtype=float)
        if p.shape != (self.n_drones, 3) or v.shape != (self.n_drones, 3):
            raise ValueError(f"positions {p.shape} and velocities {v.shape} must have shape ({self.n_drones}, 3)")
        lat, lon, alt = self.geodetic(p)
        relative = -(self._hold[:, 2] + p[:, 2])
        enc = self._encoders
        frames = []
        for i in range(self.n_drones):
            if heartbeat:
                frames.append(enc.heartbeat(i, t_s))
            frames.append(enc.global_position(i, t_s, lat[i], lon[i], alt[i], relative[i], v[i], 0.0))
            frames.append(enc.attitude(i, t_s))
        self._pace(t_s)
        self._write(frames)
        self.display_frames += len(frames)

    def observe(self, t_s: float, positions, velocities, frames=()) -> None:
        """One sample tick: forward its channel ``frames`` (``(t_s, bytes)`` pairs), then
        send display frames if they are due (``display_rate``, ``heartbeat_rate``).

        Parameters are those of :meth:`forward` and :meth:`display`.
        """
        self.forward(frames)
        if t_s + 1e-9 >= self._next_display:
            beat = t_s + 1e-9 >= self._next_heartbeat
            self.display(t_s, positions, velocities, heartbeat=beat)
            self._next_display = _next_time(self._next_display, t_s, self._display_period)
            if beat:
                self._next_heartbeat = _next_time(self._next_heartbeat, t_s, self._heartbeat_period)

    def _pace(self, t_s: float) -> None:
        _check_time(t_s)
        now = self._clock()
        if self._origin is None:
            self._origin = (t_s, now)
            return
        if math.isinf(self.speed):
            return
        due = self._origin[1] + (t_s - self._origin[0]) / self.speed
        self.lag_s = max(0.0, now - due)
        if due > now:
            self._sleep(due - now)

    def _write(self, frames) -> None:
        chunk = bytearray()
        for frame in frames:
            h = frame_header(frame)
            key = (h.src_system, h.src_component)
            seq = self._seq.get(key, 0)
            self._seq[key] = (seq + 1) & 0xFF
            out = resequence(frame, seq) if (seq != h.seq or h.signed) else frame
            if len(chunk) + len(out) > _DATAGRAM and chunk:
                self._conn.write(bytes(chunk))
                chunk.clear()
            chunk += out
            self.frames += 1
            self.bytes += len(out)
        if chunk:
            self._conn.write(bytes(chunk))

    def close(self) -> None:
        """Close the connection."""
        self._conn.close()

    def __enter__(self) -> "LiveStream":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close()


def _next_time(previous: float, t_s: float, period: float) -> float:
    """The next due time after ``t_s`` on a grid of ``period`` (s) from ``previous``
    (the first time, ``-inf``, starts the grid at ``t_s``)."""
    if math.isinf(previous):
        return t_s + period
    return previous + period * max(1, math.floor((t_s - previous) / period) + 1)
