"""The run store of sweep, size and compare: fingerprinted resume, damaged files, workers
that die with their parent, a grid over seed."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from fleet_sim.cli import main
from fleet_sim.store import Job, RunStore, fingerprint
from fleet_sim.sweep import run_sweep

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture()
def sweep_file(tmp_path):
    """4 short runs of a 3-drone fleet: 2 policies x 2 replicates."""
    base = tmp_path / "base.toml"
    base.write_text((ROOT / "scenarios" / "fleet-10.toml").read_text()
                    .replace("duration = 60.0", "duration = 0.5").replace("drones = 10", "drones = 3"))
    path = tmp_path / "sweep.toml"
    path.write_text('base = "base.toml"\nreplicates = 2\n[grid]\n"policy.kind" = ["intermittent", "continuous"]\n')
    return path


def _square(x: int) -> dict:
    return {"x": x, "square": x * x}


def _job(x: int, fp: str = "fp") -> Job:
    return Job(f"r{x}", {"x": x}, fp, (x,))


# ----------------------------------------------------------------------------
# The store by itself
# ----------------------------------------------------------------------------
def test_records_are_reused_only_with_their_fingerprint(tmp_path):
    store = RunStore(tmp_path / "runs", _square, workers=0)
    assert store.run([_job(2), _job(3)]) == {"r2": _square(2), "r3": _square(3)}
    assert store.tally.computed == 2
    again = RunStore(tmp_path / "runs", _square, workers=0)
    again.run([_job(2), _job(3, "another scenario")])
    assert (again.tally.reused, again.tally.stale, again.tally.computed) == (1, 1, 1)
    assert "1 recomputed because their scenario, seed or fleet-sim version changed" in again.tally.sentence()


@pytest.mark.parametrize("damage", [
    lambda text: text[: len(text) // 2],  # truncated
    lambda text: text.replace('"square": 9', '"square": 10'),  # edited
    lambda text: json.dumps({"something": "else"}),  # foreign JSON
    lambda text: "\x00\x01 not json",  # foreign bytes
])
def test_damaged_record_is_named_and_recomputed(tmp_path, damage):
    RunStore(tmp_path / "runs", _square, workers=0).run([_job(3)])
    path = tmp_path / "runs" / "r3.json"
    path.write_text(damage(path.read_text()))
    store = RunStore(tmp_path / "runs", _square, workers=0)
    assert store.run([_job(3)]) == {"r3": _square(3)}
    assert store.tally.damaged == 1 and store.tally.computed == 1
    assert len(store.tally.warnings) == 1 and str(path) in store.tally.warnings[0]
    assert RunStore(tmp_path / "runs", _square, workers=0).read(_job(3))["row"] == _square(3)  # repaired


def test_a_folder_in_place_of_a_record_or_of_the_store(tmp_path):
    from fleet_sim.errors import InputError

    (tmp_path / "runs" / "r3.json").mkdir(parents=True)
    with pytest.raises(InputError, match="is a folder where a run record belongs") as err:
        RunStore(tmp_path / "runs", _square, workers=0).run([_job(3)])
    assert err.value.key == "--out"
    (tmp_path / "file").write_text("")
    with pytest.raises(InputError, match="cannot keep runs in") as err:
        RunStore(tmp_path / "file" / "runs", _square, workers=0)
    assert err.value.key == "--out"


def test_fingerprint_follows_scenario_seed_and_nothing_else():
    data = {"duration": 1.0, "fleet": {"drones": 3, "axes": ["x"]}}
    same = {"fleet": {"axes": ["x"], "drones": 3}, "duration": 1.0}  # another key order
    assert fingerprint(data, 1) == fingerprint(same, 1)
    assert fingerprint(data, 1) != fingerprint(data, 2)
    assert fingerprint(data, 1) != fingerprint({**data, "duration": 1.5}, 1)


# ----------------------------------------------------------------------------
# Sweeps resumed after a change or damage
# ----------------------------------------------------------------------------
def test_sweep_after_its_base_changed_recomputes_every_run(sweep_file, tmp_path, capsys):
    out = tmp_path / "out"
    first = run_sweep(sweep_file, out, workers=1, progress=False)
    base = sweep_file.parent / "base.toml"
    base.write_text(base.read_text().replace('intensity = "light"', 'intensity = "severe"'))
    assert main(["sweep", str(sweep_file), "--out", str(out), "--workers", "1", "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert "0 run(s) reused from earlier, 4 computed (4 recomputed because their scenario" in printed
    changed = pd.read_csv(out / "results.csv")
    fresh = run_sweep(sweep_file, tmp_path / "fresh", workers=1, progress=False)
    pd.testing.assert_frame_equal(changed, fresh)  # the new base's results, none of the old
    assert not changed["control_effort"].equals(first["control_effort"])
    assert "4 recomputed because their scenario" in (out / "report.md").read_text()


def test_sweep_with_a_truncated_and_an_edited_run(sweep_file, tmp_path, capsys):
    out = tmp_path / "out"
    reference = run_sweep(sweep_file, out, workers=1, progress=False)
    runs = out / "runs"
    truncated, edited = runs / "00001.json", runs / "00002.json"
    truncated.write_text(truncated.read_text()[:40])
    record = json.loads(edited.read_text())
    record["row"]["safety_violations"] = 99
    edited.write_text(json.dumps(record))
    assert main(["sweep", str(sweep_file), "--out", str(out), "--workers", "1", "--quiet"]) == 0
    captured = capsys.readouterr()
    warnings = captured.err.strip().splitlines()
    assert len(warnings) == 2 and all("recomputed" in w for w in warnings)
    assert str(truncated) in captured.err and str(edited) in captured.err
    assert "2 run(s) reused from earlier, 2 computed (2 recomputed because their file" in captured.out
    pd.testing.assert_frame_equal(pd.read_csv(out / "results.csv"), reference)


# ----------------------------------------------------------------------------
# A grid over seed
# ----------------------------------------------------------------------------
def test_grid_over_seed_is_honoured(sweep_file, tmp_path):
    sweep_file.write_text('base = "base.toml"\nreplicates = 2\n[grid]\n"seed" = [3, 10]\n')
    table = run_sweep(sweep_file, tmp_path / "out", workers=1, progress=False)
    assert list(table["seed"]) == [3, 4, 10, 11] and list(table["grid_seed"]) == [3, 3, 10, 10]
    grid = pd.read_csv(tmp_path / "out" / "grid_summary.csv")
    assert list(grid["grid_seed"]) == [3, 10] and list(grid["runs"]) == [2, 2]
    one = tmp_path / "one.toml"
    one.write_text('base = "base.toml"\nreplicates = 1\n[grid]\n"seed" = [4]\n')
    alone = run_sweep(one, tmp_path / "alone", workers=1, progress=False)
    assert alone["control_effort"].iloc[0] == table["control_effort"].iloc[1]  # seed 4 is seed 4


# ----------------------------------------------------------------------------
# Workers die with their parent
# ----------------------------------------------------------------------------
def _children(pid: int) -> set[int]:
    found = set()
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            found.update(int(c) for c in (task / "children").read_text().split())
        except OSError:
            pass
    return found


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state not in ("Z", "X")


@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="needs Linux /proc")
def test_killing_the_parent_leaves_no_worker_behind(sweep_file, tmp_path):
    base = sweep_file.parent / "base.toml"
    base.write_text(base.read_text().replace("duration = 0.5", "duration = 30.0"))
    proc = subprocess.Popen([sys.executable, "-m", "fleet_sim", "sweep", str(sweep_file), "--out",
                             str(tmp_path / "out"), "--workers", "2", "--quiet"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    workers: set[int] = set()
    while time.monotonic() < deadline and len(workers) < 2:
        workers = _children(proc.pid)
        time.sleep(0.1)
    assert len(workers) >= 2, "the sweep should have started its workers"
    os.kill(proc.pid, signal.SIGKILL)  # the parent only, not its process group
    proc.wait()
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and any(_alive(w) for w in workers):
        time.sleep(0.1)
    assert not any(_alive(w) for w in workers)
