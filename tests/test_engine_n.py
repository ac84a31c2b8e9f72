"""The engine with axes of order 3 and 4: a quadrotor axis with actuator lag under the
worst case, fleets that mix 2- and 3-state axes, the frames and tables of such axes."""

from __future__ import annotations

import copy
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from fleet_sim import mavlink
from fleet_sim.engine import Engine
from fleet_sim.metrics import intervals_frame, summary, timeseries_frame
from fleet_sim.records import Record
from fleet_sim.scenario import default_arrival_samples, parse_scenario
from policies.time_optimal import MinMaxFeedback

# A horizontal quadrotor axis whose acceleration follows the command with a lag
# tau = 0.05 s (scenarios/quadrotor-actuator-lag.toml): state [p, v, a].
LAG = {"A": [[0.0, 1.0, 0.0], [0.0, -0.3, 1.0], [0.0, 0.0, -20.0]], "B": [0.0, 0.0, 20.0], "umax": 5.0,
       "dmax": 1.7, "scales": [1.5, 2.0, 100.0], "component": "north"}
# The same with a second lag (the motors, 0.02 s): state [p, v, a, a_motor].
LAG2 = {"A": [[0.0, 1.0, 0.0, 0.0], [0.0, -0.3, 1.0, 0.0], [0.0, 0.0, -20.0, 20.0], [0.0, 0.0, 0.0, -50.0]],
        "B": [0.0, 0.0, 0.0, 50.0], "umax": 5.0, "dmax": 1.7, "scales": [1.5, 2.0, 100.0, 1000.0],
        "component": "east"}
DOWN = {"A": [[0.0, 1.0], [0.0, -0.5]], "B": [0.0, 1.0], "umax": 4.0, "dmax": 1.3, "scales": [0.75, 1.25],
        "component": "down"}


def scenario(axes: dict, drones: int, duration: float, *, wind=None, init=None, rate=200.0, dt=1e-3,
             channel=None):
    return parse_scenario({
        "name": "order-n", "duration": duration, "dt": dt, "seed": 5,
        "axes": copy.deepcopy(axes),
        "fleet": {"drones": drones, "axes": list(axes),
                  "initial_state": init or {a: "random" for a in axes}},
        "wind": wind or {"model": "worst-case"},
        "channel": {"sample_rate": rate, "commands": "exact", **(channel or {})},
        "policy": {"kind": "intermittent", "wake_together": False},
    }, file="order-n")


def bang_bang_start(model, sign: float, times) -> np.ndarray:
    """The state that the bang-bang control of first sign ``sign``, switches ``times[:-1]``
    and arrival ``times[-1]`` (s) brings to the origin in the v-system: in normalised
    eigen-coordinates ``sign zeta_i = sum_j a_j phi_i(t_j)``, ``a_j = 2 (-1)^j`` for the
    switches and ``(-1)^n`` for the arrival (:mod:`policies.time_optimal`). Its min-max
    time is ``times[-1]``."""
    n = model.n
    a = np.array([2.0 * (-1) ** j for j in range(1, n)] + [(-1.0) ** n])
    t = np.asarray(times, dtype=float)
    lam = model.lam[:, None]
    safe = np.where(lam == 0, 1.0, lam)
    phi = np.where(lam == 0, t[None, :], -np.expm1(-lam * t[None, :]) / safe)  # (n modes, n times)
    zeta = sign * (phi @ a)
    return model.v_max * (model.P @ zeta)


def lengths(result, axis: str, phase: str) -> np.ndarray:
    iv = intervals_frame(result)
    iv = iv[(iv.axis == axis) & (iv.phase == phase) & (iv.end < result.totals["duration"] - 1e-12)]
    return iv.assign(length=iv.end - iv.start)


@pytest.mark.parametrize("axis, rate, k", [(LAG, 200.0, None), (LAG, 200.0, 1), (LAG, 200.0, 4), (LAG2, 1000.0, None)],
                         ids=["order-3", "order-3-one-period", "order-3-four-periods", "order-4"])
def test_worst_case_cycles_of_an_axis_with_actuator_lag(axis, rate, k):
    """Under the worst-case adversary: the first on-phase lasts the min-max time of its
    initial state (less up to k periods: the final plan is the nominal one), every off-phase
    the used t_off, every later on-phase about t_reach (at most t_max_used and the wait for
    the first command), and W is never left; with final plans of k periods
    (``arrival_samples``, by default the largest that keeps a quarter of the off-time with 1
    for order 3, a tenth for order 4: 6 and 14 here) as with 1, and the axis is sampled
    until its final plan only: k - 1 samples fewer per on-phase."""
    if k is not None:
        axis = dict(axis, arrival_samples=k)
    base = scenario({"lag": axis}, 1, 0.1, rate=rate)
    spec = base.axes["lag"]
    d, Ts = spec.design, 1.0 / rate
    k = d.sampling.arrival_samples
    assert k == (axis["arrival_samples"] if "arrival_samples" in axis else {3: 6, 4: 14}[spec.model.n])
    assert k == (k if "arrival_samples" in axis else default_arrival_samples(spec.model, replace(d.sampling, arrival_samples=1)))
    drones = 6
    n = spec.model.n
    t0 = np.linspace(0.3, 0.9, drones) * d.t_max_used
    x0 = np.stack([bang_bang_start(spec.model, (-1.0) ** k, T * np.linspace(0.2, 1.0, n))
                   for k, T in enumerate(t0)])  # arcs well apart: t* is smooth there
    t_star = MinMaxFeedback(spec.model).min_time(x0)
    np.testing.assert_allclose(t_star, t0, rtol=1e-9)
    sc = scenario({"lag": axis}, drones, 1.0 if spec.model.n == 3 else 0.5, rate=rate,
                  init={"lag": x0.tolist()})
    result = Engine(sc).run()
    s = summary(result)
    assert s["safety_violations"] == 0 and s["axes_never_in_S_star"] == 0
    assert result.per_axis["max_gauge"].max() <= 1.0
    on, off = lengths(result, "lag", "on"), lengths(result, "lag", "off")
    first = on[on.start == 0].sort_values("drone")
    # The plan from x0, followed until the nominal plan (full umax, d = 0 assumed) from a
    # sample arrives within k periods: that final plan arrives sooner than the min-max one,
    # by less than k periods. (On its last arcs the state lies on a face of fewer switches,
    # where t* is only Hoelder continuous (order 1/n): the rounding of the integration (eps)
    # moves each later plan's arrival by about eps^(1/n) t.)
    tol = 10 * np.finfo(float).eps ** (1 / n) * d.t_max_used
    assert np.all(first.length.to_numpy() <= t_star + tol)
    assert np.all(first.length.to_numpy() >= t_star - k * Ts)
    later = on[on.start > 0].length
    assert len(later) >= 2 * drones and len(off) >= 3 * drones
    np.testing.assert_allclose(off.length, d.t_off, rtol=1e-9)
    # The worst off-phase ends on ∂R(t_reach) at t_contact = t_off + Ts, where the first
    # command acts at the latest; acting up to Ts earlier finds t* smaller by up to
    # Ts times its growth along that off-phase, on average t_reach / t_contact (about 3
    # and 4.5 here: faster than for 2-state axes, tests/test_engine.py). But the final plan is
    # the nominal one: it ends an on-phase up to k periods sooner than the min-max plan would,
    # and the adversary along it leaves the state at the edge of the arrival set, not at the
    # origin, so the off-phase that follows may reach beyond t_reach or stop short of it (by
    # up to a fifth of it at k = 4 here), never beyond S*_used.
    assert later.max() <= d.t_max_used + d.sampling.reaction + 1e-9
    assert later.median() >= 0.7 * d.t_reach
    # Samples at the ticks of each on-phase until (and with) the one whose plan is final, at most k Ts
    # before the arrival: max(ceil(length / Ts - k), 0) + 1 per on-phase (an on-phase shorter than
    # k Ts has its final plan at its first sample), one fewer when the on-phase begins between two
    # ticks (at the end of an off-time); a run's last on-phase, unfinished, at most all its ticks
    # and at least as many (its final plan, if any, arrives after the run's end). Every drone.
    iv = intervals_frame(result)
    for drone in range(drones):
        phases = iv[(iv.drone == drone) & (iv.phase == "on")]
        length = (phases.end - phases.start).to_numpy()
        done = phases.end.to_numpy() < result.totals["duration"] - 1e-12
        final = np.maximum(np.ceil(length / Ts - k + 1e-9), 0.0) + 1
        most = np.sum(np.where(done, final, np.ceil(length / Ts)))
        assert np.sum(final) - length.size <= result.per_drone["samples"][drone] <= most


def test_off_phase_adversary_flips_at_the_zeros_of_its_switching_function():
    """The adversary's flips: instants where ``eta' e^{A (t_c - s)} B`` changes sign,
    as :meth:`Design.worst_off_disturbance` has it."""
    spec = scenario({"lag": LAG2}, 1, 0.1, rate=1000.0).axes["lag"]
    e = Engine(scenario({"lag": LAG2}, 1, 0.1, rate=1000.0))
    d = spec.design
    s = np.linspace(0.0, d.t_contact, 20001)[1:-1]
    signs = d.worst_off_disturbance(s) / spec.model.dmax
    flips = e.tab.wc_flip[0][np.isfinite(e.tab.wc_flip[0])]
    assert e.tab.wc_sign0[0] == signs[0]
    assert flips.size == np.count_nonzero(np.diff(signs))
    for f in flips:  # the sign differs on either side of each flip
        before, after = d.worst_off_disturbance(np.array([f - 1e-9, f + 1e-9])) / spec.model.dmax
        assert before == -after


def test_turbulence_on_phases_of_the_example_end_within_t_max_used():
    """scenarios/quadrotor-actuator-lag.toml in its light Dryden turbulence (5 s of the 20): with final
    plans of 3 periods (the example's arrival_samples) the 3-state on-phases end within t_max_used, against 40 %
    longer with final plans of one period (67 % with the min-max final plan of before the nominal one); no
    state leaves W, and the link duty falls (each drone's link intervals apart)."""
    from fleet_sim.scenario import load_scenario

    path = Path(__file__).resolve().parents[1] / "scenarios" / "quadrotor-actuator-lag.toml"
    over = {}
    for k in (None, 1):
        ov = {"duration": 5.0} if k is None else {"duration": 5.0, "axes.north.arrival_samples": k,
                                                    "axes.east.arrival_samples": k}
        sc = load_scenario(path, ov)
        d = sc.axes["north"].design
        result = Engine(sc).run()
        s = summary(result)
        assert s["safety_violations"] == 0
        on = pd.concat([lengths(result, a, "on") for a in ("north", "east")])
        on = on[on.start > 0]
        over[k] = float(np.mean(on.length > d.t_max_used * (1 + 1e-9)))
        for drone in range(sc.fleet.drones):
            spans = sorted((a, b) for dd, a, b in result.link_intervals if dd == drone)
            assert all(b0 <= a1 for (_, b0), (a1, _) in zip(spans, spans[1:]))
        assert s["link_duty"] <= 1.0
        if k is None:
            assert d.sampling.arrival_samples == 3 and d.t_off > 0
            duty = s["link_duty"]
    assert over[None] <= 0.01 and over[1] >= 0.3
    assert duty < 0.9


def test_mixed_fleet_keeps_the_two_state_axis_results():
    """A 3-state axis next to a 2-state one: both safe in turbulence, and the 2-state axis
    runs exactly as in a fleet without it (the fleet now runs tick by tick, not in the
    compiled pass)."""
    wind = {"model": "dryden", "intensity": "light", "mean": [1.0, 0.5, 0.0]}
    mixed = Engine(scenario({"down": DOWN, "north": LAG}, 4, 1.5, wind=wind))
    alone = Engine(scenario({"down": DOWN}, 4, 1.5, wind=wind))
    assert not mixed.fused and alone.fused
    r_mixed, r_alone = mixed.run(), alone.run()
    s = summary(r_mixed)
    assert s["safety_violations"] == 0 and s["axes_never_in_S_star"] == 0
    assert {"down", "north"} <= set(s["axes"])
    cols = ["drone", "phase", "start", "end"]
    down = intervals_frame(r_mixed)
    down = down[down.axis == "down"][cols].reset_index(drop=True)
    pd_alone = intervals_frame(r_alone)[cols].reset_index(drop=True)
    assert down.equals(pd_alone)
    rows = np.flatnonzero(r_mixed.slot_of == 0)
    for key in ("max_gauge", "control_effort", "excursions", "time_outside"):
        np.testing.assert_array_equal(np.asarray(r_mixed.per_axis[key])[rows], np.asarray(r_alone.per_axis[key]))


def test_frames_and_tables_of_a_three_state_axis():
    """LOCAL_POSITION_NED carries the axis's position and velocity (its actuator state stays
    onboard), the commanded acceleration is the plan's ±umax or 0, and the time series
    has the third state (NaN for the 2-state axis)."""
    frames = []

    class Sink:
        def write(self, t_s, frame):
            frames.append((t_s, bytes(frame)))

    sc = scenario({"north": LAG, "down": DOWN}, 2, 0.3, wind={"model": "dryden", "intensity": "light"})
    result = Engine(sc, tlog=Sink(), record=Record(drones=2, every=1)).run()
    t = result.trajectory_time
    x = result.trajectories[0]  # drone 0, north
    assert x.shape[1] == 3 and np.isnan(result.trajectories[1][:, 2]).all()  # down has 2 states
    checked = commanded = 0
    for t_s, frame in frames:
        kind, f = mavlink.decode(frame)
        if kind == "LOCAL_POSITION_NED":
            if mavlink.frame_header(frame).src_system != 1:  # drone 0 only
                continue
            k = int(np.argmin(np.abs(t - t_s)))
            assert abs(t[k] - t_s) < 1e-9
            assert f["x"] == np.float32(x[k, 0]) and f["vx"] == np.float32(x[k, 1])
            checked += 1
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            assert abs(f["afx"]) in (0.0, np.float32(LAG["umax"]))
            commanded += 1
    assert checked >= 10 and commanded >= 10
    ts = timeseries_frame(result, 0)
    north, down = ts[ts.axis == "north"], ts[ts.axis == "down"]
    np.testing.assert_array_equal(north.x2.to_numpy(), x[:, 2])
    assert down.x2.isna().all() and down.x1.notna().all()


@pytest.mark.parametrize("ends", [(0.004, 0.012, 0.018), (0.0, 0.005, 0.05), (-0.01, -0.005, 0.003),
                                  (0.002, 0.002, 0.002)], ids=["inside", "first-empty", "ends-inside", "empty"])
def test_ground_station_prediction_of_a_three_arc_plan_is_exact(ends):
    """The prediction one period ahead along a 3-arc plan (segment ends inside the period,
    before it, or none left) under a constant d equals exact integration."""
    from conftest import propagate_piecewise
    from fleet_sim.dynamics import psi
    from fleet_sim.kernels import predict
    from policies.model import AxisModel

    model = AxisModel.build(LAG["A"], LAG["B"], LAG["umax"], LAG["dmax"], scales=LAG["scales"])
    t0, t1, d, sign = 1.0, 1.02, -0.7, -1.0
    x0 = np.array([0.05, -0.3, 1.2])
    c = t0 + np.array(ends)
    u = LAG["umax"] * sign * np.array([1.0, -1.0, 1.0])
    lam = model.lam[None, :]
    xi = predict(np.array([0]), (model.P_inv @ x0)[None, :], np.array([3]), lam, u[None, :], c[None, :],
                 np.array([d]), t0, t1, np.exp(lam * (t1 - t0)), psi(lam, t1 - t0))
    cuts = sorted({t0, t1, *(t for t in c if t0 < t < t1)})
    values = []
    for a, b in zip(cuts[:-1], cuts[1:]):
        mid = 0.5 * (a + b)
        k = int(np.searchsorted(c, mid, side="right"))  # the segment running at mid
        values.append((u[k] if k < 3 else 0.0) + d)
    expected = propagate_piecewise(model.A, model.B, x0, np.array(cuts) - t0, values)
    np.testing.assert_allclose(model.P @ xi[0], expected, rtol=1e-10, atol=1e-12)


def test_latency_with_a_three_state_axis():
    """With a one-way latency the ground station plans a 3-state axis from its prediction
    (over all three modes); the margins cover it: no violation."""
    wind = {"model": "dryden", "intensity": "light", "mean": [1.0, 0.0, 0.0]}
    sc = scenario({"north": LAG, "down": DOWN}, 4, 1.5, wind=wind, channel={"latency": 0.001})
    assert sc.timing.delay_ticks == 1
    s = summary(Engine(sc).run())
    assert s["safety_violations"] == 0 and s["axes_never_in_S_star"] == 0
    assert s["comm_time_s"] < sc.duration * sc.fleet.drones


def test_plan_frames_do_not_carry_three_arc_plans():
    """A plan frame holds one switch per axis: "plan" is refused for a 3-state axis (on the
    key to change), "exact" is the default then, and it counts up to n frames more per axis and
    sample."""
    from fleet_sim.commands import mode_costs
    from fleet_sim.errors import InputError

    with pytest.raises(InputError) as info:
        scenario({"north": LAG, "down": DOWN}, 1, 0.1, channel={"commands": "plan"})
    assert info.value.key == "channel.commands" and "'north' has n = 3" in info.value.message
    default = parse_scenario({"name": "lag", "duration": 0.1, "dt": 1e-3, "axes": {"north": copy.deepcopy(LAG)},
                              "fleet": {"drones": 1, "axes": ["north"]}})
    assert default.channel.commands == "exact"  # the default where a plan frame cannot carry the plans
    costs = mode_costs(scenario({"north": LAG, "down": DOWN}, 1, 0.1))
    assert costs["exact"]["command_frames_per_sample"] == 1 + 3 + 2
    assert "one switch per axis" in costs["plan"]["refused"]
