"""``fleet-sim size``: bounds, the bracketing search, resumable runs, the acceptance check."""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from fleet_sim.cli import main
from fleet_sim.errors import InputError
from fleet_sim.scenario import load_scenario
from fleet_sim.store import RunStore
from fleet_sim.sizing import (
    MAX_STEPS,
    Search,
    bounds,
    format_bitrate,
    parse_request,
    run_size,
    stable_bitrate,
    worst_case_duty,
)

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "scenarios" / "fleet-30-shared.toml"
TOLERANCE = 0.1
FAST = ["--drones", "6", "--seeds", "1", "--tolerance", str(TOLERANCE), "--duration", "2", "--quiet"]
"""6 drones of the example fleet for 2 s, one seed: a sizing of both policies in ~15 s on 2 cores."""
CONTRACT = ["drones", "policy", "min_bitrate", "found", "necessary_bps", "worst_case_bps", "duty",
            "bits_per_sample", "evaluations", "seeds", "ratio_to_continuous"]


@pytest.fixture(scope="module")
def sized(tmp_path_factory) -> Path:
    """The example fleet sized once on two workers (intermittent and continuous)."""
    out = tmp_path_factory.mktemp("size") / "two"
    assert main(["size", str(SCENARIO), *FAST, "--workers", "2", "--out", str(out)]) == 0
    return out


# ----------------------------------------------------------------------------
# On the example fleet
# ----------------------------------------------------------------------------
def test_intermittent_needs_at_most_80_percent_of_continuous(sized):
    """The issue's acceptance check, measured: intermittent <= 0.8 x continuous, and intermittent's
    minimum lies between its necessary bound and continuous's minimum."""
    table = pd.read_csv(sized / "sizing.csv").set_index("policy")
    inter, cont = table.loc["intermittent"], table.loc["continuous"]
    print(f"\n6 drones, 2 s: intermittent {format_bitrate(inter.min_bitrate)} (necessary "
          f"{format_bitrate(inter.necessary_bps)}, worst case {format_bitrate(inter.worst_case_bps)}, duty "
          f"{inter.duty:.3f}), continuous {format_bitrate(cont.min_bitrate)} (necessary "
          f"{format_bitrate(cont.necessary_bps)}); ratio {inter.ratio_to_continuous:.3f}")
    assert inter.found and cont.found
    assert inter.min_bitrate <= 0.8 * cont.min_bitrate
    # bitrates run are rounded to 6 digits, and the first bisection is the necessary bound itself
    assert stable_bitrate(inter.necessary_bps) <= inter.min_bitrate <= cont.min_bitrate
    assert inter.ratio_to_continuous == pytest.approx(inter.min_bitrate / cont.min_bitrate)
    assert cont.ratio_to_continuous == 1.0
    assert cont.duty == 1.0 and cont.worst_case_duty == 1.0
    assert inter.duty < inter.worst_case_duty < 1.0  # measured below the design's worst case


def test_occupancy_at_the_minimum(sized):
    """sizing.csv gives the occupancy of the runs at the minimum bitrate and its ratio to
    the necessary average; sizing_runs.csv the occupancy of every run."""
    from fleet_sim.sizing import OCCUPANCY

    table = pd.read_csv(sized / "sizing.csv")
    runs = pd.read_csv(sized / "sizing_runs.csv")
    for _, row in table.iterrows():
        at_min = runs[(runs.policy == row.policy) & (runs.bitrate == row.min_bitrate)]
        assert len(at_min) == row.seeds
        assert row.drones_on_peak == at_min.drones_on_peak.max() <= row.drones
        assert row.drones_on_mean == pytest.approx(at_min.drones_on_mean.mean())
        assert row.samples_granted_p99 <= row.drones_on_p99 <= row.drones_on_peak
        assert row.ratio_to_necessary == pytest.approx(row.min_bitrate / row.necessary_bps)
    assert runs[OCCUPANCY].notna().all().all()
    assert (runs[runs.policy == "continuous"].early_wakes == 0).all()  # nobody is ever off
    assert "drones on mean / p99 / peak" in (sized / "report.md").read_text()


def test_outputs_follow_the_contract(sized):
    """sizing.csv has the contract columns, one row per (drones, policy); the other outputs exist."""
    table = pd.read_csv(sized / "sizing.csv")
    assert set(CONTRACT) <= set(table.columns)
    assert list(table["policy"]) == ["intermittent", "continuous"] and set(table["drones"]) == {6}
    assert (table["seeds"] == 1).all() and (table["evaluations"] >= 3).all()
    runs = pd.read_csv(sized / "sizing_runs.csv")
    assert {"drones", "policy", "bitrate", "seed", "deadline_misses", "safety_violations", "link_duty",
            "air_load_bps", "pass"} <= set(runs.columns)
    assert len(runs) == table["runs"].sum() == len(list((sized / "runs").glob("*.json")))
    assert (sized / "sizing.png").stat().st_size > 10_000
    report = (sized / "report.md").read_text()
    assert "6 drones need " in report and "% of continuous" in report and "sizing.png" in report


def test_found_minimum_passes_and_the_bitrate_below_failed(sized):
    """At min_bitrate every run passed; the largest bitrate run below it failed, within the tolerance."""
    table = pd.read_csv(sized / "sizing.csv")
    runs = pd.read_csv(sized / "sizing_runs.csv")
    for _, row in table.iterrows():
        mine = runs[(runs.drones == row.drones) & (runs.policy == row.policy)]
        at = mine[mine.bitrate == row.min_bitrate]
        assert len(at) == row.seeds and at["pass"].all()
        assert not mine[mine.bitrate < row.min_bitrate]["pass"].any()  # monotone on this example
        below = mine[mine.bitrate < row.min_bitrate].bitrate.max()
        assert below == row.lo_bps
        assert not mine[mine.bitrate == below]["pass"].all()
        assert row.min_bitrate / below <= 1 + TOLERANCE
        ok = (at.deadline_misses == 0) & (at.safety_violations == 0)
        assert ok.all()


def test_rerun_recomputes_nothing(sized, monkeypatch):
    """A second size into the same folder reads every run back: no pool, files untouched, same table."""
    before = {p.name: p.stat().st_mtime_ns for p in (sized / "runs").glob("*.json")}
    table = (sized / "sizing.csv").read_text()

    def no_pool(self, runs):
        raise AssertionError("a finished run was computed again")

    monkeypatch.setattr(RunStore, "_local", no_pool)
    assert main(["size", str(SCENARIO), *FAST, "--workers", "2", "--out", str(sized)]) == 0
    assert {p.name: p.stat().st_mtime_ns for p in (sized / "runs").glob("*.json")} == before
    assert (sized / "sizing.csv").read_text() == table


def test_one_or_two_workers_give_identical_tables(sized, tmp_path):
    """The lockstep search is deterministic: one worker gives byte-identical tables."""
    out = tmp_path / "one"
    assert main(["size", str(SCENARIO), *FAST, "--workers", "1", "--out", str(out)]) == 0
    for name in ("sizing.csv", "sizing_runs.csv"):
        assert (out / name).read_text() == (sized / name).read_text()


def test_dask_local_cluster_gives_the_same_tables(sized, tmp_path):
    """On a real dask.distributed LocalCluster the sizing ends in exactly the local tables."""
    distributed = pytest.importorskip("dask.distributed")
    out = tmp_path / "dask"
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, dashboard_address=None) as cluster:
        assert main(["size", str(SCENARIO), *FAST, "--cluster", cluster.scheduler_address, "--out", str(out)]) == 0
    for name in ("sizing.csv", "sizing_runs.csv"):
        assert (out / name).read_text() == (sized / name).read_text()


def test_runs_of_another_scenario_are_recomputed(sized, tmp_path):
    """Runs of another duration are never mixed in: their fingerprints differ, so they are
    computed again (and counted), and what the folder then holds are runs of the new duration."""
    out = tmp_path / "other"
    shutil.copytree(sized, out)
    request = parse_request(SCENARIO, "6", policies="continuous", seeds=1, tolerance=TOLERANCE, duration=1.0)
    sizing, runs = run_size(request, out, workers=1, progress=False)
    tally = sizing.attrs["tally"]
    assert tally.reused == 0 and tally.stale >= 1 and tally.computed == len(runs)
    assert (runs["seed"] == load_scenario(SCENARIO).seed).all()
    records = [json.loads(p.read_text()) for p in (out / "runs").glob("n6_continuous_*.json")]
    used = [r for r in records if r["key"]["bitrate"] in set(runs["bitrate"])]
    assert len(used) == len(runs) and {r["row"]["duration_s"] for r in used} == {1.0}  # old runs replaced
    assert f"{tally.stale} recomputed because their scenario" in (out / "report.md").read_text()
    again, _ = run_size(request, out, workers=1, progress=False)
    assert again.attrs["tally"].reused == len(runs) and again.attrs["tally"].computed == 0


# ----------------------------------------------------------------------------
# Bad input
# ----------------------------------------------------------------------------
def test_bad_drones_exit_status_2_with_one_line():
    """The installed command: exit status 2 and one line on stderr naming --drones."""
    proc = subprocess.run([sys.executable, "-m", "fleet_sim", "size", str(SCENARIO), "--drones", "10,abc"],
                          check=False, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "--drones" in lines[0] and "Traceback" not in proc.stderr


@pytest.mark.parametrize("args, key", [
    (["--drones", "0"], "--drones"),
    (["--drones", "10,,20"], "--drones"),
    (["--drones", "1.5"], "--drones"),
    (["--drones", "5,5"], "--drones"),
    (["--drones", "5", "--policies", "intermittent,sometimes"], "--policies"),
    (["--drones", "5", "--seeds", "0"], "--seeds"),
    (["--drones", "5", "--tolerance", "0"], "--tolerance"),
    (["--drones", "5", "--tolerance", "-0.1"], "--tolerance"),
    (["--drones", "5", "--workers", "0"], "--workers"),
])
def test_bad_flags_name_the_flag(args, key, capsys, tmp_path):
    assert main(["size", str(SCENARIO), *args, "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and key in err[0]
    assert not (tmp_path / "x").exists()


def test_scenario_invalid_at_one_fleet_size_gives_its_own_message(tmp_path, capsys):
    """Initial states for 3 drones: sizing 3 and 4 drones is refused before anything runs."""
    text = (SCENARIO.read_text().replace("drones = 30", "drones = 3")
            .replace('north = "origin"', "north = [[0.0, 0.0], [0.0, 0.0], [0.0, 0.0]]"))
    path = tmp_path / "three.toml"
    path.write_text(text)
    assert main(["size", str(path), "--drones", "3,4", "--out", str(tmp_path / "x"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "fleet.initial_state.north" in err[0] and "4 drones" in err[0]
    assert str(path) in err[0] and not (tmp_path / "x").exists()


# ----------------------------------------------------------------------------
# Pieces, without simulation
# ----------------------------------------------------------------------------
def test_bounds_formula():
    """N duty f bits / (1 - 2 latency f), for the measured and the design duty."""
    necessary, worst = bounds(10, 0.5, 0.6, 50.0, 0.002, 1500.0)
    scale = 10 * 50.0 * 1500.0 / (1 - 2 * 0.002 * 50.0)
    assert necessary == pytest.approx(0.5 * scale) and worst == pytest.approx(0.6 * scale)


def test_worst_case_duty_from_the_design():
    base = load_scenario(SCENARIO)
    designs = [base.axes[a].design for a in base.fleet.axes]
    expected = max(d.t_max_used / (d.t_max_used + d.t_off) for d in designs)
    assert worst_case_duty(base) == pytest.approx(expected) and 0 < expected < 1
    assert worst_case_duty(load_scenario(SCENARIO, {"policy.kind": "continuous"})) == 1.0


def _drive(search: Search, feasible) -> list[float]:
    """Run ``search`` to the end against a feasibility oracle; the bitrates it asked for."""
    asked = []
    while not search.done:
        b = search.propose()
        asked.append(b)
        search.record(b, feasible(b))
    return asked


@pytest.mark.parametrize("threshold", [900.0, 123_456.0, 250_000.0, 3.1e6, 40e6])
def test_search_brackets_a_monotone_threshold(threshold):
    """Against ``b >= threshold``: the minimum passes, is within the tolerance above the threshold,
    and is found in a handful of steps whether the start is above or below it."""
    search = Search(10, "intermittent", 0.02)
    search.start(necessary=200_000.0, worst_case=240_000.0, reference_ok=True)
    assert search.hi == stable_bitrate(max(240_000.0, 1.25 * 200_000.0))
    asked = _drive(search, lambda b: b >= threshold)
    assert threshold <= search.min_bitrate <= threshold * 1.02 * (1 + 1e-6)
    assert search.lo_bps < threshold and search.min_bitrate / search.lo_bps <= 1.02 * (1 + 1e-6)
    assert len(asked) == len(set(asked)) <= 2 * MAX_STEPS + 10
    assert all(b == stable_bitrate(b) for b in asked)


def test_search_gives_up_and_reports_why():
    never = Search(10, "continuous", 0.02)
    never.start(1e5, 1e5, reference_ok=True)
    asked = _drive(never, lambda b: False)
    assert len(asked) == MAX_STEPS + 1 and math.isnan(never.min_bitrate) and "no bitrate up to" in never.note
    always = Search(10, "continuous", 0.02)
    always.start(1e5, 1e5, reference_ok=True)
    _drive(always, lambda b: True)
    assert always.min_bitrate < 1e5 / 1.25 / 2 ** (MAX_STEPS - 1) and "may be lower" in always.note
    unsafe = Search(10, "continuous", 0.02)
    unsafe.start(1e5, 1e5, reference_ok=False)
    assert unsafe.done and math.isnan(unsafe.min_bitrate) and "reference runs" in unsafe.note


def test_format_bitrate():
    assert format_bitrate(1.93e6) == "1.93 Mbit/s"
    assert format_bitrate(340_200.0) == "340 kbit/s"
    assert format_bitrate(850.0) == "850 bit/s"
    assert format_bitrate(float("nan")) == "-"


def test_the_folder_records_what_produced_it(sized):
    """scenario.toml is the scenario sized; metadata.json holds the sizing's flags and the command line."""
    assert load_scenario(sized / "scenario.toml").source == {**load_scenario(SCENARIO).source,
                                                             "name": load_scenario(SCENARIO).name}
    meta = json.loads((sized / "metadata.json").read_text())
    assert meta["size"] == {"drones": [6], "policies": ["intermittent", "continuous"], "seeds": 1,
                            "tolerance": TOLERANCE, "duration": 2.0}
    assert meta["command"][:3] == ["fleet-sim", "size", str(SCENARIO)]
