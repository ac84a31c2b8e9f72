"""``fleet-sim sweep``: same rows on any number of workers or a Dask cluster; resumable."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from fleet_sim.cli import main
from fleet_sim.errors import InputError
from fleet_sim.sweep import load_sweep, run_sweep

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture()
def sweep_file(tmp_path):
    """A small sweep (6 runs) over a short copy of the 10-drone scenario."""
    base = tmp_path / "base.toml"
    base.write_text((ROOT / "scenarios" / "fleet-10.toml").read_text().replace("duration = 60.0", "duration = 1.0"))
    path = tmp_path / "sweep.toml"
    path.write_text('base = "base.toml"\nreplicates = 2\n[grid]\n"fleet.drones" = [2, 3, 4]\n'
                    '"policy.kind" = ["intermittent"]\n"duration" = [0.6]\n')
    return path


def test_same_rows_on_one_or_two_workers(sweep_file, tmp_path):
    """The table is the same whatever the number of workers; one row per run, grid keys as columns."""
    one = run_sweep(sweep_file, tmp_path / "one", workers=1, progress=False)
    two = run_sweep(sweep_file, tmp_path / "two", workers=2, progress=False)
    pd.testing.assert_frame_equal(one, two)
    assert len(one) == 6 and list(one["run"]) == list(range(6))
    assert {"fleet.drones", "seed", "safety_violations", "comm_time_s"} <= set(one.columns)
    assert list(one["seed"]) == [7, 8] * 3  # base seed + replicate
    assert (tmp_path / "one" / "results.parquet").exists()
    report = (tmp_path / "one" / "report.md").read_text()
    assert "3 grid point(s) x 2 replicate(s)" in report and "sweep.png" in report
    grid = pd.read_csv(tmp_path / "one" / "grid_summary.csv")
    assert list(grid["runs"]) == [2, 2, 2] and list(grid["fleet.drones"]) == [2, 3, 4]
    pd.testing.assert_frame_equal(pd.read_parquet(tmp_path / "one" / "results.parquet"), one)


def test_interrupted_sweep_resumes_without_redoing_runs(sweep_file, tmp_path):
    """Kill a sweep after some runs finished; the restart keeps them and ends with the same table.
    (60 runs, so that the kill lands halfway however fast the runs are.)"""
    sweep_file.write_text(sweep_file.read_text().replace("replicates = 2", "replicates = 20"))
    reference = run_sweep(sweep_file, tmp_path / "ref", workers=1, progress=False)
    out = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, "-m", "fleet_sim", "sweep", str(sweep_file), "--out", str(out),
                             "--workers", "1", "--quiet"], start_new_session=True)
    runs = out / "runs"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and len(list(runs.glob("*.json"))) < 2:
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    finished = {p.name: p.stat().st_mtime_ns for p in runs.glob("*.json")}
    assert 2 <= len(finished) < 60, "the sweep should have been killed halfway"
    resumed = run_sweep(sweep_file, out, workers=1, progress=False)
    assert {p.name: p.stat().st_mtime_ns for p in runs.glob("*.json") if p.name in finished} == finished
    pd.testing.assert_frame_equal(resumed, reference)
    # the same folder with a changed grid is refused, not silently mixed
    sweep_file.write_text(sweep_file.read_text().replace("[2, 3, 4]", "[5, 6, 7]"))
    with pytest.raises(InputError, match="another sweep"):
        run_sweep(sweep_file, out, workers=1, progress=False)


def test_dask_local_cluster_gives_the_same_rows(sweep_file, tmp_path):
    """A real dask.distributed LocalCluster runs the sweep to exactly the local rows."""
    distributed = pytest.importorskip("dask.distributed")
    local = run_sweep(sweep_file, tmp_path / "local", workers=2, progress=False)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, dashboard_address=None) as cluster:
        on_dask = run_sweep(sweep_file, tmp_path / "dask", cluster=cluster.scheduler_address, progress=False)
    pd.testing.assert_frame_equal(local, on_dask)


def test_bad_sweep_files(tmp_path, capsys):
    """Unknown keys, empty lists and invalid grid points are errors naming the file and key."""
    base = tmp_path / "base.toml"
    base.write_text((ROOT / "scenarios" / "paper-example.toml").read_text())
    bad = tmp_path / "bad.toml"
    bad.write_text('base = "base.toml"\nreplicate = 2\n')
    with pytest.raises(InputError) as err:
        load_sweep(bad)
    assert err.value.key == "replicate"
    bad.write_text('base = "base.toml"\n[grid]\n"fleet.drones" = []\n')
    with pytest.raises(InputError) as err:
        load_sweep(bad)
    assert err.value.key == "grid.fleet.drones"
    bad.write_text('base = "base.toml"\n[grid]\n"axes.paper.dmax" = [0.1, 1.5]\n')
    assert main(["sweep", str(bad), "--out", str(tmp_path / "o")]) == 2
    message = capsys.readouterr().err
    assert "grid.axes.paper.dmax" in message and "must be < umax" in message


def test_example_sweep_file_is_valid():
    """The shipped sweep example names a real scenario and expands to its runs."""
    sweep = load_sweep(ROOT / "scenarios" / "sweep-example.toml")
    assert len(sweep.runs) == 2 * 2 * 1 * 2
    assert sweep.base.name == "fleet-10.toml"
