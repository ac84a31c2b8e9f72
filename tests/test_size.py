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
FAST = ["--drones", "6", "--seeds", "1", "--tolerance", str(TOLERANCE), "--duration", "2", "--holdout", "0",
        "--quiet"]
"""6 drones of the example fleet for 2 s, one seed, no held-out validation (tested on its own below): a
sizing of both policies in ~15 s on 2 cores."""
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
def test_intermittent_needs_less_on_average_than_continuous(sized):
    """Intermittent feedback's necessary average lies below continuous feedback's and its minimum
    above its own necessary bound. (Continuous feedback now sends one command per sample, not a
    frame per switch and arrival near the origin: on 6 drones with one lost frame of slack both
    minima are set by the ticks when every link is on, and intermittent's link switches cost it a
    little more; the old check, intermittent <= 0.8 x continuous, measured the inflated baseline.)"""
    table = pd.read_csv(sized / "sizing.csv").set_index("policy")
    inter, cont = table.loc["intermittent"], table.loc["continuous"]
    print(f"\n6 drones, 2 s: intermittent {format_bitrate(inter.min_bitrate)} (necessary "
          f"{format_bitrate(inter.necessary_bps)}, worst case {format_bitrate(inter.worst_case_bps)}, duty "
          f"{inter.duty:.3f}), continuous {format_bitrate(cont.min_bitrate)} (necessary "
          f"{format_bitrate(cont.necessary_bps)}); ratio {inter.ratio_to_continuous:.3f}")
    assert inter.found and cont.found
    assert inter.necessary_bps < cont.necessary_bps
    # bitrates run are rounded to 6 digits, and the first bisection is the necessary bound itself
    assert stable_bitrate(inter.necessary_bps) <= inter.min_bitrate <= 1.25 * cont.min_bitrate
    assert inter.command_frames_per_sample == cont.command_frames_per_sample == 1.0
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
    request = parse_request(SCENARIO, "6", policies="continuous", seeds=1, tolerance=TOLERANCE, duration=1.0,
                            holdout=0)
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
                            "tolerance": TOLERANCE, "duration": 2.0, "bitrates": [], "holdout": 0,
                            "target_misses_per_drone_hour": None}
    assert meta["command"][:3] == ["fleet-sim", "size", str(SCENARIO)]


# ----------------------------------------------------------------------------
# Held-out validation, the miss-rate target, the largest fleet (without simulation)
# ----------------------------------------------------------------------------
from fleet_sim.sizing import (MAX_ROUNDS, FleetSearch, Study, _lockstep, miss_rate,  # noqa: E402
                              verdict)


def _oracle(need):
    """``run(keys)`` of a fake fleet: a run passes when its bitrate is at least ``need(seed, drones)``
    (bit/s); a failing run has one deadline miss. 10 s runs."""
    def run(keys):
        return {k: {"drones": k.drones, "policy": k.policy, "bitrate": k.bitrate, "seed": k.seed,
                    "duration_s": 10.0, "safety_violations": 0,
                    "deadline_misses": int(k.bitrate < need(k.seed, k.drones))} for k in keys}
    return run


def _forward(need, seeds=(0, 1, 2), holdout=4, tolerance=0.02):
    search = Search(10, "intermittent", tolerance)
    search.start(necessary=1e5, worst_case=1.2e5, reference_ok=True)
    study = Study(search, list(seeds), holdout, first_holdout=len(seeds))
    history = _lockstep([study], _oracle(need))
    return study, history


def test_a_held_out_block_that_fails_joins_the_search_and_a_fresh_block_confirms():
    """Search seeds 0-2 need 100 kbit/s; held-out seed 4 needs 150 kbit/s: the first answer fails its
    block (seeds 3-6), the block joins the search seeds, the new answer covers 150 kbit/s and passes
    the next fresh block (7-10), which no search ran."""
    need = lambda seed, n: 150e3 if seed == 4 else 100e3  # noqa: E731
    study, history = _forward(need)
    s = study.search
    assert study.confirmed and study.rounds == 2 and study.seeds == [0, 1, 2, 3, 4, 5, 6]
    assert 150e3 <= s.min_bitrate <= 150e3 * 1.02 * (1 + 1e-6)
    assert sorted(r["seed"] for r in study.validation) == [7, 8, 9, 10]
    assert all(r["bitrate"] == s.min_bitrate for r in study.validation)
    holdout = [r for r in history if r["role"] == "holdout"]
    first = [r for r in holdout if r["seed"] in (3, 4, 5, 6)]
    assert len(first) == 4 and any(r["deadline_misses"] for r in first)
    searched = {r["seed"] for r in history if r["role"] == "search"}
    assert searched.isdisjoint({7, 8, 9, 10})  # the confirming block was never searched
    fig = study.holdout_figures()
    assert fig["holdout_seeds"] == "7-10" and fig["holdout_passed"] == 4 and fig["confirmed"]


def test_an_answer_the_held_out_seeds_never_pass_is_not_confirmed():
    """Every fresh seed needs more than all before it: after MAX_ROUNDS blocks the answer is
    reported as not confirmed, with the last block's misses."""
    study, _ = _forward(lambda seed, n: 100e3 * 1.5 ** seed)
    assert study.confirmed is False and study.rounds == MAX_ROUNDS
    fig = study.holdout_figures()
    assert fig["holdout_passed"] < 4 and fig["holdout_misses"] > 0 and not fig["confirmed"]


@pytest.mark.parametrize("failed, runs", [(0, 30), (0, 10), (1, 30), (3, 10)])
def test_the_failing_share_bound_is_the_exact_one_sided_bound(failed, runs):
    """Clopper-Pearson: at the bound, seeing ``failed`` or fewer of ``runs`` has probability
    1 - confidence; with none failed it is 1 - 0.05^(1/runs) (0.095 for the default 30)."""
    from scipy.stats import binom

    from fleet_sim.sizing import CONFIDENCE, DEFAULT_HOLDOUT, fail_share_bound

    bound = fail_share_bound(failed, runs)
    assert binom.cdf(failed, runs, bound) == pytest.approx(1 - CONFIDENCE, rel=1e-9)
    if failed == 0:
        assert bound == pytest.approx(1 - (1 - CONFIDENCE) ** (1 / runs), rel=1e-12)
    assert fail_share_bound(runs, runs) == 1.0 and math.isnan(fail_share_bound(0, 0))
    assert fail_share_bound(0, DEFAULT_HOLDOUT) < 0.1


def test_no_holdout_means_no_validation():
    study, history = _forward(lambda seed, n: 100e3, holdout=0)
    assert study.done and study.confirmed is None and not study.validation
    assert all(r["role"] == "search" for r in history)
    assert math.isnan(study.holdout_figures()["holdout_miss_rate"])


@pytest.mark.parametrize("largest", [0, 1, 2, 7, 40, 333])
def test_fleet_search_finds_the_largest_fleet_exactly(largest):
    """Against ``drones <= largest`` from several starts: the answer is exact, the next fleet failed,
    every proposal is a whole fleet of at least one drone, none twice; 0: even 1 drone fails."""
    for necessary in (3.0, 50.0, 400.0):
        s = FleetSearch(250e3, "intermittent")
        s.start(necessary=necessary, worst_case=0.8 * necessary, reference_ok=True)
        asked = []
        while not s.done:
            n = s.propose()
            asked.append(n)
            s.record(n, n <= largest)
        assert all(isinstance(n, int) and n >= 1 for n in asked) and len(asked) == len(set(asked))
        assert s.max_drones == largest and s.found == (largest > 0)
        if largest:
            assert s.hi_drones == largest + 1
        else:
            assert asked == [1] or 1 in asked
            assert "even 1 drone" in s.note


def test_fleet_study_validates_downwards():
    """Largest fleet: the search seeds carry 12 drones, held-out seed 5 only 9; the answer comes down
    to 9 and a fresh block confirms it."""
    need = lambda seed, n: n * (1e4 if seed != 5 else 12 / 9 * 1e4)  # noqa: E731
    s = FleetSearch(120_000.0, "intermittent")
    s.start(necessary=11.0, worst_case=9.0, reference_ok=True)
    study = Study(s, [0, 1, 2], 3, first_holdout=3)
    _lockstep([study], _oracle(need))
    assert s.max_drones == 9 and study.confirmed and study.rounds == 2
    assert sorted(r["seed"] for r in study.validation) == [6, 7, 8]


def _rows(misses, drones=10, duration=360.0):
    return [{"drones": drones, "duration_s": duration, "deadline_misses": m, "safety_violations": 0}
            for m in misses]


def test_miss_rate_interval_is_garwoods():
    """One drone-hour per run: the published 95 % Garwood limits for 0, 1 and 10 events."""
    rate, lo, hi = miss_rate(_rows([0]))
    assert rate == 0 and lo == 0 and hi == pytest.approx(3.689, abs=1e-3)
    rate, lo, hi = miss_rate(_rows([1]))
    assert rate == 1 and lo == pytest.approx(0.0253, abs=1e-4) and hi == pytest.approx(5.572, abs=1e-3)
    rate, lo, hi = miss_rate(_rows([5, 5]))  # as Poisson as can be: dispersion below 1, no widening
    assert rate == 5 and lo == pytest.approx(4.795 / 2, abs=1e-3) and hi == pytest.approx(18.39 / 2, abs=1e-2)
    _, lo_c, hi_c = miss_rate(_rows([10, 0]))  # clustered: the same count, a wider interval
    assert lo_c < lo and hi_c > hi


def test_verdict_with_and_without_a_target():
    rows = _rows([0, 2])  # 2 misses in 2 drone-hours
    assert not verdict(rows) and verdict(rows, target=1.0) and not verdict(rows, target=0.9)
    assert not verdict([{**rows[0], "safety_violations": 1}], target=100.0)


@pytest.mark.parametrize("args, key", [
    (["--drones", "5", "--bitrate", "250000"], "--bitrate"),
    ([], "--drones"),
    (["--bitrate", "fast"], "--bitrate"),
    (["--bitrate", "-5"], "--bitrate"),
    (["--drones", "5", "--holdout", "-1"], "--holdout"),
    (["--drones", "5", "--target-misses", "lots"], "--target-misses"),
    (["--drones", "5", "--target-misses", "-1/drone-hour"], "--target-misses"),
])
def test_bad_sizing_questions_name_the_flag(args, key, capsys, tmp_path):
    """--drones and --bitrate: exactly one; bad held-out counts and targets name their flag."""
    assert main(["size", str(SCENARIO), *args, "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and key in err[0]
    assert not (tmp_path / "x").exists()


def test_parse_request_reads_bitrates_and_targets():
    r = parse_request(SCENARIO, bitrates="1M,250k,300000", target="1/drone-hour", holdout=0)
    assert r.inverse and r.bitrates == (250e3, 300e3, 1e6) and r.target == 1.0 and r.holdout == 0
    with pytest.raises(InputError):
        parse_request(SCENARIO)


# ----------------------------------------------------------------------------
# Held-out validation and the largest fleet, on the example fleet
# ----------------------------------------------------------------------------
HELD = ["--drones", "6", "--policies", "intermittent", "--seeds", "1", "--holdout", "2", "--tolerance",
        str(TOLERANCE), "--duration", "2", "--quiet"]


@pytest.fixture(scope="module")
def validated(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("size") / "held"
    assert main(["size", str(SCENARIO), *HELD, "--workers", "2", "--out", str(out)]) == 0
    return out


def test_held_out_seeds_confirm_the_answer(validated):
    """The held-out block of the answer: seeds after the search seeds, all run at the answer and
    passing; the columns say so; the per-seed range holds the answer; every point's runs and passes
    agree with the runs."""
    row = pd.read_csv(validated / "sizing.csv").iloc[0]
    runs = pd.read_csv(validated / "sizing_runs.csv")
    base = load_scenario(SCENARIO).seed
    assert row.found and row.confirmed and row.holdout == 2
    first, last = map(int, row.holdout_seeds.split("-"))
    held = runs[(runs.role == "holdout") & runs.seed.between(first, last)]
    assert first >= base + 1 and last - first == 1
    assert len(held) == 2 and (held.bitrate == row.min_bitrate).all() and held["pass"].all()
    assert row.holdout_passed == 2 and row.holdout_misses == 0 and row.holdout_miss_rate == 0
    assert row.holdout_rate_lo == 0 < row.holdout_rate_hi
    assert row.holdout_fail_share_hi == pytest.approx(1 - 0.05 ** 0.5)  # none of 2 failed
    assert row.holdout_drone_hours == pytest.approx(2 * 6 * 2.0 / 3600)
    ran = runs[runs.role != "reference"].bitrate
    assert ran.min() <= row.seed_band_lo <= row.seed_band_hi <= ran.max()
    for _, point in runs.groupby(["drones", "policy", "bitrate"]):
        assert (point.runs_at_point == len(point)).all() and (point.passed_at_point == point["pass"].sum()).all()
    assert "held-out runs passed" in (validated / "report.md").read_text()


def test_held_out_sizing_is_the_same_on_one_worker_and_reruns_from_the_store(validated, tmp_path, monkeypatch):
    out = tmp_path / "one"
    assert main(["size", str(SCENARIO), *HELD, "--workers", "1", "--out", str(out)]) == 0
    for name in ("sizing.csv", "sizing_runs.csv"):
        assert (out / name).read_text() == (validated / name).read_text()

    def no_pool(self, runs):
        raise AssertionError("a finished run was computed again")

    monkeypatch.setattr(RunStore, "_local", no_pool)
    assert main(["size", str(SCENARIO), *HELD, "--workers", "2", "--out", str(out)]) == 0
    assert (out / "sizing.csv").read_text() == (validated / "sizing.csv").read_text()


@pytest.fixture(scope="module")
def fleets(tmp_path_factory) -> Path:
    """The largest fleets at two bitrates, intermittent feedback, 2 s runs, one search seed, one held out."""
    out = tmp_path_factory.mktemp("size") / "fleets"
    assert main(["size", str(SCENARIO), "--bitrate", "300k,2000", "--policies", "intermittent", "--seeds", "1",
                 "--holdout", "1", "--duration", "2", "--quiet", "--workers", "2", "--out", str(out)]) == 0
    return out


def test_largest_fleet_passes_and_one_more_drone_failed(fleets):
    table = pd.read_csv(fleets / "sizing.csv").set_index("bitrate")
    runs = pd.read_csv(fleets / "sizing_runs.csv")
    row = table.loc[300e3]
    assert row.found and row.max_drones >= 1 and row.confirmed
    mine = runs[runs.bitrate == 300e3]  # a held-out run that failed joined the search with its seed
    assert mine[mine.drones == row.max_drones]["pass"].all()
    assert row.hi_drones == row.max_drones + 1 and not mine[mine.drones == row.hi_drones]["pass"].all()
    assert row.worst_case_drones <= row.necessary_drones and row.reference_drones == load_scenario(SCENARIO).fleet.drones
    assert (fleets / "sizing.png").stat().st_size > 10_000
    assert "300 kbit/s carries" in (fleets / "report.md").read_text()


def test_a_bitrate_that_carries_not_even_one_drone(fleets):
    """At 2 kbit/s one drone's heartbeats and samples do not fit: no fleet, and the note says so."""
    row = pd.read_csv(fleets / "sizing.csv").set_index("bitrate").loc[2000.0]
    assert not row.found and row.max_drones == 0 and "even 1 drone" in row.note
    runs = pd.read_csv(fleets / "sizing_runs.csv")
    assert set(runs[runs.bitrate == 2000.0].drones) == {1}


def test_sizing_runs_keep_the_scenario_loss_model(tmp_path):
    """The runs of a sizing simulate the scenario's [channel.loss] as it is: only the fleet, the
    bitrate, the seed, the policy and the duration are overridden."""
    from fleet_sim.sizing import RunKey, _Runs

    text = SCENARIO.read_text() + "\n[channel.loss]\np = 0.02\nr = [0.3, 0.5]\n"
    path = tmp_path / "lossy.toml"
    path.write_text(text)
    request = parse_request(path, "4", holdout=0)
    runs = _Runs(request, load_scenario(path), store=None)
    source, _, overrides = runs.job(RunKey(4, "continuous", 5e5, 3)).args
    ch = source.load(overrides).channel
    assert ch.bursty == load_scenario(path).channel.bursty and ch.bitrate == 5e5


def test_a_lossy_fleet_sizes_for_a_miss_rate_target(tmp_path):
    """Bursty loss longer than the slack makes deadline misses at any bitrate: without a target no
    bitrate passes (the reference runs fail), with a generous target one is found."""
    text = SCENARIO.read_text() + "\n[channel.loss]\np = 0.05\nr = 0.3\n"
    path = tmp_path / "lossy.toml"
    path.write_text(text)
    common = dict(policies="intermittent", seeds=1, tolerance=0.2, duration=1.0, holdout=0)
    strict, _ = run_size(parse_request(path, "4", **common), tmp_path / "strict", workers=1, progress=False)
    assert not strict.found.iloc[0] and "reference runs" in strict.note.iloc[0]
    loose, runs = run_size(parse_request(path, "4", target="1e6/drone-hour", **common), tmp_path / "loose",
                           workers=1, progress=False)
    assert loose.found.iloc[0] and (runs.deadline_misses > 0).any()
