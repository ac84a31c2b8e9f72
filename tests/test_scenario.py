"""Scenario files: validation messages, exit status 2, no traceback."""

from __future__ import annotations

import copy
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest

from fleet_sim.cli import main
from fleet_sim.errors import InputError
from fleet_sim.scenario import parse_scenario, read_toml
from policies.model import ModelError

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "scenarios" / "paper-example.toml"


def base() -> dict:
    return read_toml(PAPER)


def with_change(path: str, value, remove: bool = False) -> dict:
    data = copy.deepcopy(base())
    node = data
    parts = path.split(".")
    for p in parts[:-1]:
        node = node.setdefault(p, {})
    if remove:
        del node[parts[-1]]
    else:
        node[parts[-1]] = value
    return data


# (dotted key to change, new value, expected key in the error, fragment of the message)
BAD = [
    ("axes.paper.A", [[1.0, 0.0, 0.0], [0.0, 10.0, 0.0]], "axes.paper.A", "square matrix"),
    ("axes.paper.A", [[-1.0 * (i == j) * (i + 1) for j in range(5)] for i in range(5)], "axes.paper.A",
     "n = 2, 3 or 4 are supported"),
    ("axes.paper.A", [[1.0, 0.0, 0.0], [0.0, 10.0, 0.0], [0.0, 0.0, -1.0]], "axes.paper.B", "shape"),
    ("axes.paper.A", [[1.0, "a"], [0.0, 10.0]], "axes.paper.A", "got 'a'"),
    ("axes.paper.B", [1.0, 1.0, 1.0], "axes.paper.B", "shape"),
    ("axes.paper.dmax", 1.0, "axes.paper.dmax", "must be < umax"),
    ("axes.paper.dmax", 1.5, "axes.paper.dmax", "must be < umax"),
    ("axes.paper.dmax", -0.2, "axes.paper.dmax", "> 0"),
    ("axes.paper.umax", float("inf"), "axes.paper.umax", "finite"),
    ("axes.paper.A", [[0.0, 1.0], [0.0, 0.0]], "axes.paper.A", "A[1][1] = -k"),
    ("axes.paper.A", [[0.0, 1.0], [-1.0, 0.0]], "axes.paper.A", "complex eigenvalues"),
    ("axes.paper.A", [[2.0, 0.0], [0.0, 2.0]], "axes.paper.A", "not controllable"),
    ("axes.paper.B", [1.0, 0.0], "axes.paper.A", "not controllable"),
    ("axes.paper.alpha", -0.1, "axes.paper.alpha", "> 0"),
    ("axes.paper.limits", [0.1, 0.1], "axes.paper.limits", "only one safe region"),
    ("axes.paper.colour", "red", "axes.paper.colour", "unknown key"),
    ("axes.paper.arrival_samples", 0, "axes.paper.arrival_samples", ">= 1"),
    ("axes.paper.arrival_samples", 2.5, "axes.paper.arrival_samples", "whole number"),
    ("axes.paper.arrival_samples", True, "axes.paper.arrival_samples", "whole number"),
    ("axes.paper.arrival_samples", "3", "axes.paper.arrival_samples", "whole number"),
    ("axes.paper.arrival_samples", 1000, "axes.paper.arrival_samples", "lower arrival_samples"),
    ("duration", -1.0, "duration", "> 0"),
    ("dt", 0.0, "dt", "> 0"),
    ("dt", 10.0, "dt", "must not exceed duration"),
    ("seed", 1.5, "seed", "whole number"),
    ("fleet.drones", 0, "fleet.drones", ">= 1"),
    ("fleet.axes", ["nope"], "fleet.axes", "unknown axis model"),
    ("fleet.initial_state.paper", [1.0, 2.0, 3.0], "fleet.initial_state.paper", "shape"),
    ("fleet.initial_state.other", [0.0, 0.0], "fleet.initial_state.other", "not an axis"),
    ("wind.model", "tornado", "wind.model", "dryden"),
    ("wind.speed", 3.0, "wind.speed", "unknown key"),
    ("channel.sample_rate", -5, "channel.sample_rate", "> 0"),
    ("channel.sample_rate", 1e6, "channel.sample_rate", "shorter than dt"),
    ("channel.latency", -0.01, "channel.latency", ">= 0"),
    ("channel.latency", 0.01, "channel.latency", "must fit in one sample period"),
    ("channel.bitrate", -64000, "channel.bitrate", "> 0"),
    ("channel.packing", False, "channel.packing", "set channel.bitrate"),
    ("channel.loss", 1.0, "channel.loss", "must be < 1"),
    ("channel.loss", -0.1, "channel.loss", ">= 0"),
    ("policy.kind", "sometimes", "policy.kind", "intermittent"),
    ("policy.on_time", 1.0, "policy.on_time", "unknown key"),
    ("policy.kind", "periodic", "policy.on_time", "needs on_time"),
    ("scheduler.kind", "lottery", "scheduler.kind", "edf"),
    ("scheduler.kind", "edf", "scheduler", "set channel.bitrate"),
    ("energy.tx_power", -1.0, "energy.tx_power", ">= 0"),
    ("energy.rx_power", 0.5, "energy.rx_power", "only matters with channel.bitrate"),
    ("extra", 1, "extra", "unknown key"),
]


@pytest.mark.parametrize("path, value, key, fragment", BAD, ids=[f"{b[0]}={b[1]!r}" for b in BAD])
def test_bad_value_names_file_and_key(path, value, key, fragment):
    """Every malformed value is refused with its dotted key and a useful message."""
    with pytest.raises(InputError) as err:
        parse_scenario(with_change(path, value), file="bad.toml")
    assert err.value.key == key
    assert err.value.file == "bad.toml"
    assert fragment in err.value.message
    assert str(err.value).startswith(f"bad.toml: {key}: ")


@pytest.mark.parametrize("path", ["duration", "dt", "axes", "fleet", "axes.paper.A", "axes.paper.umax",
                                  "fleet.drones"])
def test_missing_required_key(path):
    """A required key that is missing is named."""
    with pytest.raises(InputError) as err:
        parse_scenario(with_change(path, None, remove=True), file="bad.toml")
    assert err.value.key == path
    assert "required" in err.value.message


def test_sampling_too_slow_points_at_the_sample_rate():
    """A sample rate too low for the margins is an error on channel.sample_rate."""
    with pytest.raises(InputError) as err:
        parse_scenario(with_change("channel.sample_rate", 20), file="bad.toml")
    assert err.value.key == "channel.sample_rate"
    assert "sample rate" in err.value.message


def test_cli_exit_status_2_one_line_no_traceback(tmp_path):
    """The command line turns bad input into exit status 2 and one line on stderr."""
    bad = tmp_path / "bad.toml"
    bad.write_text(PAPER.read_text().replace("dmax = 0.2", "dmax = 1.2"))
    proc = subprocess.run([sys.executable, "-m", "fleet_sim.cli", "design", str(bad)],
                          capture_output=True, text=True)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert str(bad) in lines[0] and "axes.paper.dmax" in lines[0]
    assert "Traceback" not in proc.stderr


def test_cli_refuses_a_bad_arrival_samples_with_status_2(tmp_path, capsys):
    """``[axes.X] arrival_samples`` on the command line: a positive whole number that the margins allow,
    else exit status 2 naming it."""
    bad = tmp_path / "bad.toml"
    for value in ("0", "1.5", "1000"):
        bad.write_text(PAPER.read_text().replace("dmax = 0.2\n", f"dmax = 0.2\narrival_samples = {value}\n"))
        assert main(["design", str(bad)]) == 2
        err = capsys.readouterr().err
        assert "axes.paper.arrival_samples" in err and len(err.strip().splitlines()) == 1


def test_arrival_samples_defaults_by_order_and_reaches_the_design():
    """1 for a 2-state axis; for 3 states the largest k whose off-time keeps ``OFF_TIME_KEPT[3]`` of the
    off-time with k = 1 (6 at 200 Hz, where each period of final plan costs a period of off-time; 17
    at 500 Hz), lowered where the margins shrink faster (switches deferred to the ticks: 3 at 500 Hz,
    1 at 200 Hz, where 2 periods leave no off-time); a given value is used."""
    from fleet_sim.scenario import OFF_TIME_KEPT, _design

    lag = {"A": [[0.0, 1.0, 0.0], [0.0, -0.3, 1.0], [0.0, 0.0, -20.0]], "B": [0.0, 0.0, 20.0], "umax": 5.0,
           "dmax": 1.7, "scales": [1.5, 2.0, 100.0], "component": "north"}
    data = copy.deepcopy(base())
    data["axes"]["lag"] = lag

    def chosen(rate, commands):
        data["channel"] = {"sample_rate": rate, "commands": commands}
        sc = parse_scenario(data)
        assert sc.axes["paper"].design.sampling.arrival_samples == 1
        design = sc.axes["lag"].design
        k, sampling = design.sampling.arrival_samples, design.sampling
        model = sc.axes["lag"].model
        one = _design(model, replace(sampling, arrival_samples=1)).t_off
        keep = OFF_TIME_KEPT[3] * one
        assert design.t_off >= keep  # k keeps the share, k + 1 does not or is refused
        try:
            above = _design(model, replace(sampling, arrival_samples=k + 1)).t_off
        except ModelError:  # the margins leave no off-time
            above = None
        assert above is None or above < keep
        return k, one, design.t_off, sampling.period

    k, one, t_off, Ts = chosen(200.0, "exact")
    assert k == 6 and t_off == pytest.approx(one - (k - 1) * Ts, rel=1e-6)
    assert chosen(500.0, "exact")[0] == 17
    k, one, t_off, Ts = chosen(500.0, "at-samples")
    assert k == 3 and t_off < one - 4 * (k - 1) * Ts
    assert chosen(200.0, "at-samples")[0] == 1
    data["axes"]["lag"]["arrival_samples"] = 2
    data["channel"]["commands"] = "exact"
    assert parse_scenario(data).axes["lag"].design.sampling.arrival_samples == 2


def test_cli_syntax_error_and_missing_file(tmp_path, capsys):
    """A TOML syntax error or a missing file is bad input too."""
    broken = tmp_path / "broken.toml"
    broken.write_text("duration = [1,\n")
    assert main(["design", str(broken)]) == 2
    assert "not valid TOML" in capsys.readouterr().err
    assert main(["run", str(tmp_path / "nope.toml")]) == 2
    assert "no such file" in capsys.readouterr().err


def test_overrides_are_validated_too():
    """Values set from the command line or a sweep go through the same checks."""
    from fleet_sim.scenario import load_scenario

    sc = load_scenario(PAPER, {"fleet.drones": 3, "seed": 5})
    assert sc.fleet.drones == 3 and sc.seed == 5
    assert sc.fleet.initial_state["paper"].shape == (3, 2)
    with pytest.raises(InputError) as err:
        load_scenario(PAPER, {"axes.paper.dmax": 2.0})
    assert err.value.key == "axes.paper.dmax"
