"""The Python API (``fleet_sim.load``, ``run``, ``Result``, ``compare``, ``sweep``, ``size``):
scenarios changed and designed again, results as DataFrames and Figures, the outputs of
the command line, the run store for Scenario objects, and the README's example."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from matplotlib.figure import Figure

import fleet_sim
from fleet_sim.cli import main
from fleet_sim.errors import InputError
from fleet_sim.metrics import summary
from fleet_sim.records import Record
from fleet_sim.runner import simulate
from fleet_sim.scenario import load_scenario, read_toml

ROOT = Path(__file__).resolve().parents[1]
FLEET = ROOT / "scenarios" / "fleet-10.toml"
SHARED = ROOT / "scenarios" / "fleet-30-shared.toml"
TIMED = ("wall_time_s", "axis_steps_per_s")  # the only summary figures that depend on the machine


def untimed(s: dict) -> dict:
    return {k: v for k, v in s.items() if k not in TIMED}


@pytest.fixture(scope="module")
def small():
    """Four drones of fleet-10 for one second."""
    return fleet_sim.load(FLEET, {"duration": 1.0, "fleet.drones": 4})


@pytest.fixture(scope="module")
def dense(small):
    """A run of ``small`` recording drones 0 and 2 at every step."""
    return fleet_sim.run(small, record={"drones": [0, 2], "every": 1})


# ----------------------------------------------------------------------------
# Scenarios
# ----------------------------------------------------------------------------
def test_the_package_exports_the_api():
    import fleet_sim.compare  # noqa: F401  the submodules of the same names do not hide the functions
    import fleet_sim.sweep  # noqa: F401

    for name in ("load", "run", "compare", "sweep", "size"):
        assert callable(getattr(fleet_sim, name)) and getattr(fleet_sim, name).__doc__
    assert fleet_sim.Result.save.__doc__ and fleet_sim.Record is Record
    assert set(fleet_sim.__all__) <= set(dir(fleet_sim))


def test_load_from_a_file_or_data_with_overrides(small):
    assert small.fleet.drones == 4 and small.duration == 1.0 and small.file == str(FLEET)
    data = read_toml(FLEET)
    from_data = fleet_sim.load(data, {"duration": 1.0, "fleet.drones": 4})
    assert from_data.source == small.source and from_data.file is None and from_data.name == small.name
    with pytest.raises(InputError) as err:
        fleet_sim.load(FLEET, {"fleet.drones": 0})
    assert err.value.file == str(FLEET) and err.value.key == "fleet.drones"


def test_replace_validates_and_designs_again(small):
    """Designs depend on the channel: a new sample rate gives new margins, the same as a
    fresh load with that value; the scenario replaced is unchanged."""
    before = small.axes["north"].design.t_off
    faster = small.replace(channel__sample_rate=100.0)
    assert faster.channel.sample_rate == 100.0 and faster.timing.Ts == pytest.approx(0.01)
    assert faster.axes["north"].design.t_off != before
    fresh = load_scenario(FLEET, {"duration": 1.0, "fleet.drones": 4, "channel.sample_rate": 100.0})
    assert faster.axes["north"].design.t_off == fresh.axes["north"].design.t_off
    assert faster.source == fresh.source
    assert small.axes["north"].design.t_off == before and small.channel.sample_rate == 50
    both = small.replace({"channel.bitrate": 1e6}, fleet__drones=3)
    assert both.channel.bitrate == 1e6 and both.fleet.drones == 3 and both.scheduler.kind == "stagger"
    with pytest.raises(InputError) as err:
        small.replace(channel__sample_rate=180.0)  # off the step grid of dt = 0.002 s
    assert err.value.key == "channel.sample_rate" and err.value.file == str(FLEET)
    with pytest.raises(InputError) as err:
        small.replace(fleet__home=[95.0, 0.0, 0.0])
    assert err.value.key == "fleet.home" and "latitude" in err.value.message


def test_home_is_a_scenario_key_that_round_trips(tmp_path, small):
    from fleet_sim.geo import DEFAULT_HOME
    from fleet_sim.provenance import resolved_data, write_toml

    assert small.fleet.home == DEFAULT_HOME
    there = small.replace(fleet__home=[47.397742, 8.545594, 488.0])
    assert there.fleet.home == (47.397742, 8.545594, 488.0)
    write_toml(tmp_path / "s.toml", resolved_data(there))
    assert fleet_sim.load(tmp_path / "s.toml").fleet.home == there.fleet.home
    for bad, fragment in (([0.0, 181.0, 0.0], "longitude"), ([0.0, 0.0], "3 finite numbers"),
                          ([0.0, 0.0, float("nan")], "finite"), ("home", "finite numbers")):
        with pytest.raises(InputError) as err:
            small.replace(fleet__home=bad)
        assert err.value.key == "fleet.home" and fragment in err.value.message


# ----------------------------------------------------------------------------
# Runs and results
# ----------------------------------------------------------------------------
def test_result_holds_the_runs_summary_and_tables(small, dense):
    reference = simulate(small)
    assert untimed(dense.summary) == summary(reference)
    assert dense.summary["wall_time_s"] > 0 and dense.summary["axis_steps_per_s"] > 0
    assert dense.intervals.equals(reference.intervals)
    assert len(dense.axes) == 4 * len(small.fleet.axes) and list(dense.drones["drone"]) == [0, 1, 2, 3]
    assert dense.drones["comm_time_s"].sum() == pytest.approx(dense.summary["comm_time_s"])
    assert dense.seed == small.seed and dense.raw.scenario is small
    assert fleet_sim.run(small, seed=small.seed + 1).seed == small.seed + 1
    assert "0 safety violations" in repr(dense)


def test_timeseries_of_the_recorded_drones(small, dense):
    """One row per step and recorded axis with the state, the inputs and the phase, equal
    to the engine's record; the phase agrees with the interval table."""
    table = dense.timeseries()
    assert list(table.columns) == ["t", "drone", "axis", "x0", "x1", "u", "d", "phase"]
    assert dense.recorded == [0, 2] and sorted(table["drone"].unique()) == [0, 2]
    steps = small.steps
    raw = dense.raw
    for (d, a), part in table.groupby(["drone", "axis"], observed=True):
        assert len(part) == steps + 1
        np.testing.assert_allclose(np.diff(part["t"]), small.dt)
        row = int(np.flatnonzero((raw.drone_of == d) & (np.asarray(raw.axis_names)[raw.slot_of] == a))[0])
        np.testing.assert_array_equal(part[["x0", "x1"]].to_numpy(), raw.trajectories[row])
        assert np.isnan(part["u"].iloc[0]) and np.isnan(part["d"].iloc[0])
        umax = small.axes[a].model.umax
        assert np.all(np.abs(part["u"].iloc[1:]) <= umax + 1e-12)
        # a step wholly inside an off-phase of the interval table: phase off and u = 0 (the policy)
        iv = dense.intervals
        off = iv[(iv.drone == d) & (iv.axis == a) & (iv.phase == "off")]
        end = part["t"].to_numpy()[1:]
        within = ((end[:, None] - small.dt >= off.start.to_numpy() - 1e-12)
                  & (end[:, None] <= off.end.to_numpy() + 1e-12)).any(axis=1)
        assert within.sum() > 50 and (~within).sum() > 50  # both phases are there
        assert (part["phase"].iloc[1:][within] == "off").all() and (part["u"].iloc[1:][within] == 0).all()
        assert (part["phase"].iloc[1:][~within] == "on").mean() > 0.95
    one = dense.timeseries(drones=2)
    assert set(one["drone"]) == {2} and len(one) == len(table) / 2
    with pytest.raises(ValueError, match=r"\[1\] were not recorded"):
        dense.timeseries(drones=[1])


@pytest.mark.parametrize("record, drones, every", [
    (None, [0, 1, 2], None),
    (2, [0, 1], None),
    ([3, 1], [1, 3], None),
    ({"drones": 1, "every": 5}, [0], 5),
    (Record(drones=(2,), every=10), [2], 10),
])
def test_record_chooses_drones_and_density(small, record, drones, every):
    result = fleet_sim.run(small, record=record)
    table = result.timeseries()
    assert result.recorded == drones
    per_axis = table.groupby(["drone", "axis"], observed=True).size()
    if every is not None:  # the state after every every-th step and after the last, and at t = 0
        kept = {k for k in range(small.steps) if k % every == 0} | {small.steps - 1}
        assert set(per_axis) == {len(kept) + 1}
        assert table["t"].iloc[1] == pytest.approx(small.dt)


@pytest.mark.parametrize("record, fragment", [
    ([0, 9], "0 .. 3"), ({"drones": [0], "every": 0}, "every must be"), ({"rows": 3}, "takes drones"),
    ("all", "must be a Record"), (-1, ">= 0"),
])
def test_bad_records_are_refused(small, record, fragment):
    with pytest.raises(ValueError, match=re.escape(fragment)):
        fleet_sim.run(small, record=record)


def test_plots_are_figures_and_draw_into_given_axes(dense):
    for name in ("trajectory", "timeline", "gauge", "channel", "timeseries"):
        fig = getattr(dense.plot, name)()
        assert isinstance(fig, Figure) and fig.axes, name
    fig = Figure()
    ax = fig.subplots(1, 2)
    assert dense.plot.trajectory(ax=ax[:1], axes=["north"]) is fig
    assert dense.plot.gauge(ax=ax[1]) is fig
    grid = Figure().subplots(4, 2, squeeze=False)
    assert dense.plot.timeseries(drones=2, axes=["north", "east"], ax=grid) is grid[0, 0].figure
    assert "drone 2, axis north" in grid[0, 0].get_title()
    assert dense.plot.timeseries(t_range=(0.2, 0.6)).axes[1].get_xlim() == pytest.approx((0.2, 0.6), abs=0.01)


def test_save_writes_what_the_command_line_writes(tmp_path, small):
    """Result.save and `fleet-sim run` leave the same files, the same summary (but for the
    wall time) and a scenario.toml that runs again to the same results."""
    path = tmp_path / "small.toml"
    path.write_text(FLEET.read_text().replace("duration = 60.0", "duration = 1.0").replace("drones = 10", "drones = 4"))
    assert main(["run", str(path), "--out", str(tmp_path / "cli"), "--quiet"]) == 0
    result = fleet_sim.run(fleet_sim.load(path))
    written = result.save(tmp_path / "api")
    cli = sorted(p.name for p in (tmp_path / "cli").iterdir())
    assert sorted(p.name for p in (tmp_path / "api").iterdir()) == cli
    assert {"timeseries.png", "trajectory.png", "report.md", "scenario.toml", "metadata.json"} <= set(cli)
    on_disk = json.loads((tmp_path / "api" / "summary.json").read_text())
    assert on_disk == json.loads(json.dumps(written))
    assert untimed(on_disk) == untimed(json.loads((tmp_path / "cli" / "summary.json").read_text()))
    assert "![timeseries](timeseries.png)" in (tmp_path / "api" / "report.md").read_text()
    meta = json.loads((tmp_path / "api" / "metadata.json").read_text())
    assert meta["command"] is None and meta["seed"] == result.seed
    again = fleet_sim.run(fleet_sim.load(tmp_path / "api" / "scenario.toml"))
    assert untimed(again.summary) == untimed(result.summary) | {"scenario": result.summary["scenario"]}
    with pytest.raises(InputError) as err:
        result.save(path)  # a file, not a folder
    assert err.value.key == "folder"


# ----------------------------------------------------------------------------
# Studies on Scenario objects
# ----------------------------------------------------------------------------
def _records(folder: Path) -> dict[str, str]:
    return {p.name: json.loads(p.read_text())["fingerprint"] for p in sorted((folder / "runs").glob("*.json"))}


def test_compare_takes_a_scenario_through_the_run_store(tmp_path):
    """A Scenario built with overrides and the file with those overrides written in give
    the same fingerprints and the same table; the store reuses the Scenario's runs."""
    changes = {"duration": 1.0, "fleet.drones": 3}
    path = tmp_path / "three.toml"
    path.write_text(FLEET.read_text().replace("duration = 60.0", "duration = 1.0").replace("drones = 10", "drones = 3"))
    policies = ["intermittent", "continuous"]
    from_object = fleet_sim.compare(fleet_sim.load(FLEET, changes), policies=policies, out=tmp_path / "object")
    from_file = fleet_sim.compare(path, policies=policies, out=tmp_path / "file")
    assert _records(tmp_path / "object") == _records(tmp_path / "file") and len(_records(tmp_path / "file")) == 2
    assert list(from_object["policy"]) == policies
    drop = ["wall_time_s"]
    pd.testing.assert_frame_equal(from_object.drop(columns=drop), from_file.drop(columns=drop))
    assert from_object.attrs["tally"].computed == 2
    again = fleet_sim.compare(fleet_sim.load(FLEET, changes), policies=policies, out=tmp_path / "object")
    assert again.attrs["tally"].reused == 2 and again.attrs["tally"].computed == 0
    assert {"compare.csv", "compare.png", "compare.md", "scenario.toml", "metadata.json"} <= \
        {p.name for p in (tmp_path / "object").iterdir()}
    bare = fleet_sim.compare(fleet_sim.load(FLEET, changes), policies=policies)  # no folder, no store
    pd.testing.assert_frame_equal(bare.drop(columns=drop), from_file.drop(columns=drop))


def test_sweep_takes_a_scenario_or_a_sweep_file(tmp_path):
    changes = {"duration": 0.5, "fleet.drones": 2}
    base = tmp_path / "two.toml"
    base.write_text(FLEET.read_text().replace("duration = 60.0", "duration = 0.5").replace("drones = 10", "drones = 2"))
    study = tmp_path / "study.toml"
    study.write_text('base = "two.toml"\nreplicates = 2\n[grid]\n"policy.kind" = ["intermittent", "continuous"]\n')
    grid = {"policy.kind": ["intermittent", "continuous"]}
    from_object = fleet_sim.sweep(fleet_sim.load(FLEET, changes), grid, replicates=2, out=tmp_path / "object",
                                  workers=1)
    from_file = fleet_sim.sweep(study, out=tmp_path / "file", workers=1)
    assert len(from_object) == 4 and list(from_object["policy.kind"]) == ["intermittent"] * 2 + ["continuous"] * 2
    assert _records(tmp_path / "object") == _records(tmp_path / "file")
    same = [c for c in from_file.columns if c not in TIMED]
    pd.testing.assert_frame_equal(from_object[same], from_file[same])
    bare = fleet_sim.sweep(fleet_sim.load(FLEET, changes), grid, replicates=2, workers=1)  # a temporary store
    pd.testing.assert_frame_equal(bare[same], from_file[same])
    with pytest.raises(InputError) as err:
        fleet_sim.sweep(fleet_sim.load(FLEET, changes), {"fleet.drones": [2, 0]}, workers=1)
    assert err.value.key == "grid.fleet.drones"


def test_size_takes_a_scenario(tmp_path):
    sc = fleet_sim.load(SHARED, {"fleet.drones": 2})
    table = fleet_sim.size(sc, [2], policies=["intermittent"], seeds=1, tolerance=0.5, duration=0.5,
                           out=tmp_path / "size", workers=1)
    assert list(table["drones"]) == [2] and list(table["policy"]) == ["intermittent"]
    assert bool(table["found"].iloc[0]) and table["min_bitrate"].iloc[0] > 0
    assert (tmp_path / "size" / "sizing.csv").exists() and (tmp_path / "size" / "report.md").exists()
    assert table.attrs["tally"].computed == len(list((tmp_path / "size" / "runs").glob("*.json")))


# ----------------------------------------------------------------------------
# The README's example
# ----------------------------------------------------------------------------
def readme_example() -> str:
    """The Python code block of the README's section "Python API"."""
    text = (ROOT / "README.md").read_text()
    section = text[text.index("## Python API"):]
    section = section[:section.index("\n## ", 3)]
    blocks = re.findall(r"```python\n(.*?)```", section, flags=re.S)
    assert len(blocks) == 1
    return blocks[0]


def test_the_readme_example_runs(tmp_path, monkeypatch, capsys):
    """The example as written, with a one-second run, in a folder of its own."""
    code = readme_example()
    assert '{"duration": 10.0}' in code
    shutil.copytree(ROOT / "scenarios", tmp_path / "scenarios")
    monkeypatch.chdir(tmp_path)
    exec(compile(code.replace('{"duration": 10.0}', '{"duration": 1.0}'), "README.md", "exec"), {})
    printed = capsys.readouterr().out
    assert "<Result 'fleet-30-shared'" in printed and "deadline_misses" in printed
    assert (tmp_path / "drone-7.png").stat().st_size > 10_000
    assert (tmp_path / "out" / "fleet-30-api" / "report.md").exists()
