"""``--tlog``: the frames a run counts are the frames it writes, readable by pymavlink."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from fleet_sim.cli import main
from fleet_sim.mavlink import GCS_SYSTEM_ID, read_tlog

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("tlog-short")
    text = (ROOT / "scenarios" / "fleet-10.toml").read_text().replace("duration = 60.0", "duration = 3.0")
    scenario = out / "short.toml"
    scenario.write_text(text)
    tlog = out / "run.tlog"
    assert main(["run", str(scenario), "--out", str(out), "--tlog", str(tlog), "--quiet"]) == 0
    return json.loads((out / "summary.json").read_text()), tlog


def test_tlog_matches_summary(short_run):
    """Frame count and bytes in the tlog equal the summary's; timestamps never decrease."""
    summary, tlog = short_run
    records = read_tlog(tlog, epoch_s=None)
    assert len(records) == summary["messages"]
    assert sum(r.length for r in records) == summary["bytes"]
    by_type = {}
    for r in records:
        by_type[r.msg_type] = by_type.get(r.msg_type, 0) + 1
    assert by_type == summary["messages_by_type"]
    times = [r.timestamp_s for r in records]
    assert all(a <= b for a, b in zip(times, times[1:]))


def test_one_source_system_per_drone_and_no_sequence_gaps(short_run):
    """Systems 1..10 and the ground station; each system's sequence numbers advance by one."""
    summary, tlog = short_run
    records = read_tlog(tlog)
    systems = sorted({r.src_system for r in records})
    assert systems == list(range(1, summary["drones"] + 1)) + [GCS_SYSTEM_ID]
    last = {}
    for r in records:
        if r.src_system in last:
            assert r.seq == (last[r.src_system] + 1) % 256
        last[r.src_system] = r.seq


@pytest.mark.skipif(shutil.which("mavloss.py") is None, reason="pymavlink's mavloss.py not on PATH")
def test_mavloss_reports_no_loss(short_run):
    """pymavlink's own tool reads the log and finds no lost frame."""
    _, tlog = short_run
    proc = subprocess.run([sys.executable, shutil.which("mavloss.py"), str(tlog)],
                          capture_output=True, text=True, env={"MAVLINK20": "1", "PATH": ""})
    assert proc.returncode == 0, proc.stderr
    assert "0 lost 0.0%" in proc.stdout


def test_signing_charges_13_bytes_per_frame(tmp_path):
    """With channel.signing every frame carries a 13-byte signature, in the counts and in the tlog."""
    text = (ROOT / "scenarios" / "fleet-10.toml").read_text().replace("duration = 60.0", "duration = 1.0")
    plain, signed = tmp_path / "plain.toml", tmp_path / "signed.toml"
    plain.write_text(text)
    signed.write_text(text.replace("sample_rate = 50 ", "signing = true\nsample_rate = 50 "))
    summaries = []
    for path in (plain, signed):
        out = tmp_path / path.stem
        out.mkdir()
        assert main(["run", str(path), "--out", str(out), "--tlog", str(out / "run.tlog"), "--quiet"]) == 0
        summaries.append(json.loads((out / "summary.json").read_text()))
        records = read_tlog(out / "run.tlog")
        assert sum(r.length for r in records) == summaries[-1]["bytes"]
    assert summaries[1]["messages"] == summaries[0]["messages"]
    assert summaries[1]["bytes"] == summaries[0]["bytes"] + 13 * summaries[0]["messages"]
