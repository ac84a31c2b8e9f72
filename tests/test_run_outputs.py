"""What ``fleet-sim run`` tells: a drone outside X_0 on the terminal; what the tlog holds at the end."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from fleet_sim.cli import main
from fleet_sim.mavlink import read_tlog

ROOT = Path(__file__).resolve().parents[1]


def test_initial_state_outside_X0_is_on_the_terminal(tmp_path, capsys):
    text = (ROOT / "scenarios" / "paper-example.toml").read_text().replace("paper = [-0.14, 0.01]",
                                                                           "paper = [1.0, 1.0]")
    path = tmp_path / "outside.toml"
    path.write_text(text)
    assert main(["run", str(path), "--out", str(tmp_path / "out"), "--quiet"]) == 0
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["axes_outside_X0"] == 1
    printed = capsys.readouterr().out
    assert "outside X_0" in printed and "1 axis state(s) outside the null-controllable region" in printed


def test_no_drone_outside_X0_no_line(tmp_path, capsys):
    assert main(["run", str(ROOT / "scenarios" / "paper-example.toml"), "--out", str(tmp_path / "out"),
                 "--quiet"]) == 0
    assert "outside X_0" not in capsys.readouterr().out


def test_the_command_ends_with_its_output_flushed_files_closed_and_its_status(tmp_path):
    """``python -m fleet_sim`` exits at once after :func:`main` (no interpreter teardown):
    the whole terminal summary still arrives through a pipe, the tlog is complete, and the
    exit status is main's."""
    out, tlog = tmp_path / "out", tmp_path / "run.tlog"
    proc = subprocess.run([sys.executable, "-m", "fleet_sim", "run", str(ROOT / "scenarios" / "paper-example.toml"),
                           "--out", str(out), "--tlog", str(tlog), "--quiet"], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.rstrip().splitlines()[-1].startswith("outputs")
    summary = json.loads((out / "summary.json").read_text())
    assert len(read_tlog(tlog)) == summary["messages"] > 0
    bad = subprocess.run([sys.executable, "-m", "fleet_sim", "run", str(tmp_path / "missing.toml")],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and bad.stderr.startswith("fleet-sim: error:")


def test_frames_after_the_end_are_the_last_samples_commands(tmp_path):
    """On a shared channel a command acts one tick after its sample: the only frames stamped
    after the end are plan commands of the last samples, within one sample period, and the
    tlog and the counts agree on them."""
    text = ((ROOT / "scenarios" / "fleet-30-shared.toml").read_text().replace("duration = 30.0", "duration = 3.0"))
    path = tmp_path / "shared.toml"
    path.write_text(text)
    out, tlog = tmp_path / "out", tmp_path / "run.tlog"
    assert main(["run", str(path), "--out", str(out), "--tlog", str(tlog), "--quiet"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    records = read_tlog(tlog)
    start = records[0].timestamp_s  # the first heartbeat, at t = 0
    late = [r for r in records if r.timestamp_s - start >= summary["duration_s"]]
    assert len(records) == summary["messages"]
    assert {r.msg_type for r in late} <= {"SET_POSITION_TARGET_LOCAL_NED"}
    period = 1.0 / summary["sample_rate_hz"]
    assert all(r.timestamp_s - start < summary["duration_s"] + period for r in late)
