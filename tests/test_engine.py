"""The simulation engine against the paper and its guarantees."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from conftest import examples

from fleet_sim.engine import Engine
from fleet_sim.metrics import intervals_frame, summary
from fleet_sim.runner import simulate, write_outputs
from fleet_sim.scenario import load_scenario, parse_scenario, read_toml

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = sorted(p for p in (ROOT / "scenarios").glob("*.toml") if "base" not in read_toml(p))  # not sweeps

QUAD_AXES = {
    "north": {"A": [[0.0, 1.0], [0.0, -0.4]], "B": [0.0, 1.0], "umax": 4.0, "dmax": 1.5,
              "scales": [1.0, 1.5], "component": "north"},
    "east": {"A": [[0.0, 1.0], [0.0, -0.4]], "B": [0.0, 1.0], "umax": 4.0, "dmax": 1.5,
             "scales": [1.0, 1.5], "component": "east"},
    "down": {"A": [[0.0, 1.0], [0.0, -0.5]], "B": [0.0, 1.0], "umax": 4.0, "dmax": 1.0,
             "scales": [0.5, 1.0], "component": "down"},
}


def fleet(drones=20, duration=5.0, dt=1e-3, rate=500.0, wind=None, policy=None, init="random", seed=3):
    return parse_scenario({
        "name": "test-fleet", "duration": duration, "dt": dt, "seed": seed,
        "axes": copy.deepcopy(QUAD_AXES),
        "fleet": {"drones": drones, "axes": ["north", "east", "down"],
                  "initial_state": {a: init for a in QUAD_AXES}},
        "wind": wind or {"model": "worst-case"},
        "channel": {"sample_rate": rate},
        "policy": policy or {"kind": "intermittent", "wake_together": False},
    }, file="test-fleet")


def phases(result, axis=None):
    iv = intervals_frame(result)
    iv = iv[iv["end"] < result.totals["duration"] - 1e-12]
    if axis is not None:
        iv = iv[iv.axis == axis]
    return iv.assign(length=iv.end - iv.start)


def test_paper_example_intervals():
    """Section VI: on/off intervals 0.4003, 0.0749, 0.1114, 0.0749 s within 1 %."""
    sc = load_scenario(ROOT / "scenarios" / "paper-example.toml")
    result = Engine(sc).run()
    iv = intervals_frame(result)
    lengths = (iv.end - iv.start).to_numpy()[:4]
    assert list(iv.phase[:4]) == ["on", "off", "on", "off"]
    np.testing.assert_allclose(lengths, [0.4003, 0.0749, 0.1114, 0.0749], rtol=0.01)
    assert summary(result)["safety_violations"] == 0
    assert result.per_axis["max_gauge"].max() <= 1.0


def test_worst_case_fleet_many_cycles():
    """Worst-case disturbance: no violation, off-phases >= 95 % of t_off*, on-phases ~ t_max (at
    most t_max_used and the wait for the first command)."""
    sc = fleet()
    result = Engine(sc).run()
    s = summary(result)
    assert s["safety_violations"] == 0
    for name, spec in sc.axes.items():
        p = phases(result, name)
        off = p[p.phase == "off"].length
        on = p[(p.phase == "on") & (p.start > 0)].length  # after the first cycle
        assert len(off) >= 3 * sc.fleet.drones  # many cycles
        assert off.min() >= 0.95 * spec.design.t_off_ideal
        # From the origin the worst off-phase ends on ∂R(t_reach) (t_reach <= t_max_used)
        # when the first command acts one sample period Ts after the link switched on; the
        # wait for the first sample tick is 0..Ts, and acting earlier finds t* smaller by
        # up to Ts times its growth along the off-phase (t_reach / t_contact). The final
        # plan is the nominal one: it arrives up to a period sooner than the min-max plan
        # would, and the adversary along it leaves the state at the edge of the arrival
        # set, from where the off-phase may reach farther than t_reach, never beyond
        # S*_used: on-phases last at most t_max_used plus the wait for the first command.
        d = spec.design
        Ts = 1.0 / sc.channel.sample_rate
        slope = d.t_reach / d.t_contact
        assert on.min() >= d.t_reach - (1.25 * slope + 1) * Ts
        assert on.max() <= d.t_max_used + d.sampling.reaction + 1e-9
        assert d.t_reach >= 0.97 * d.t_max


@pytest.mark.parametrize("wind", [
    {"model": "dryden", "intensity": "moderate", "mean": [2.0, 1.0, 0.0]},
    {"model": "gust", "amplitude": [3.5, -3.0, 1.5], "length": 10.0, "speed": 5.0, "period": 6.0,
     "stagger": 0.05},
    {"model": "uniform", "bound": 4.0, "hold": 0.05},
])
def test_no_violation_in_wind_from_random_states_in_S_star(wind):
    """Dryden, gust and bounded random wind: zero violations from random states in S*."""
    sc = fleet(drones=15, duration=4.0, dt=2e-3, rate=100.0, wind=wind, policy={"kind": "intermittent"})
    result = Engine(sc).run()
    s = summary(result)
    assert s["axes_never_in_S_star"] == 0
    assert s["safety_violations"] == 0
    assert s["max_gauge"] <= 1.0
    assert s["comm_time_s"] < sc.duration * sc.fleet.drones  # the link was off some of the time


def test_same_seed_same_summary(tmp_path):
    """Same scenario and seed: identical summary.json; another seed differs."""
    sc = fleet(drones=5, duration=1.0, dt=2e-3, rate=100.0,
               wind={"model": "dryden", "intensity": "light"}, policy={"kind": "intermittent"})
    texts = []
    for i, seed in enumerate([11, 11, 12]):
        out = tmp_path / f"run{i}"
        write_outputs(simulate(sc, seed=seed), out)
        texts.append((out / "summary.json").read_text())
    assert texts[0] == texts[1]
    assert texts[0] != texts[2]


def test_continuous_uses_more_link_time_than_intermittent():
    """The same min-max feedback with the link always on costs more airtime."""
    kw = dict(drones=5, duration=3.0, dt=2e-3, rate=100.0, wind={"model": "dryden", "intensity": "light"})
    inter = summary(Engine(fleet(**kw, policy={"kind": "intermittent"})).run())
    cont = summary(Engine(fleet(**kw, policy={"kind": "continuous"})).run())
    assert cont["safety_violations"] == 0 and inter["safety_violations"] == 0
    assert cont["link_duty"] == pytest.approx(1.0)
    assert inter["comm_time_s"] < 0.8 * cont["comm_time_s"]
    assert inter["messages"] < cont["messages"]


def test_periodic_and_event_triggered_run():
    """The baselines switch the link as they say."""
    kw = dict(drones=4, duration=2.0, dt=2e-3, rate=100.0, wind={"model": "dryden", "intensity": "light"})
    per = Engine(fleet(**kw, policy={"kind": "periodic", "on_time": 0.2, "off_time": 0.3})).run()
    duty = summary(per)["link_duty"]
    assert 0.3 < duty < 0.5  # 0.2 s on of every 0.5 s, windows on sample ticks
    ev = Engine(fleet(**kw, policy={"kind": "event-triggered", "threshold": 0.3})).run()
    p = phases(ev)
    assert (p.phase == "off").sum() > 0 and summary(ev)["link_duty"] < 1.0


def test_wake_together_shares_on_phases():
    """Waking all axes of a drone together cuts its link-on time."""
    kw = dict(drones=6, duration=3.0, dt=2e-3, rate=100.0, wind={"model": "dryden", "intensity": "light"})
    apart = summary(Engine(fleet(**kw, policy={"kind": "intermittent", "wake_together": False})).run())
    together = summary(Engine(fleet(**kw, policy={"kind": "intermittent", "wake_together": True})).run())
    assert together["safety_violations"] == 0
    assert together["comm_time_s"] < apart["comm_time_s"]


def test_wind_beyond_dmax_is_counted_and_reported():
    """The steps where the wind's |d| exceeds dmax are counted per axis, and the summary says how often."""
    sc = fleet(drones=3, duration=1.0, dt=2e-3, rate=100.0,
               wind={"model": "constant", "velocity": [10.0, 0.0, 0.0]}, policy={"kind": "intermittent"})
    s = summary(Engine(sc).run())
    assert s["axes"]["north"]["beyond_dmax_share"] == pytest.approx(1.0)
    assert s["axes"]["east"]["beyond_dmax_share"] == 0.0


def test_frame_counts_add_up():
    """Each sample is one telemetry and one command frame; bytes follow the frames."""
    sc = fleet(drones=3, duration=2.0, dt=2e-3, rate=100.0, wind={"model": "none"},
               policy={"kind": "continuous"}, init="origin")
    r = Engine(sc).run()
    samples = int(r.per_drone["samples"].sum())
    assert r.frames["LOCAL_POSITION_NED"] == samples == 3 * 200
    assert r.frames["HEARTBEAT"] == 2 * 4  # 1 Hz, 3 drones + ground station, t = 0 and 1 s
    assert r.frame_bytes["LOCAL_POSITION_NED"] == 13 * samples  # all-zero state: 13-byte frames
    s = summary(r)
    assert s["messages"] == sum(r.frames.values()) and s["bytes"] == sum(r.frame_bytes.values())


@pytest.mark.parametrize("path", SCENARIOS, ids=[p.stem for p in SCENARIOS])
def test_every_example_scenario_runs(path, tmp_path):
    """Each shipped scenario runs (shortened) and writes its outputs."""
    raw = read_toml(path)
    sc = load_scenario(path, {"duration": min(raw["duration"], 0.3 if raw["fleet"]["drones"] > 100 else 1.0)})
    s = write_outputs(simulate(sc), tmp_path)
    for f in ("summary.json", "intervals.csv", "axes.csv", "drones.csv", "trajectory.png", "timeline.png",
              "gauge.png", "report.md"):
        assert (tmp_path / f).stat().st_size > 0
    assert json.loads((tmp_path / "summary.json").read_text())["safety_violations"] == s["safety_violations"] == 0


def test_latency_is_covered_by_the_margins():
    """With a one-way latency the ground station plans from a predicted state; still no violation."""
    sc = parse_scenario({
        "name": "latency", "duration": 4.0, "dt": 2e-3, "seed": 5,
        "axes": copy.deepcopy(QUAD_AXES),
        "fleet": {"drones": 8, "axes": ["north", "east", "down"],
                  "initial_state": {a: "random" for a in QUAD_AXES}},
        "wind": {"model": "dryden", "intensity": "moderate", "mean": [2.0, 0.0, 0.0]},
        "channel": {"sample_rate": 100.0, "latency": 0.004},
        "policy": {"kind": "intermittent"},
    }, file="latency")
    spec = sc.axes["north"].design
    # a command acts one sample period after its sample: the margins count half a period each way
    assert spec.sampling.latency == pytest.approx(0.005)
    assert spec.t_off < fleet(rate=100.0).axes["north"].design.t_off
    s = summary(Engine(sc).run())
    assert s["safety_violations"] == 0 and s["axes_never_in_S_star"] == 0
    assert s["comm_time_s"] < sc.duration * sc.fleet.drones


@settings(max_examples=examples(60), deadline=None)
@given(st.floats(-2.0, 2.0), st.floats(-0.9, 0.9), st.sampled_from([-1.0, 0.0, 1.0]),
       st.floats(-0.05, 0.05), st.floats(-0.05, 0.05), st.floats(-1.5, 1.5))
def test_ground_station_prediction_is_exact(p0, v0, sign, ts, te, d):
    """The compiled prediction of the state one period ahead along a plan (switch and
    end anywhere, also before the start or after the end) equals exact integration."""
    from conftest import propagate_piecewise
    from fleet_sim.dynamics import psi
    from fleet_sim.kernels import predict
    from policies.model import AxisModel

    model = AxisModel.build([[0.0, 1.0], [0.0, -0.4]], [0.0, 1.0], 4.0, 1.5, scales=[1.0, 1.5])
    t0, t1 = 1.0, 1.02
    x0 = np.array([p0, v0])
    t_sw, t_end = t0 + 0.01 + ts, t0 + 0.01 + te
    lam = model.lam[None, :]
    plan_u, plan_t = np.array([[4.0 * sign, -4.0 * sign]]), np.array([[t_sw, t_end]])  # the plan's segments
    xi = predict(np.array([0]), (model.P_inv @ x0)[None, :], np.array([2]), lam, plan_u, plan_t, np.array([d]),
                 t0, t1, np.exp(lam * (t1 - t0)), psi(lam, t1 - t0))
    cuts = sorted({t0, t1, *(t for t in (t_sw, t_end) if t0 < t < t1)})
    values = []
    for a, b in zip(cuts[:-1], cuts[1:]):
        mid = 0.5 * (a + b)
        u = 0.0 if mid >= t_end else (sign if mid < t_sw else -sign)
        values.append(4.0 * u + d)
    expected = propagate_piecewise(model.A, model.B, x0, np.array(cuts) - t0, values)
    np.testing.assert_allclose(model.P @ xi[0], expected, rtol=1e-10, atol=1e-12)
