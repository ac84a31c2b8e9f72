"""Wind beyond dmax: applied in full or clipped, counted per axis, reported plainly, and
stated ahead of a run by ``fleet-sim design``."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from fleet_sim import wind as wind_module
from fleet_sim.cli import main
from fleet_sim.engine import Engine
from fleet_sim.metrics import axes_frame, summary
from fleet_sim.report import run_report
from fleet_sim.runner import terminal_summary
from fleet_sim.scenario import parse_scenario
from fleet_sim.wind import axis_disturbance, wind_config

AXES = {
    "north": {"A": [[0.0, 1.0], [0.0, -0.4]], "B": [0.0, 1.0], "umax": 4.0, "dmax": 1.0,
              "scales": [1.0, 1.5], "component": "north"},
    "east": {"A": [[0.0, 1.0], [0.0, -0.4]], "B": [0.0, 1.0], "umax": 4.0, "dmax": 0.6,
             "scales": [1.0, 1.5], "component": "east"},
    "down": {"A": [[0.0, 1.0], [0.0, -0.5]], "B": [0.0, 1.0], "umax": 4.0, "dmax": 0.5,
             "scales": [0.5, 1.0], "component": "down"},
}


def scenario(wind: dict, drones: int = 3, duration: float = 2.0, seed: int = 4):
    return parse_scenario({
        "name": "beyond-dmax", "duration": duration, "dt": 2e-3, "seed": seed,
        "axes": copy.deepcopy(AXES),
        "fleet": {"drones": drones, "axes": list(AXES), "initial_state": {a: "random" for a in AXES}},
        "wind": wind, "channel": {"sample_rate": 100.0}, "policy": {"kind": "intermittent"},
    }, file="beyond-dmax.toml")


STRONG = {"model": "constant", "velocity": [12.0, 0.0, 0.0]}  # north: d = 0.4 x 12 = 4.8 m/s^2, dmax = 1


@pytest.fixture(scope="module")
def strong_runs():
    """A strong mean wind far beyond the north axis's dmax (and its umax), applied and clipped."""
    return {mode: Engine(scenario({**STRONG, "beyond_dmax": mode})).run() for mode in ("apply", "clip")}


def test_strong_mean_wind_gives_violations_when_applied_none_when_clipped(strong_runs):
    """Applied, the wind beyond dmax breaks the guarantee and the violations are counted;
    clipped to dmax, the theory holds and there are none. Both count the steps beyond dmax."""
    applied, clipped = (summary(strong_runs[m]) for m in ("apply", "clip"))
    assert applied["beyond_dmax"] == "apply" and clipped["beyond_dmax"] == "clip"
    assert applied["safety_violations"] > 0 and applied["axes"]["north"]["violations"] > 0
    assert applied["axes"]["east"]["violations"] == applied["axes"]["down"]["violations"] == 0
    assert clipped["safety_violations"] == 0 and clipped["max_gauge"] <= 1.0
    for s in (applied, clipped):
        assert s["axes"]["north"]["beyond_dmax_share"] == pytest.approx(1.0)
        assert s["axes"]["east"]["beyond_dmax_share"] == s["axes"]["down"]["beyond_dmax_share"] == 0.0
        assert s["beyond_dmax_share"] == pytest.approx(1 / 3)  # one axis of three, every step


def test_the_report_and_terminal_say_when_the_assumption_failed(strong_runs, tmp_path):
    applied, clipped = (summary(strong_runs[m]) for m in ("apply", "clip"))
    v = applied["axes"]["north"]["violations"]
    for text in (run_report(strong_runs["apply"], applied), terminal_summary(applied, tmp_path)):
        assert "wind exceeded dmax on 100.0 % of the steps of axis north" in text
        assert "the guarantee does not cover those steps" in text
        assert f"{v} safety violation{'s' if v != 1 else ''} followed" in text
        assert "axis east" not in text.replace("east 0 %", "")  # within dmax: no sentence for it
    assert "**The theory's assumption |d| <= dmax failed**" in run_report(strong_runs["apply"], applied)
    for text in (run_report(strong_runs["clip"], clipped), terminal_summary(clipped, tmp_path)):
        assert "clipped to dmax there (beyond_dmax = clip)" in text
        assert "the run checks the theory, not this wind" in text
        assert "guarantee does not cover" not in text


def test_wind_within_dmax_is_said_to_be_within():
    s = summary(Engine(scenario({"model": "constant", "velocity": [1.0, 0.5, 0.2]}, duration=0.5)).run())
    assert s["beyond_dmax_steps"] == 0 and s["beyond_dmax_share"] == 0.0
    assert "stayed within dmax on every step" in terminal_summary(s, Path("out"))


def test_no_wind_and_worst_case_are_never_beyond():
    for wind in ({"model": "none"}, {"model": "worst-case"}):
        s = summary(Engine(scenario(wind, duration=0.5)).run())
        assert s["beyond_dmax"] is None and s["beyond_dmax_steps"] == 0
        assert "wind beyond dmax" not in terminal_summary(s, Path("out"))


@pytest.mark.parametrize("mode", ["apply", "clip"])
def test_share_beyond_dmax_equals_a_direct_count_of_the_wind(mode, monkeypatch):
    """The per-axis counts are the steps where |drag * wind| > dmax in the wind the run
    was given (recorded as the engine drew it), per drone and axis, in both modes."""
    drawn = []
    original = wind_module.DrydenWind.sample_block

    def recording(self, t, steps):
        block = original(self, t, steps)
        drawn.append(block.copy())
        return block

    monkeypatch.setattr(wind_module.DrydenWind, "sample_block", recording)
    sc = scenario({"model": "dryden", "mean": [1.0, 0.5, 0.0], "beyond_dmax": mode}, drones=4, duration=3.0)
    result = Engine(sc).run()
    w = np.concatenate(drawn)  # (steps, drones, 3), m/s
    assert w.shape == (sc.steps, sc.fleet.drones, 3)
    s = summary(result)
    table = axes_frame(result)
    for slot, name in enumerate(result.axis_names):
        spec = sc.axes[name]
        c = ("north", "east", "down").index(spec.component)
        beyond = np.abs(spec.drag * w[:, :, c]) > spec.model.dmax  # (steps, drones)
        rows = result.slot_of == slot
        np.testing.assert_array_equal(result.per_axis["beyond_dmax_steps"][rows], beyond.sum(axis=0))
        assert s["axes"][name]["beyond_dmax_steps"] == int(beyond.sum())
        assert s["axes"][name]["beyond_dmax_share"] == pytest.approx(beyond.mean(), rel=1e-12)
        np.testing.assert_allclose(table[table.axis == name]["beyond_dmax_share"], beyond.mean(axis=0))
    total = sum(s["axes"][n]["beyond_dmax_steps"] for n in result.axis_names)
    assert total > 0  # the test means something
    assert s["beyond_dmax_share"] == pytest.approx(total / (sc.steps * len(result.drone_of)), rel=1e-12)


def test_design_states_the_share_that_a_run_measures():
    """The design's probability for a fast-changing bounded random wind matches the share a run measures."""
    wind = {"model": "uniform", "bound": [2.0, 2.5, 1.5], "mean": [1.0, 0.0, 0.0], "hold": 0.01}
    sc = scenario(wind, drones=20, duration=4.0)
    config = wind_config(sc.wind, dt=sc.dt)
    s = summary(Engine(sc).run())
    n = sc.fleet.drones * sc.duration / wind["hold"]  # independent draws per axis
    for name, spec in sc.axes.items():
        p, cover = axis_disturbance(config, spec.component, spec.drag, spec.model.dmax)
        assert 0.05 < p < 0.95
        assert abs(s["axes"][name]["beyond_dmax_share"] - p) <= 4 * np.sqrt(p * (1 - p) / n)
        assert cover > spec.model.dmax


def write(tmp_path, wind: dict, name="scenario.toml") -> Path:
    lines = ['duration = 0.2', 'dt = 0.002', 'seed = 1', '[axes.north]', 'A = [[0.0, 1.0], [0.0, -0.4]]',
             'B = [0.0, 1.0]', 'umax = 4.0', 'dmax = 1.0', 'scales = [1.0, 1.5]', 'component = "north"',
             '[axes.yaw]', 'A = [[0.0, 1.0], [0.0, -1.0]]', 'B = [0.0, 1.0]', 'umax = 2.0', 'dmax = 0.5',
             'alpha = 0.5', '[fleet]', 'drones = 2', '[wind]']
    lines += [f"{k} = {json.dumps(v)}" for k, v in wind.items()]
    path = tmp_path / name
    path.write_text("\n".join(lines) + "\n")
    return path


def test_design_reports_the_probability_and_the_covering_dmax(tmp_path, capsys):
    """`fleet-sim design` gives, per axis, the wind's probability beyond dmax and the dmax
    that covers the wind, from the wind module's statistics (table and --json)."""
    wind = {"model": "dryden", "mean": [1.0, 0.5, 0.0], "beyond_dmax": "clip"}
    path = write(tmp_path, wind)
    assert main(["design", str(path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    config = wind_config(wind, dt=0.002)
    assert out["wind"] == {"model": "dryden", "beyond_dmax": "clip", "covering_level": wind_module.COVER_LEVEL}
    north = out["axes"]["north"]
    p = config.share_beyond(0, 0.4, 1.0)
    assert 0 < p < 1 and north["p_beyond_dmax"] == pytest.approx(p, rel=1e-12)
    assert north["dmax_covering_wind"] == pytest.approx(wind_module.covering_dmax(config, 0, 0.4), rel=1e-12)
    assert out["axes"]["yaw"]["p_beyond_dmax"] == 0.0  # component none: no wind on it
    assert main(["design", str(path)]) == 0
    table = capsys.readouterr().out
    header = table.splitlines()[0].split()
    assert "P(|d|>dmax)" in header and "99.5%" in header
    row = next(line.split() for line in table.splitlines() if line.startswith("north"))
    assert header[-3:] == ["P(|d|>dmax)", "dmax", "99.5%"]  # the last two columns
    assert float(row[-2]) == pytest.approx(p, rel=1e-2)
    assert float(row[-1]) == pytest.approx(north["dmax_covering_wind"], rel=1e-3)
    assert "beyond_dmax = clip" in table
    worst = write(tmp_path, {"model": "worst-case"}, "worst.toml")
    assert main(["design", str(worst), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["axes"]["north"]["p_beyond_dmax"] is None


@pytest.mark.parametrize("wind, words", [
    ({"model": "none", "beyond_dmax": "clip"}, ["no effect", "'none'"]),
    ({"model": "worst-case", "beyond_dmax": "apply"}, ["no effect", "'worst-case'"]),
    ({"model": "dryden", "beyond_dmax": "saturate"}, ["apply", "clip"]),
    ({"model": "constant", "beyond_dmax": 1}, ["apply", "clip"]),
])
@pytest.mark.parametrize("command", ["design", "run"])
def test_bad_beyond_dmax_exits_2_naming_file_and_key(wind, words, command, tmp_path, capsys):
    path = write(tmp_path, wind)
    args = [command, str(path)] + (["--out", str(tmp_path / "out"), "--quiet"] if command == "run" else [])
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert str(path) in err[0] and "wind.beyond_dmax" in err[0]
    for word in words:
        assert word in err[0]
    assert not (tmp_path / "out").exists()


def test_axes_csv_has_the_share_per_drone_and_axis(strong_runs):
    table = axes_frame(strong_runs["apply"])
    assert isinstance(table, pd.DataFrame)
    assert (table[table.axis == "north"]["beyond_dmax_share"] == 1.0).all()
    assert (table[table.axis != "north"]["beyond_dmax_share"] == 0.0).all()
