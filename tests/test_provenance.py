"""Every output folder reproduces itself: scenario.toml runs again to the same results,
metadata.json says what produced them."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pandas as pd

from fleet_sim import __version__
from fleet_sim.cli import main
from fleet_sim.provenance import LIBRARIES
from fleet_sim.scenario import load_scenario, read_toml

ROOT = Path(__file__).resolve().parents[1]
TIMINGS = {"wall_time_s", "axis_steps_per_s"}


def _short_fleet(tmp_path, drones: int = 3) -> Path:
    """The 10-drone example cut to ``drones`` drones and 1 s, with per-drone initial states."""
    rows = ", ".join(f"[{0.1 * i}, {-0.05 * i}]" for i in range(drones))
    text = ((ROOT / "scenarios" / "fleet-10.toml").read_text()
            .replace("duration = 60.0", "duration = 1.0").replace("drones = 10", f"drones = {drones}")
            .replace('north = "random"', f"north = [{rows}]"))
    path = tmp_path / "short.toml"
    path.write_text(text)
    return path


def _summary(out: Path) -> dict:
    return {k: v for k, v in json.loads((out / "summary.json").read_text()).items() if k not in TIMINGS}


def test_run_again_from_its_scenario_toml(tmp_path):
    """run with --seed, then run the written scenario.toml: the same summary (timings apart)."""
    first, second = tmp_path / "first", tmp_path / "second"
    assert main(["run", str(_short_fleet(tmp_path)), "--out", str(first), "--seed", "42", "--quiet"]) == 0
    written = read_toml(first / "scenario.toml")
    assert written["seed"] == 42 and written["name"] == "fleet-10"
    assert written["fleet"]["initial_state"]["north"] == [[0.0, -0.0], [0.1, -0.05], [0.2, -0.1]]
    assert main(["run", str(first / "scenario.toml"), "--out", str(second), "--quiet"]) == 0
    assert _summary(second) == _summary(first)
    assert _summary(first)["seed"] == 42


def test_metadata_of_a_run(tmp_path):
    out = tmp_path / "out"
    argv = ["run", str(_short_fleet(tmp_path)), "--out", str(out), "--quiet"]
    assert main(argv) == 0
    meta = json.loads((out / "metadata.json").read_text())
    assert meta["fleet_sim"] == __version__ and meta["command"] == ["fleet-sim", *argv]
    assert meta["seed"] == 7 and meta["python"] == ".".join(map(str, sys.version_info[:3]))
    assert all(meta[name] for name in LIBRARIES)
    assert meta["wall_time_s"] > 0 and meta["started"].endswith("+00:00")
    source = Path(__file__).resolve().parents[1]
    if (source / ".git").exists():
        head = subprocess.run(["git", "-C", str(source), "rev-parse", "HEAD"], capture_output=True, text=True)
        if head.returncode == 0:
            assert meta["git"]["commit"] == head.stdout.strip()


def test_compare_again_from_its_scenario_toml(tmp_path):
    first, second = tmp_path / "first", tmp_path / "second"
    assert main(["compare", str(_short_fleet(tmp_path, 2)), "--out", str(first), "--seed", "5"]) == 0
    assert main(["compare", str(first / "scenario.toml"), "--out", str(second)]) == 0
    tables = [pd.read_csv(o / "compare.csv").drop(columns="wall_time_s") for o in (first, second)]
    pd.testing.assert_frame_equal(*tables)
    assert json.loads((first / "metadata.json").read_text())["seed"] == 5


def test_sweep_again_from_its_sweep_toml(tmp_path):
    base = _short_fleet(tmp_path, 2)
    sweep = tmp_path / "sweep.toml"
    sweep.write_text(f'base = "{base.name}"\nreplicates = 2\n[grid]\n"policy.kind" = ["intermittent", "continuous"]\n')
    first, second = tmp_path / "first", tmp_path / "second"
    assert main(["sweep", str(sweep), "--out", str(first), "--workers", "1", "--quiet"]) == 0
    assert read_toml(first / "sweep.toml")["base"] == "scenario.toml"
    assert main(["sweep", str(first / "sweep.toml"), "--out", str(second), "--workers", "1", "--quiet"]) == 0
    pd.testing.assert_frame_equal(pd.read_csv(first / "results.csv"), pd.read_csv(second / "results.csv"))
    assert json.loads((first / "metadata.json").read_text())["runs"] == 4


def test_scenario_toml_round_trips_the_parsed_scenario(tmp_path):
    """Per-drone initial states, "random", tables of every kind: the written file parses to the same data."""
    from fleet_sim.provenance import resolved_data, write_toml

    for name in ("fleet-30-shared.toml", "paper-example.toml", "quadrotor-dryden.toml"):
        scenario = load_scenario(ROOT / "scenarios" / name)
        write_toml(tmp_path / name, resolved_data(scenario))
        assert read_toml(tmp_path / name) == resolved_data(scenario)
    short = load_scenario(_short_fleet(tmp_path))
    write_toml(tmp_path / "short-out.toml", resolved_data(short, seed=9))
    again = load_scenario(tmp_path / "short-out.toml")
    assert again.seed == 9 and (again.fleet.initial_state["north"] == short.fleet.initial_state["north"]).all()


def test_version_flag(capsys):
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"fleet-sim {__version__}"
