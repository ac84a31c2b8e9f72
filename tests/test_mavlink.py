"""Tests of fleet_sim.mavlink: frames, sequence numbers, signing, fast lengths, tlogs."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from conftest import examples

from fleet_sim import mavlink as ml

KEY = bytes(range(32))


def f32(x):
    return float(np.float32(x))


# ------------------------------------------------------------------ frames decode back


def test_telemetry_decodes_to_the_values_sent():
    rng = np.random.default_rng(1)
    fleet = ml.MavlinkFleet(4)
    for drone in range(4):
        p, v = rng.normal(0, 50, 3), rng.normal(0, 5, 3)
        frame = fleet.telemetry(drone, 12.3456, p, v)
        msg_type, fields = ml.decode(frame)
        header = ml.frame_header(frame)
        assert msg_type == "LOCAL_POSITION_NED"
        assert (header.msg_id, header.src_system, header.src_component) == (32, drone + 1, 1)
        assert fields["time_boot_ms"] == 12346
        assert [fields[k] for k in ("x", "y", "z")] == [f32(a) for a in p]
        assert [fields[k] for k in ("vx", "vy", "vz")] == [f32(a) for a in v]
        assert len(frame) == ml.TELEMETRY_MAX_LEN == 40


def test_command_is_acceleration_only_local_ned_from_the_gcs():
    fleet = ml.MavlinkFleet(3)
    accel = (0.25, -1.5, 9.80665)
    frame = fleet.command(2, 1.0, accel, time_boot_ms=777)
    msg_type, fields = ml.decode(frame)
    header = ml.frame_header(frame)
    assert msg_type == "SET_POSITION_TARGET_LOCAL_NED"
    assert (header.src_system, header.src_component) == (255, ml.GCS_COMPONENT_ID) == (255, 190)
    assert fields["type_mask"] == 0x0C3F
    assert fields["coordinate_frame"] == 1  # MAV_FRAME_LOCAL_NED
    assert (fields["target_system"], fields["target_component"]) == (3, 1)
    assert fields["time_boot_ms"] == 777
    assert [fields[k] for k in ("afx", "afy", "afz")] == [f32(a) for a in accel]
    assert all(fields[k] == 0.0 for k in ("x", "y", "z", "vx", "vy", "vz", "yaw", "yaw_rate"))
    assert len(frame) == ml.COMMAND_LEN == 65


def test_link_on_and_off_use_set_message_interval_and_an_ack():
    fleet = ml.MavlinkFleet(2, gcs_system=250)
    on = fleet.link_on(1, 3.0, rate_hz=3.0)
    off = fleet.link_off(1, 4.0)
    for frames, interval in ((on, f32(1e6 / 3.0)), (off, -1.0)):
        assert [len(f) for f in frames] == [ml.COMMAND_LONG_LEN, ml.COMMAND_ACK_LEN] == [44, 22]
        (cmd_type, cmd), (ack_type, ack) = (ml.decode(f) for f in frames)
        cmd_h, ack_h = (ml.frame_header(f) for f in frames)
        assert (cmd_type, ack_type) == ("COMMAND_LONG", "COMMAND_ACK")
        assert (cmd_h.src_system, cmd_h.src_component) == (250, 190)
        assert (ack_h.src_system, ack_h.src_component) == (2, 1)
        assert cmd["command"] == ack["command"] == 511  # MAV_CMD_SET_MESSAGE_INTERVAL
        assert (cmd["target_system"], cmd["target_component"]) == (2, 1)
        assert cmd["param1"] == 32.0 and cmd["param2"] == interval
        assert ack["result"] == 0  # MAV_RESULT_ACCEPTED
        assert (ack["target_system"], ack["target_component"]) == (250, 190)
    with pytest.raises(ValueError, match="rate_hz"):
        fleet.link_on(0, 0.0, rate_hz=0.0)


def test_heartbeats_of_drone_and_ground_station():
    fleet = ml.MavlinkFleet(1)
    (d_type, drone), (g_type, gcs) = ml.decode(fleet.heartbeat(0, 0.0)), ml.decode(fleet.heartbeat(None, 0.0))
    assert d_type == g_type == "HEARTBEAT"
    assert (drone["type"], drone["autopilot"], drone["system_status"]) == (2, 3, 4)  # quad, ArduPilot, active
    assert drone["base_mode"] & 128 and drone["custom_mode"] == 4  # armed, GUIDED
    assert (gcs["type"], gcs["autopilot"], gcs["system_status"]) == (6, 8, 4)  # GCS, invalid, active
    assert len(fleet.heartbeat(0, 1.0)) == len(fleet.heartbeat(None, 1.0)) == ml.HEARTBEAT_LEN == 21


def test_bad_arguments_fail_loudly():
    with pytest.raises(ValueError, match="n_drones"):
        ml.MavlinkFleet(255)
    with pytest.raises(ValueError, match="gcs_system"):
        ml.MavlinkFleet(10, gcs_system=5)
    with pytest.raises(ValueError, match="32 bytes"):
        ml.MavlinkFleet(1, signing_key=b"short")
    fleet = ml.MavlinkFleet(2)
    with pytest.raises(ValueError, match="drone index"):
        fleet.telemetry(2, 0.0, (0, 0, 0), (0, 0, 0))
    with pytest.raises(ValueError, match="float32"):
        fleet.telemetry(0, 0.0, (1e39, 0, 0), (0, 0, 0))
    with pytest.raises(ValueError, match="float32"):
        ml.telemetry_lengths([[1e39, 0, 0]], [[0, 0, 0]])
    with pytest.raises(ValueError, match=">= 0"):
        fleet.telemetry(0, -1.0, (0, 0, 0), (0, 0, 0))
    with pytest.raises(ValueError, match=">= 0"):
        ml.MavlinkFleet(1, signing_key=KEY).heartbeat(0, -0.5)
    with pytest.raises(ValueError, match="CRC"):
        frame = bytearray(fleet.heartbeat(0, 0.0))
        frame[12] ^= 0xFF
        ml.decode(bytes(frame))


# --------------------------------------------------------------------- sequence numbers


def test_sequence_numbers_advance_per_system_and_wrap():
    fleet = ml.MavlinkFleet(3)
    seqs = {1: [], 2: [], 255: []}
    for i in range(600):
        t = 0.01 * i
        frames = [fleet.telemetry(0, t, (i, 0, 0), (0, 0, 0)), fleet.command(0, t, (1, 0, 0))]
        if i % 3 == 0:
            frames += fleet.link_on(1, t, 5.0)  # one GCS frame and one drone-2 frame
        for frame in frames:
            h = ml.frame_header(frame)
            seqs[h.src_system].append(h.seq)
    assert fleet.next_seq(2) == 0  # drone 3 sent nothing
    for sysid, seq in seqs.items():
        assert seq == [k % 256 for k in range(len(seq))], sysid
    assert len(seqs[1]) == 600 and 255 in seqs[1] and seqs[1][256] == 0  # wrapped 255 -> 0
    assert len(seqs[255]) == 800 and len(seqs[2]) == 200
    assert fleet.next_seq(0) == 600 % 256 and fleet.next_seq(None) == 800 % 256


# ----------------------------------------------------------------------------- signing


def test_signed_frames_are_13_bytes_longer_and_verify():
    plain, signed = ml.MavlinkFleet(2), ml.MavlinkFleet(2, signing_key=KEY, link_ids={255: 7})
    for make in (
        lambda f: [f.telemetry(1, 2.5, (1, 2, 3), (4, 0, 0))],
        lambda f: [f.command(1, 2.5, (0.1, 0.2, 0.3))],
        lambda f: [f.heartbeat(None, 2.5)],
        lambda f: f.link_on(0, 2.5, 10.0),
    ):
        for p, s in zip(make(plain), make(signed)):
            assert len(s) == len(p) + ml.SIGNATURE_LEN
            assert ml.decode(s, key=KEY) == ml.decode(p)  # verified with the key
            assert ml.frame_header(s).signed and not ml.frame_header(p).signed
            with pytest.raises(ValueError, match="signature"):
                ml.decode(s, key=bytes(32))  # wrong key
            with pytest.raises(ValueError, match="signature"):
                ml.decode(p, key=KEY)  # unsigned frames are rejected once signing is on
    gcs = ml.frame_header(signed.heartbeat(None, 3.0))
    drone = ml.frame_header(signed.heartbeat(1, 3.0))
    assert (gcs.link_id, drone.link_id) == (7, 2)
    assert drone.signing_timestamp == ml.signing_timestamp(3.0) == (ml.DEFAULT_EPOCH_S - ml.SIGNING_EPOCH_S + 3) * 100_000


def test_signing_timestamps_follow_simulation_time_and_strictly_increase():
    fleet = ml.MavlinkFleet(1, signing_key=KEY, epoch_s=ml.SIGNING_EPOCH_S)
    stamps = [ml.frame_header(fleet.telemetry(0, t, (1, 1, 1), (0, 0, 0))).signing_timestamp
              for t in (0.0, 0.0, 0.0, 1.0, 1.0)]
    assert stamps == [0, 1, 2, 100_000, 100_001]


# ------------------------------------------------------------------------- fast lengths


def _packed_telemetry(p, v, ms, signed):
    fleet = ml.MavlinkFleet(1, signing_key=KEY if signed else None)
    return np.array([len(fleet.telemetry(0, 0.0, pi, vi, time_boot_ms=int(m))) for pi, vi, m in zip(p, v, ms)])


def test_documented_telemetry_lengths():
    p = [[1.0, 2.0, 3.0], [1.0, 2.0, 3.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]
    v = [[4.0, 5.0, 6.0], [4.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
    ms = [1000, 1000, 0, 1, 1 << 24, 0]
    expected = [40, 32, 13, 13, 16, 40]
    assert list(ml.telemetry_lengths(p, v, ms)) == expected
    assert list(_packed_telemetry(p, v, ms, signed=False)) == expected
    assert list(ml.telemetry_lengths(p, v, ms, signed=True)) == [n + 13 for n in expected]


def test_fast_telemetry_lengths_equal_packed_lengths():
    rng = np.random.default_rng(7)
    k = 1500
    p = rng.normal(0, 100, (k, 3)) * 10.0 ** rng.integers(-45, 5, (k, 3))
    v = rng.normal(0, 10, (k, 3))
    specials = np.array([0.0, -0.0, 1e-45, -1e-45, 1e-46, 1.4e-45, 3.4e38, -3.4e38, np.inf, -np.inf, np.nan])
    for a in (p, v):
        s = rng.random((k, 3)) < 0.15
        a[s] = rng.choice(specials, s.sum())
    # zero trailing fields: keep only the first n of the six floats
    n_kept = rng.integers(0, 7, k)
    both = np.hstack([p, v])
    both[np.arange(6)[None, :] >= n_kept[:, None]] = 0.0
    p, v = both[:, :3], both[:, 3:]
    ms = np.where(rng.random(k) < 0.5, 0, rng.integers(0, 1 << 32, k, dtype=np.uint64))
    for signed in (False, True):
        fast = ml.telemetry_lengths(p, v, ms, signed=signed)
        assert fast.shape == (k,) and fast.dtype == np.int64
        np.testing.assert_array_equal(fast, _packed_telemetry(p, v, ms, signed))
    lengths = ml.telemetry_lengths(p, v, ms)
    assert {13, 40}.issubset(set(lengths.tolist())) and len(set(lengths.tolist())) > 10


_f = st.one_of(
    st.sampled_from([0.0, -0.0, 1e-46, -1e-46, 1e-45, 5e-324, float("inf"), float("nan")]),
    st.floats(width=32),
    st.floats(min_value=-1e-38, max_value=1e-38),
    st.floats(min_value=-1e4, max_value=1e4),
)


@settings(max_examples=examples(300), deadline=None)
@given(st.lists(_f, min_size=6, max_size=6), st.integers(0, 2**32 - 1) | st.just(0))
def test_fast_lengths_property(values, ms):
    p, v = [values[:3]], [values[3:]]
    assert ml.telemetry_lengths(p, v, ms)[0] == _packed_telemetry(p, v, [ms], signed=False)[0]
    fleet = ml.MavlinkFleet(1)
    assert ml.command_lengths(p, ms)[0] == len(fleet.command(0, 0.0, p[0], time_boot_ms=ms))


def test_fast_command_lengths_equal_packed_lengths():
    rng = np.random.default_rng(3)
    k = 300
    a = rng.normal(0, 3, (k, 3))
    a[rng.random((k, 3)) < 0.4] = 0.0
    fleet, sfleet = ml.MavlinkFleet(5), ml.MavlinkFleet(5, signing_key=KEY)
    drones = rng.integers(0, 5, k)
    packed = [len(fleet.command(int(d), 0.0, ai)) for d, ai in zip(drones, a)]
    signed = [len(sfleet.command(int(d), 0.0, ai)) for d, ai in zip(drones, a)]
    np.testing.assert_array_equal(ml.command_lengths(a, 0, drones + 1), packed)
    np.testing.assert_array_equal(ml.command_lengths(a, 0, drones + 1, signed=True), signed)
    assert set(packed) == {ml.COMMAND_LEN} and set(signed) == {ml.COMMAND_LEN + 13}


# --------------------------------------------------------------------------------- tlog


def _write_log(path, *, signing_key=None):
    """Several drones and frame kinds; returns the writer and what was written."""
    fleet = ml.MavlinkFleet(3, signing_key=signing_key)
    rng = np.random.default_rng(11)
    written = []  # (t_s, frame)
    with ml.TlogWriter(path) as log:
        for i in range(400):
            t = 0.02 * i + 1e-6 * (i % 7)
            frames = []
            if i % 50 == 0:
                frames += [fleet.heartbeat(None, t)] + [fleet.heartbeat(d, t) for d in range(3)]
            if i == 10:
                frames += fleet.link_on(2, t, 25.0)
            if i == 300:
                frames += fleet.link_off(2, t)
            d = i % 3
            frames.append(fleet.telemetry(d, t, rng.normal(0, 5, 3), rng.normal(0, 1, 3) * (i % 2)))
            frames.append(fleet.command(d, t, rng.normal(0, 1, 3)))
            for frame in frames:
                log.write(t, frame)
                written.append((t, frame))
    return log, written


@pytest.mark.parametrize("signing_key", [None, KEY])
def test_tlog_reads_back_with_pymavlink(tmp_path, signing_key):
    path = tmp_path / "fleet.tlog"
    log, written = _write_log(path, signing_key=signing_key)
    assert log.closed and log.frames == len(written)
    assert log.frame_bytes == sum(len(f) for _, f in written)
    assert path.stat().st_size == log.file_bytes == log.frame_bytes + 8 * log.frames

    records = ml.read_tlog(path, epoch_s=ml.DEFAULT_EPOCH_S)
    assert len(records) == log.frames
    assert sum(r.length for r in records) == log.frame_bytes
    assert {(r.src_system, r.src_component) for r in records} == {(1, 1), (2, 1), (3, 1), (255, 190)}
    assert {r.msg_type for r in records} == {
        "HEARTBEAT", "LOCAL_POSITION_NED", "SET_POSITION_TARGET_LOCAL_NED", "COMMAND_LONG", "COMMAND_ACK"}
    times = np.array([r.timestamp_s for r in records])
    assert np.all(np.diff(times) >= 0)
    np.testing.assert_allclose(times, [t for t, _ in written], rtol=0, atol=5e-7)
    for r, (_, frame) in zip(records, written):
        h = ml.frame_header(frame)
        assert (r.src_system, r.seq, r.length) == (h.src_system, h.seq, len(frame))
    for sysid in (1, 2, 3, 255):
        seq = [r.seq for r in records if r.src_system == sysid]
        assert seq == [k % 256 for k in range(len(seq))], sysid
    unix = ml.read_tlog(path)  # without an epoch: Unix seconds
    assert unix[0].timestamp_s == ml.tlog_usec(0.0) / 1e6 == ml.DEFAULT_EPOCH_S


def test_tlog_timestamps_are_big_endian_unix_microseconds(tmp_path):
    path = tmp_path / "one.tlog"
    frame = ml.MavlinkFleet(1).heartbeat(0, 1.5)
    with ml.TlogWriter(path, epoch_s=1_000_000_000) as log:
        log.write(1.5, frame)
        with pytest.raises(ValueError, match="backwards"):
            log.write(1.0, frame)
        with pytest.raises(ValueError, match="MAVLink 2"):
            log.write(2.0, b"\x00")
    data = path.read_bytes()
    assert data == (1_000_000_001_500_000).to_bytes(8, "big") + frame
    assert (log.frames, log.frame_bytes) == (1, len(frame))


def _mavlogdump():
    exe = shutil.which("mavlogdump.py")
    if exe is None:
        pytest.skip("mavlogdump.py not on PATH")
    return exe


def test_mavlogdump_parses_the_tlog(tmp_path):
    exe = _mavlogdump()
    path = tmp_path / "fleet.tlog"
    log, written = _write_log(path, signing_key=KEY)
    env = dict(os.environ, MAVLINK20="1")
    out = subprocess.run([sys.executable, exe, "--show-source", "--show-seq", str(path)],
                         capture_output=True, text=True, env=env, timeout=60, check=True).stdout
    lines = [ln for ln in out.splitlines() if "srcSystem=" in ln]
    assert len(lines) == log.frames
    parsed = [re.search(r"(\w+) \{.*srcSystem=(\d+) srcComponent=(\d+) seq=(\d+)", ln).groups() for ln in lines]
    expected = []
    for _, frame in written:
        h = ml.frame_header(frame)
        expected.append((ml.decode(frame)[0], str(h.src_system), str(h.src_component), str(h.seq)))
    assert parsed == expected
    assert "BAD_DATA" not in out


def test_read_tlog_works_after_mavutil_was_loaded_for_mavlink1(tmp_path):
    # In a fresh interpreter without MAVLINK20: importing the module leaves the
    # environment alone, and read_tlog copes with a mavutil already in MAVLink 1 mode.
    script = f"""
import os
from pymavlink import mavutil
assert mavutil.mavlink.WIRE_PROTOCOL_VERSION == "1.0"
from fleet_sim import mavlink as ml
assert "MAVLINK20" not in os.environ
fleet = ml.MavlinkFleet(2)
with ml.TlogWriter({str(tmp_path / "a.tlog")!r}) as log:
    for i in range(5):
        log.write(0.1 * i, fleet.telemetry(i % 2, 0.1 * i, (1, 2, 3), (0, 0, 0)))
records = ml.read_tlog({str(tmp_path / "a.tlog")!r})
assert [r.seq for r in records] == [0, 0, 1, 1, 2], records
assert [r.length for r in records] == [28] * 5, records  # 10 + 16 (up to z) + 2
print("ok")
"""
    env = {k: v for k, v in os.environ.items() if k not in ("MAVLINK20", "MAVLINK_DIALECT")}
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env["PYTHONPATH"] = root + os.pathsep + env.get("PYTHONPATH", "")
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"
