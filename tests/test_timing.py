"""The sampling contract: the design, the engine and the command line share one clock."""

from __future__ import annotations

import copy
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fleet_sim.cli import main
from fleet_sim.engine import Engine
from fleet_sim.errors import InputError
from fleet_sim.scenario import parse_scenario, read_toml
from fleet_sim.timing import tick_steps

ROOT = Path(__file__).resolve().parents[1]
FLEET = read_toml(ROOT / "scenarios" / "fleet-10.toml")


def _scenario(dt: float, sample_rate: float, **channel):
    data = copy.deepcopy(FLEET)
    data.update(dt=dt, duration=1.0)
    data["fleet"]["drones"] = 1
    data["channel"] = {"sample_rate": sample_rate, **channel}
    return parse_scenario(data, file="timing.toml")


@settings(max_examples=25, deadline=None, derandomize=True)
@given(dt=st.sampled_from([1e-4, 2.5e-4, 5e-4, 1e-3, 2e-3, 1.0 / 3000]),
       steps=st.integers(1, 20),
       noise=st.floats(-1e-12, 1e-12),
       latency=st.sampled_from([None, 0.0, "half"]))
def test_design_period_is_the_engine_tick(dt, steps, noise, latency):
    """For any dt and any whole number of steps per sample (up to rounding), the period the
    design's margins are computed for is exactly the engine's tick, and the command delay
    the design counts is the engine's."""
    rate = 1.0 / (steps * dt) * (1.0 + noise)
    channel = {} if latency is None else {"latency": 0.5 * steps * dt if latency == "half" else latency}
    scenario = _scenario(dt, rate, **channel)
    engine = Engine(scenario)
    assert engine.period_steps == steps
    for spec in scenario.axes.values():
        sampling = spec.design.sampling
        assert sampling.period == engine.Ts == steps * dt
        assert sampling.latency == (0.5 * engine.Ts if engine.delay_ticks else 0.0)
    assert engine.delay_ticks == (1 if channel.get("latency", 0) > 0 else 0)


@pytest.mark.parametrize("rate, dt, fragment", [
    (180.0, 0.002, "1/sample_rate = 5.556 ms is not a whole number of dt = 2 ms steps; "
                   "nearest valid rates: 166.7 Hz (3 steps), 250 Hz (2 steps)"),
    (700.0, 0.001, "nearest valid rates: 500 Hz (2 steps), 1000 Hz (1 step)"),
])
def test_a_period_of_no_whole_steps_is_refused(rate, dt, fragment):
    with pytest.raises(InputError) as err:
        _scenario(dt, rate)
    assert err.value.key == "channel.sample_rate" and fragment in err.value.message


def test_nearest_rates_are_valid():
    """The rates the message proposes are accepted."""
    for k in (2, 3):
        assert tick_steps(1.0 / (k * 0.002), 0.002) == k


def test_cli_refuses_a_rate_off_the_step_grid(tmp_path, capsys):
    path = tmp_path / "off-grid.toml"
    path.write_text((ROOT / "scenarios" / "fleet-10.toml").read_text().replace("sample_rate = 50",
                                                                               "sample_rate = 180"))
    assert main(["design", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"{path}: channel.sample_rate: " in err[0] and "166.7 Hz" in err[0]
