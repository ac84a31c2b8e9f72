"""The live stream for ground stations: display frames, flat-earth positions, pacing, and a
real loopback UDP link read back with pymavlink."""

from __future__ import annotations

import math
import socket

import numpy as np
import pytest

from fleet_sim import mavlink as ml
from fleet_sim.errors import InputError
from fleet_sim.geo import DEFAULT_HOME, geodetic_to_ned, grid_offsets, ned_to_geodetic, radii


# ------------------------------------------------------------------------------ geodesy


def test_wgs84_radii():
    M0, N0 = radii(0.0)
    assert M0 == pytest.approx(6_335_439.327, abs=1e-3) and N0 == 6_378_137.0
    M90, N90 = radii(90.0)
    assert M90 == pytest.approx(N90) == pytest.approx(6_399_593.626, abs=1e-3)  # polar radius of curvature
    M45, _ = radii(45.0)
    assert M45 * math.radians(1 / 60) == pytest.approx(1852.2, abs=0.1)  # a minute of latitude at 45 deg


def test_flat_earth_conversion_round_trips_and_scales():
    rng = np.random.default_rng(5)
    ned = rng.uniform(-500, 500, (200, 3))
    for home in (DEFAULT_HOME, (52.5, 13.4, 34.0), (0.0, 179.999, 0.0), (-70.0, -0.001, 10.0)):
        lat, lon, alt = ned_to_geodetic(ned, home)
        assert np.all(np.abs(lon) <= 180.0)
        np.testing.assert_allclose(geodetic_to_ned(lat, lon, alt, home), ned, atol=1e-6)
    lat, lon, alt = ned_to_geodetic([[1000.0, 0.0, -10.0], [0.0, 1000.0, 0.0]], (60.0, 10.0, 100.0))
    M, N = radii(60.0)
    assert lat[0] - 60.0 == pytest.approx(math.degrees(1000.0 / M))
    assert lon[1] - 10.0 == pytest.approx(math.degrees(1000.0 / (N * 0.5)))  # cos 60 = 1/2
    assert alt[0] == 110.0 and alt[1] == 100.0
    with pytest.raises(ValueError, match="latitude"):
        ned_to_geodetic([0, 0, 0], (91.0, 0.0, 0.0))


def test_grid_offsets():
    off = grid_offsets(10, 5.0)
    assert off.shape == (10, 2) and len({tuple(o) for o in off}) == 10
    np.testing.assert_allclose(grid_offsets(9, 5.0).mean(axis=0), 0.0)  # a full 3 x 3 grid is centred
    gaps = np.linalg.norm(off[:, None] - off[None], axis=-1)[~np.eye(10, dtype=bool)]
    assert gaps.min() == pytest.approx(5.0)
    assert off[0, 0] > off[-1, 0] and off[0, 1] < off[1, 1]  # rows north to south, columns west to east
    np.testing.assert_array_equal(grid_offsets(1, 5.0), [[0.0, 0.0]])


# ------------------------------------------------------------------------ display frames


def test_global_position_and_attitude_frames():
    fleet = ml.MavlinkFleet(3)
    frame = fleet.global_position(2, 1.25, -35.3632611, 149.1652302, 594.5, 10.5, (1.234, -0.5, 400.0), 359.996)
    msg_type, f = ml.decode(frame)
    assert msg_type == "GLOBAL_POSITION_INT" and ml.frame_header(frame).src_system == 3
    assert (f["lat"], f["lon"], f["alt"], f["relative_alt"]) == (-353632611, 1491652302, 594500, 10500)
    assert (f["vx"], f["vy"], f["vz"]) == (123, -50, 32767)  # cm/s, clipped to int16
    assert f["time_boot_ms"] == 1250 and f["hdg"] == 0  # 359.996 deg rounds to 36000 cdeg = north
    assert ml.decode(fleet.global_position(0, 0.0, 1.0, 1.0, 0.0, 0.0, (0, 0, 0), None))[1]["hdg"] == 65535
    msg_type, a = ml.decode(fleet.attitude(1, 2.0, 0.1, -0.2, 1.5, (0.01, 0.02, 0.03)))
    assert msg_type == "ATTITUDE"
    assert [a[k] for k in ("roll", "pitch", "yaw")] == [pytest.approx(v, rel=1e-6) for v in (0.1, -0.2, 1.5)]


def test_resequence_keeps_the_message():
    fleet, signed = ml.MavlinkFleet(2), ml.MavlinkFleet(2, signing_key=bytes(range(32)))
    for frame in (fleet.telemetry(1, 3.0, (1, 2, 3), (4, 5, 6)), fleet.command(0, 3.0, (0.5, 0.0, -1.0)),
                  signed.heartbeat(0, 3.0)):
        out = ml.resequence(frame, 200)
        h = ml.frame_header(out)
        assert h.seq == 200 and not h.signed and len(out) == len(frame) - (13 if ml.frame_header(frame).signed else 0)
        assert ml.decode(out) == ml.decode(frame, key=bytes(range(32)) if ml.frame_header(frame).signed else None)


# ---------------------------------------------------------------------------- the stream


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def receive(conn, count: int, timeout: float = 5.0) -> list:
    out = []
    while len(out) < count:
        msg = conn.recv_match(blocking=True, timeout=timeout)
        if msg is None:
            break
        out.append(msg)
    return out


def test_stream_reaches_a_ground_station_over_udp():
    """A pymavlink ground station on a loopback UDP port sees every drone's HEARTBEAT and
    GLOBAL_POSITION_INT from the right system, positions within centimetres, the
    channel's frames among them, and no gap in any sequence."""
    mavutil = ml._mavutil()  # MAVLINK20=1, common dialect
    port = free_udp_port()
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}")
    n = 6
    channel = ml.MavlinkFleet(n)  # the simulated radio's encoders
    home = (47.397742, 8.545594, 488.0)
    positions = np.array([[0.12 * i, -0.07 * i, 0.03 * (i - 2)] for i in range(n)])
    velocities = np.array([[0.5, -0.25 * i, 0.1] for i in range(n)])
    try:
        with ml.LiveStream(f"udpout:127.0.0.1:{port}", n, home=home, spacing=4.0, altitude=12.0,
                           speed=math.inf) as stream:
            frames = [(0.0, channel.heartbeat(i, 0.0)) for i in range(n)]
            frames += [(0.0, channel.telemetry(i, 0.0, positions[i], velocities[i])) for i in range(n)]
            seq_before = [channel.next_seq(i) for i in range(n)]
            stream.observe(0.0, positions, velocities, frames)
            stream.observe(0.02, positions, velocities, [(0.02, channel.command(0, 0.02, (1.0, 0.0, 0.0)))])
            assert [channel.next_seq(i) for i in range(n)] == seq_before  # display frames use their own encoders
            sent = stream.frames
            assert sent == 2 * n + 3 * n + 1 and stream.display_frames == 3 * n
            messages = receive(gcs, sent)
            expected_points = stream.hold_points() + positions
    finally:
        gcs.close()
    assert len(messages) == sent
    assert gcs.mav_loss == 0  # one unbroken sequence per system and component on this link
    by_type = {}
    for m in messages:
        by_type.setdefault(m.get_type(), []).append(m)
    beats = by_type["HEARTBEAT"]
    assert sorted(m.get_srcSystem() for m in beats) == sorted(2 * list(range(1, n + 1)))  # channel's + display
    assert all(m.type == 2 and m.get_srcComponent() == 1 for m in beats)  # quadrotor, autopilot component
    fixes = {m.get_srcSystem(): m for m in by_type["GLOBAL_POSITION_INT"]}
    assert sorted(fixes) == list(range(1, n + 1))
    for i in range(n):
        m = fixes[i + 1]
        back = geodetic_to_ned(m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3, home)
        np.testing.assert_allclose(back, expected_points[i], atol=0.01)  # degE7 is about 1 cm
        assert m.relative_alt == round(1000 * (12.0 - positions[i, 2]))
        assert (m.vx, m.vy, m.vz) == tuple(round(100 * v) for v in velocities[i])
    assert len(by_type["ATTITUDE"]) == n and len(by_type["LOCAL_POSITION_NED"]) == n
    assert len(by_type["SET_POSITION_TARGET_LOCAL_NED"]) == 1
    # the grid: neighbouring hold points `spacing` apart around home
    assert np.linalg.norm(stream.hold_points()[1, :2] - stream.hold_points()[0, :2]) == pytest.approx(4.0)


def test_display_frames_follow_their_rates():
    port = free_udp_port()
    with ml.LiveStream(f"udpout:127.0.0.1:{port}", 2, speed=math.inf, display_rate=4.0, heartbeat_rate=1.0) as s:
        zeros = np.zeros((2, 3))
        for k in range(100):  # 2 s of 50 Hz ticks
            s.observe(0.02 * k, zeros, zeros)
    # displays at 0, 0.25, ..., 1.75 s: 8, with heartbeats at 0 and 1 s
    assert s.display_frames == 2 * (8 * 2 + 2)


def test_pacing_follows_simulated_time():
    clock = [100.0]
    slept = []

    def sleep(dt):
        slept.append(dt)
        clock[0] += dt

    stream = ml.LiveStream(f"udpout:127.0.0.1:{free_udp_port()}", 1, speed=2.0, clock=lambda: clock[0], sleep=sleep)
    beat = ml.MavlinkFleet(1).heartbeat
    for t in (0.0, 1.0, 3.0):
        stream.forward([(t, beat(0, t))])
    assert slept == pytest.approx([0.5, 1.0])  # twice real time
    clock[0] += 5.0  # the simulation fell behind
    stream.forward([(3.5, beat(0, 3.5))])
    assert len(slept) == 2 and stream.lag_s == pytest.approx(4.75)
    stream.close()


@pytest.mark.parametrize("address, match", [
    ("localhost:14550", "not a MAVLink address"),
    ("udpout:127.0.0.1", "not a MAVLink address"),
    ("udpout:127.0.0.1:70000", "not a MAVLink address"),
    ("serial:/dev/ttyUSB0", "not a MAVLink address"),
    ("udpout:no-such-host.invalid:14550", "cannot open"),
    ("tcp:127.0.0.1:1", "cannot open"),
])
def test_bad_addresses_are_input_errors(address, match):
    with pytest.raises(InputError, match=match) as info:
        ml.LiveStream(address, 2)
    assert info.value.key == "--mavlink"


def test_bad_speed_and_home_are_input_errors():
    with pytest.raises(InputError, match="inf for as fast as possible") as info:
        ml.LiveStream(f"udpout:127.0.0.1:{free_udp_port()}", 2, speed=0)
    assert info.value.key == "--speed"
    with pytest.raises(InputError, match="latitude") as info:
        ml.LiveStream(f"udpout:127.0.0.1:{free_udp_port()}", 2, home=(95.0, 0.0, 0.0))
    assert info.value.key == "fleet.home"
    with pytest.raises(InputError, match="system ids") as info:
        ml.LiveStream(f"udpout:127.0.0.1:{free_udp_port()}", 255)
    assert info.value.key == "fleet.drones"
