"""Measured margins: the longest safe off-time found in the engine, and the terms of the cut."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from fleet_sim.cli import main
from fleet_sim.margins import CRITERIA, aim_direction, decompose, measure_axis, probe_off_times
from fleet_sim.scenario import load_scenario
from policies.sets import Sampling

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = [("fleet-30-shared", "north"), ("fleet-10", "north"), ("fleet-10", "down"),
            ("paper-example", "paper"), ("quadrotor-dryden", "north"), ("quadrotor-dryden", "down")]


def scenario(name):
    return load_scenario(ROOT / "scenarios" / f"{name}.toml")


@pytest.fixture(scope="module")
def measured():
    return {(f, a): measure_axis(scenario(f), a) for f, a in EXAMPLES}


@pytest.mark.parametrize("case", EXAMPLES, ids=lambda c: f"{c[0]}-{c[1]}")
def test_design_is_safe_and_the_search_finds_at_least_its_off_time(measured, case):
    m = measured[case]
    assert m.design_safe
    for c in CRITERIA:
        b = m.brackets[c]
        assert b.longest is not None and b.longest >= m.t_off_used
        assert b.first_unsafe is not None and b.first_unsafe <= b.longest * (1 + m.tolerance)
    # staying in S*_used is the stricter criterion
    assert m.longest_kept <= m.longest_safe
    assert 0 < m.ratio("W") <= m.ratio("S*") <= 1


@pytest.mark.parametrize("case", [EXAMPLES[0], EXAMPLES[2]], ids=lambda c: f"{c[0]}-{c[1]}")
def test_the_bracket_is_real(measured, case):
    """A fresh run at the found off-time is safe, one at 1.3 times it is not, under each criterion."""
    m = measured[case]
    sc = scenario(case[0])
    at_W, above_W, at_S, above_S = probe_off_times(
        sc, case[1], [m.longest_safe, 1.3 * m.longest_safe, m.longest_kept, 1.3 * m.longest_kept])
    assert at_W.safe and at_W.max_gauge <= 1 + 1e-9 and at_W.violations == 0
    assert not above_W.safe and above_W.max_gauge > 1 and above_W.violations > 0
    assert at_S.kept and at_S.max_t_star <= sc.axes[case[1]].design.t_max_used * (1 + 1e-8)
    assert not above_S.kept and above_S.max_t_star > sc.axes[case[1]].design.t_max_used


def test_measurement_is_deterministic():
    sc = scenario("fleet-10")
    a, b = (measure_axis(sc, "down", tolerance=0.02) for _ in range(2))
    assert a.brackets == b.brackets
    assert [p for p in a.probes] == [p for p in b.probes]


def test_aim_at_the_designs_contact_is_the_designs_adversary():
    d = scenario("fleet-10").axes["north"].design
    eta, t_reach = aim_direction(d, d.t_contact, "reach")
    assert t_reach == pytest.approx(d.t_reach, rel=1e-6)
    assert abs(float(eta @ d.eta_contact)) == pytest.approx(1.0, abs=1e-6)
    # aimed at a longer off-phase the farthest point lies beyond S*_used
    _, longer = aim_direction(d, 2 * d.t_contact, "reach")
    assert longer > d.t_max_used
    with pytest.raises(ValueError, match="aim"):
        aim_direction(d, d.t_contact, "north")


@pytest.mark.parametrize("case", [EXAMPLES[0], EXAMPLES[3], EXAMPLES[5]], ids=lambda c: f"{c[0]}-{c[1]}")
def test_decomposition_adds_up_to_the_cut(case):
    sc = scenario(case[0])
    spec = sc.axes[case[1]]
    parts = decompose(spec.model, sc.timing.sampling)
    assert parts["t_off_used"] == pytest.approx(spec.design.t_off, rel=1e-9)
    total = sum(v for term in parts["terms"].values() for v in term.values())
    assert total == pytest.approx(parts["t_off_ideal"] - parts["t_off_used"], abs=1e-9)
    for term in parts["terms"].values():  # a part may be slightly negative (a smaller S*_used), a term is not
        assert sum(term.values()) >= -1e-9
    samp = sc.timing.sampling
    assert parts["terms"]["reaction"]["sample_period"] == pytest.approx(samp.period)
    assert parts["terms"]["reaction"]["command_delay"] == pytest.approx(2 * samp.latency)
    assert parts["terms"]["reaction"]["lost_frames"] == pytest.approx(samp.lost_frames * samp.period)
    if samp.lost_frames == 0:
        assert all(abs(t["lost_frames"]) < 1e-12 for t in parts["terms"].values())
    # switching a cause off never shortens the off-time
    for cause, t_off in parts["alone"].items():
        assert t_off >= parts["t_off_used"] - 1e-12
    assert parts["dominant"]["term"] in parts["terms"]


def test_decomposition_without_sampling_is_empty():
    spec = scenario("fleet-10").axes["north"]
    parts = decompose(spec.model, Sampling())
    assert parts["t_off_used"] == parts["t_off_ideal"]
    assert all(v == 0 for term in parts["terms"].values() for v in term.values())


def test_bad_search_settings_are_refused():
    sc = scenario("fleet-10")
    for kwargs in ({"tolerance": 0}, {"per_round": 1}, {"limit": 1.0}):
        with pytest.raises(ValueError):
            measure_axis(sc, "north", **kwargs)
    with pytest.raises(ValueError, match="> 0"):
        probe_off_times(sc, "north", [0.0])


def test_cli_design_measure_json(capsys):
    assert main(["design", str(ROOT / "scenarios" / "fleet-10.toml"), "--measure", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    for name, axis in out["axes"].items():
        m = axis["measured"]
        assert m["design_safe"]
        assert m["safe_in_W"]["longest"] >= axis["margins"]["t_off_used"]
        assert m["kept_in_S_star"]["ratio"] == pytest.approx(axis["margins"]["t_off_used"]
                                                             / m["kept_in_S_star"]["longest"])
        assert axis["decomposition"]["dominant"]["term"] in ("shrink", "arrival", "reaction")


def test_cli_design_measure_table(capsys):
    assert main(["design", str(ROOT / "scenarios" / "paper-example.toml"), "--measure"]) == 0
    out = capsys.readouterr().out
    assert "kept in S*used" in out and "arrival set E" in out and "reaction time" in out


def _arrival_states(result):
    """The state of every axis where its off-phases begin (the first recorded step at or
    after the arrival), (k, n)."""
    iv = result.intervals
    starts = iv[(iv.phase == "off") & (iv.start > 0)]
    t = result.trajectory_time
    points = [result.trajectories[int(row.drone)][int(np.searchsorted(t, row.start - 1e-12))]
              for row in starts.itertuples()]
    return np.asarray(points)


def _directions(n, count):
    """``count`` unit directions of R^n spread over the sphere (a Fibonacci lattice for n = 3)."""
    if n == 2:
        theta = np.linspace(0.0, 2 * np.pi, count, endpoint=False)
        return np.stack([np.cos(theta), np.sin(theta)], axis=-1)
    k = np.arange(count) + 0.5
    z = 1 - 2 * k / count
    phi = np.pi * (1 + 5 ** 0.5) * k
    r = np.sqrt(1 - z * z)
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=-1)


def _excess(model, samp, points, eta, horizon, dt):
    """Largest excess of the arrival states ``points`` over ``A_D(horizon) ⊕ C(Ts)`` (``C``
    with deferred arrivals), plus the drift of the step they are recorded at, in the
    directions ``eta``, relative to the set's size."""
    from policies.sets import support_AD

    h = support_AD(model, eta, horizon + dt) + samp.control_deviation(model, eta, arrival=True)
    return float(np.max(eta @ points.T - h[:, None]) / np.max(h))


ARRIVAL_AXIS = {"A": [[0.0, 1.0], [0.0, -0.3]], "B": [0.0, 1.0], "umax": 5.0, "dmax": 1.7, "scales": [1.5, 2.0],
                "component": "north"}


def _arrival_run(axis, wind, commands, duration, sample_rate=100, loss=0.3, lost_frames=2, latency=0.4):
    from fleet_sim.engine import Engine
    from fleet_sim.records import Record
    from fleet_sim.scenario import parse_scenario

    sc = parse_scenario({
        "name": "arrivals", "duration": duration, "dt": 1e-3, "seed": 5,
        "axes": {"x": axis},
        "fleet": {"drones": 4, "axes": ["x"], "initial_state": {"x": "random"}},
        "wind": wind,
        "channel": {"sample_rate": sample_rate, "latency": latency / sample_rate, "loss": loss, "commands": commands},
        "policy": {"kind": "intermittent", "lost_frames": lost_frames, "wake_together": False},
    }, file="arrivals")
    return sc, Engine(sc, record=Record(drones=4, every=1)).run()


SWITCHING = {"model": "uniform", "bound": 12.0, "hold": 0.004, "beyond_dmax": "clip"}


@pytest.mark.parametrize("wind", ["switching", "worst-case"])
def test_on_phases_end_in_the_arrival_set_whatever_the_lost_frames(wind):
    """The engine ends an on-phase only at the arrival of a final plan, the nominal one (d = 0
    assumed, from the prediction with d̂ = 0), which runs at most Ts + 2 latency open loop
    from its sample: with lost frames (L = 2) and a disturbance that keeps switching between
    +-dmax, or the worst-case adversary, every arrival state lies in A_D(Ts + 2 latency)
    (plus the drift of the step it is recorded at), well inside the 2 A_D((1 + L) Ts +
    2 latency) of a min-max plan's deviation."""
    from policies.sets import max_over_directions, support_AD

    sc, result = _arrival_run(ARRIVAL_AXIS, SWITCHING if wind == "switching" else {"model": "worst-case"}, "exact",
                              20.0)
    assert sum(result.lost.values()) > 0
    assert int(np.sum(result.per_axis["excursions"])) == 0
    model, samp = sc.axes["x"].model, sc.axes["x"].design.sampling
    assert samp.lost_frames == 2 and samp.latency > 0
    points = _arrival_states(result)
    assert len(points) > 20
    eta = _directions(2, 1440)
    arrival = samp.arrival_horizon
    assert arrival == pytest.approx(samp.period + 2 * samp.latency)
    assert _excess(model, samp, points, eta, arrival, sc.dt) <= 1e-9
    assert _excess(model, samp, points, eta, 0.5 * samp.period, 0.0) > 0  # they spread: the bound is not vacuous
    assert max_over_directions(lambda e: support_AD(model, e, samp.horizon, bound=2 * model.dmax), 2)[0] \
        > 3 * max_over_directions(lambda e: support_AD(model, e, arrival), 2)[0]


ORDER_3 = {"A": [[0.0, 1.0, 0.0], [0.0, -0.3, 1.0], [0.0, 0.0, -20.0]], "B": [0.0, 0.0, 20.0], "umax": 5.0,
           "dmax": 1.7, "scales": [1.5, 2.0, 100.0], "component": "north"}


@pytest.mark.parametrize("commands", ["exact", "plan", "at-samples"])
def test_worst_case_adversary_finds_no_violation_and_arrivals_in_E(commands):
    """Under the worst-case adversary (f_d* = -dmax sign(u) along every plan, the final nominal
    one included; the tight off signal after it), with lost frames and a command delay, no
    state leaves W and every arrival lies in E = A_D(Ts + 2 latency) ⊕ C(Ts) (C only with
    commands at the sample ticks), for each way commands travel."""
    sc, result = _arrival_run(ARRIVAL_AXIS, {"model": "worst-case"}, commands, 10.0)
    assert int(np.sum(result.per_axis["excursions"])) == 0
    assert max(result.per_axis["max_gauge"]) <= 1 + 1e-9
    model, samp = sc.axes["x"].model, sc.axes["x"].design.sampling
    assert samp.deferred == (commands == "at-samples")
    points = _arrival_states(result)
    assert len(points) > 20
    assert _excess(model, samp, points, _directions(2, 1440), samp.arrival_horizon, sc.dt) <= 1e-9


@pytest.mark.parametrize("commands, rate, k", [("exact", 200, 6), ("at-samples", 500, 3)])
def test_order_3_final_plans_under_the_worst_case_adversary(commands, rate, k):
    """An axis of order 3 (Newton's plans, the nominal one with the full umax; final plans of the
    default k periods: 6 at 200 Hz, 3 at 500 Hz with switches and arrivals at the ticks, where each
    period of final plan costs about 5 periods of off-time): no violation under the worst-case
    adversary, and every arrival in E = A_D(k Ts + 2 latency) ⊕ C(k Ts) (checked in 4000 directions).
    (With switches at the ticks the adversary's drift keeps most on-phases going well beyond
    t_max_used, median about 0.4 s here: the run is longer to see as many arrivals.)"""
    sc, result = _arrival_run(ORDER_3, {"model": "worst-case"}, commands, 4.0 if rate == 200 else 6.0,
                              sample_rate=rate, loss=0.0, lost_frames=0, latency=0.0)
    assert int(np.sum(result.per_axis["excursions"])) == 0
    assert max(result.per_axis["max_gauge"]) <= 1 + 1e-9
    model, samp = sc.axes["x"].model, sc.axes["x"].design.sampling
    assert samp.arrival_samples == k and samp.deferred == (commands == "at-samples")
    points = _arrival_states(result)
    assert len(points) > 20
    assert _excess(model, samp, points, _directions(3, 4000), samp.arrival_horizon, sc.dt) <= 1e-9


def test_a_final_stretch_outside_W_is_refused():
    """The nominal final plan runs with the full umax for up to one period: the design refuses a
    sample period whose R_nom(Ts) ⊕ A_D(Ts + 2 latency) leaves W, even where the min-max tube
    (R(t_max_used) ⊕ 2 A_D(H)) still fits, naming channel.sample_rate."""
    from fleet_sim.errors import InputError
    from fleet_sim.scenario import parse_scenario
    from policies.model import AxisModel
    from policies.sets import ModelError, _final_stretch, design, support_AD, support_R

    axis = {"A": [[0.0, 1.0], [0.0, -0.3]], "B": [0.0, 1.0], "umax": 1.0, "dmax": 0.9, "scales": [1.0, 0.184]}
    model = AxisModel.build(axis["A"], axis["B"], axis["umax"], axis["dmax"], scales=axis["scales"])
    samp = Sampling(period=0.1)  # 10 Hz: R_nom(Ts) = 10 R(Ts)
    eta = _directions(2, 720)
    W = model.region.support(eta)
    # the min-max deviation over a period fits, the final stretch does not
    assert np.max(support_AD(model, eta, samp.horizon, bound=2 * model.dmax) / W) < 0.97
    assert np.max(_final_stretch(model, samp)(eta) / W) > 1.03
    assert np.max((model.umax / model.v_max * support_R(model, eta, samp.period)
                   + support_AD(model, eta, samp.arrival_horizon)) / W) == pytest.approx(
        np.max(_final_stretch(model, samp)(eta) / W), rel=1e-12)
    with pytest.raises(ModelError, match="final plan") as err:
        design(model, samp)
    assert err.value.key == "sample_rate"
    with pytest.raises(InputError, match="final plan") as err:
        parse_scenario({"name": "stretch", "duration": 1.0, "dt": 1e-3, "axes": {"x": axis},
                        "fleet": {"drones": 1, "axes": ["x"]}, "channel": {"sample_rate": 10}}, file="stretch")
    assert err.value.key == "channel.sample_rate"
    assert design(model, Sampling(period=0.01)).t_off > 0  # faster sampling fits

