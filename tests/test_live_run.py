"""``fleet-sim run --mavlink``: a run streamed to a ground station on a real loopback UDP
socket, read back with pymavlink; the stream changes nothing of the run's results; pacing;
bad addresses and flags."""

from __future__ import annotations

import json
import math
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import fleet_sim
from fleet_sim import mavlink as ml
from fleet_sim.cli import main
from fleet_sim.geo import geodetic_to_ned, grid_offsets
from fleet_sim.live import open_stream

ROOT = Path(__file__).resolve().parents[1]
FLEET = ROOT / "scenarios" / "fleet-10.toml"
HOME = (47.397742, 8.545594, 488.0)
TIMED = ("wall_time_s", "axis_steps_per_s")


class GroundStation:
    """A pymavlink ground station on a free loopback UDP port (bound before anything is
    sent), reading in a thread until told to stop and the link has been quiet."""

    def __init__(self):
        self.conn = ml._mavutil().mavlink_connection("udpin:127.0.0.1:0")  # MAVLINK20=1, common dialect
        self.port = self.conn.port.getsockname()[1]
        self.messages = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    @property
    def address(self) -> str:
        return f"udpout:127.0.0.1:{self.port}"

    def _read(self) -> None:
        quiet = 0.0
        while not (self._stop.is_set() and quiet >= 2.0):
            msg = self.conn.recv_match(blocking=True, timeout=0.5)
            if msg is None:
                quiet += 0.5
            else:
                quiet = 0.0
                self.messages.append(msg)

    def close(self) -> list:
        self._stop.set()
        self._thread.join(timeout=60)
        self.conn.close()
        return self.messages


def scenario_file(tmp_path, drones: int = 4, duration: float = 1.0, home=HOME) -> Path:
    text = FLEET.read_text().replace("duration = 60.0", f"duration = {duration}").replace(
        "drones = 10", f"drones = {drones}")
    if home is not None:
        text = text.replace("[fleet]\n", f"[fleet]\nhome = {list(home)}\n")
    path = tmp_path / "live.toml"
    path.write_text(text)
    return path


def test_a_run_reaches_a_ground_station(tmp_path):
    """Every drone's HEARTBEAT and GLOBAL_POSITION_INT arrive from its system id, at its
    grid point around home (within the safe region's reach), with the channel's
    LOCAL_POSITION_NED frames; nothing comes from the simulated ground station's id 255."""
    drones = 4
    path = scenario_file(tmp_path, drones)
    gcs = GroundStation()
    try:
        assert main(["run", str(path), "--out", str(tmp_path / "out"), "--quiet", "--mavlink", gcs.address,
                     "--speed", "20"]) == 0
    finally:
        messages = gcs.close()
    by_type: dict[str, list] = {}
    for m in messages:
        by_type.setdefault(m.get_type(), []).append(m)
    systems = set(range(1, drones + 1))
    assert {m.get_srcSystem() for m in by_type["HEARTBEAT"]} == systems
    assert {m.get_srcSystem() for m in by_type["GLOBAL_POSITION_INT"]} == systems
    assert {m.get_srcSystem() for m in by_type["LOCAL_POSITION_NED"]} <= systems
    assert len(by_type["LOCAL_POSITION_NED"]) > drones
    assert ml.GCS_SYSTEM_ID not in {m.get_srcSystem() for m in messages}
    assert all(m.type == 2 and m.get_srcComponent() == 1 for m in by_type["HEARTBEAT"])  # quadrotor autopilots
    grid = grid_offsets(drones, 5.0)
    reach = max(fleet_sim.load(path).axes[a].model.region.support(np.eye(2))[0] for a in ("north", "east"))
    for m in by_type["GLOBAL_POSITION_INT"]:
        ned = geodetic_to_ned(m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3, HOME)
        i = m.get_srcSystem() - 1
        off = np.linalg.norm(grid - ned[:2], axis=1)
        assert np.argmin(off) == i and off[i] <= math.hypot(reach, reach) + 0.01  # its own point, within W
        assert abs(m.relative_alt * 1e-3 - 10.0) < 2.0  # 10 m above home
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["drones"] == drones


def test_the_stream_changes_no_result(tmp_path):
    """Display frames are not the channel's: a run with the stream (and a tlog) has the
    summary of a run without either, and the tlog holds exactly the frames counted."""
    sc = fleet_sim.load(scenario_file(tmp_path, 3, 1.0))
    shared = sc.replace({"channel.bitrate": 2e5})
    for scenario in (sc, shared):
        plain = fleet_sim.run(scenario)
        gcs = GroundStation()
        try:
            with open_stream(gcs.address, scenario, speed=math.inf) as stream:
                live = fleet_sim.run(scenario, live=stream, tlog=tmp_path / "run.tlog")
        finally:
            gcs.close()
        assert stream.display_frames > 0 and stream.frames > stream.display_frames
        expect = {k: v for k, v in plain.summary.items() if k not in TIMED}
        assert {k: v for k, v in live.summary.items() if k not in TIMED} == expect
        assert len(ml.read_tlog(tmp_path / "run.tlog")) == live.summary["messages"]


def test_speed_paces_the_run(tmp_path):
    """At X times real time a run of T s takes at least about T / X s of wall clock (the
    stream's first display at the first tick, its last within a display period of T)."""
    duration, speed = 2.0, 4.0
    sc = fleet_sim.load(scenario_file(tmp_path, 2, duration))
    gcs = GroundStation()
    try:
        with open_stream(gcs.address, sc, speed=speed) as stream:
            started = time.perf_counter()
            fleet_sim.run(sc, live=stream)
            wall = time.perf_counter() - started
    finally:
        gcs.close()
    margin = 0.25 + 2 * sc.timing.Ts  # one display period (4 Hz) and two ticks of simulated time
    assert wall >= (duration - margin) / speed


def refused(capsys, argv) -> str:
    assert main([str(a) for a in argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("fleet-sim: error: "), err
    return err[0]


@pytest.mark.parametrize("extra, fragment", [
    (["--mavlink", "localhost:14550"], "--mavlink: not a MAVLink address"),
    (["--mavlink", "udpout:no-such-host.invalid:14550"], "--mavlink: cannot open"),
    (["--mavlink", "tcp:127.0.0.1:1"], "--mavlink: cannot open"),
    (["--speed", "2"], "--speed: only paces a live stream"),
    (["--mavlink", "udpout:127.0.0.1:14550", "--speed", "0"], "--speed"),
    (["--mavlink", "udpout:127.0.0.1:14550", "--speed", "fast"], "--speed"),
])
def test_bad_live_flags(tmp_path, capsys, extra, fragment):
    line = refused(capsys, ["run", scenario_file(tmp_path), "--out", tmp_path / "out", "--quiet", *extra])
    assert fragment in line
    assert not (tmp_path / "out" / "summary.json").exists()  # refused before the run


def test_a_fleet_beyond_system_ids_is_refused_on_its_file(tmp_path, capsys):
    path = scenario_file(tmp_path, drones=300, duration=0.1)
    line = refused(capsys, ["run", path, "--out", tmp_path / "out", "--quiet", "--mavlink", "udpout:127.0.0.1:14550"])
    assert f"{path}: fleet.drones:" in line


@pytest.mark.parametrize("home, fragment", [([91.0, 0.0, 0.0], "latitude"), ([0.0, -181.0, 0.0], "longitude"),
                                            ([0.0, 0.0], "3 finite numbers")])
def test_a_bad_home_is_refused(tmp_path, capsys, home, fragment):
    path = scenario_file(tmp_path, home=home)
    line = refused(capsys, ["run", path, "--out", tmp_path / "out", "--quiet"])
    assert f"{path}: fleet.home:" in line and fragment in line
