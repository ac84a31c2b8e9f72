"""How plans travel to the drones (``[channel] commands``) and the continuous baselines.

Runs of ``scenarios/fleet-30-shared.toml`` (two axes, 50 Hz, a shared channel),
shortened: each mode keeps the guarantee under the worst-case adversary, costs what
it says in frames and bits, and the continuous baselines send one command per sample.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from conftest import examples, shared_scenario, unconstrained
from fleet_sim import mavlink
from fleet_sim.engine import Engine
from fleet_sim.errors import InputError
from fleet_sim.metrics import summary
from fleet_sim.records import Record
from fleet_sim.scenario import load_scenario
from policies.linear import design_linear
from policies.model import AxisModel, ModelError

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT / "scenarios" / "fleet-30-shared.toml"
CMD = "SET_POSITION_TARGET_LOCAL_NED"
TEL = "LOCAL_POSITION_NED"


def shared(**overrides):
    return shared_scenario(3.0, **overrides)


def run(**overrides) -> dict:
    return summary(Engine(shared(**overrides)).run())


def unconstrained_with(overrides: dict):
    """The example fleet with ``overrides`` on an unconstrained channel (no bitrate, no scheduler)."""
    return unconstrained(load_scenario(SHARED, {**overrides, "channel.bitrate": 1e12}))


WORST = {"wind": {"model": "worst-case"}, "fleet.drones": 6, "duration": 2.0,
         "fleet.initial_state": {"north": "random", "east": "random"}}


@pytest.mark.parametrize("commands, lost_frames, bitrate", [
    ("exact", 1, 2e6), ("plan", 1, 2e6), ("plan", 0, None), ("at-samples", 0, 2e6), ("at-samples", 1, 2e6),
    ("at-samples", 0, None)])
def test_every_mode_keeps_the_guarantee_under_the_worst_case_adversary(commands, lost_frames, bitrate):
    """The adversary (f_d* along each plan, the tight off signal after it) finds no violation in any
    mode, with the margins of that mode, on a shared and on an unconstrained channel."""
    ov = {**WORST, "channel.commands": commands, "policy.lost_frames": lost_frames}
    sc = unconstrained_with(ov) if bitrate is None else load_scenario(SHARED, ov)
    res = Engine(sc).run()
    s = summary(res)
    assert s["axes_never_in_S_star"] == 0
    assert s["safety_violations"] == 0 and s["deadline_misses"] == 0
    off = res.intervals[res.intervals["phase"] == "off"]
    assert ((off["end"] - off["start"]) > 0.5 * sc.axes["north"].design.t_off).sum() >= 6  # the tight off signal ran


def test_plan_frames_one_command_per_sample_and_the_bits_of_one_telemetry_plus_one_command():
    """With plan frames every sample costs one LOCAL_POSITION_NED, one SET_POSITION_TARGET_LOCAL_NED
    and the radio packet overhead of each (one packet per frame here), nothing else; the other air
    bytes are the heartbeats and the link switches."""
    ov = dict(channel__commands="plan", channel__packing=False)
    s = run(**ov)
    frames, nbytes = s["messages_by_type"], s["bytes_by_type"]
    samples = frames[TEL]
    assert frames[CMD] == samples > 0
    oh = shared(**ov).channel.packet_overhead
    others = sum(nbytes[k] + frames[k] * oh for k in ("HEARTBEAT", "COMMAND_LONG", "COMMAND_ACK"))
    per_sample = 8 * (s["air_bytes"] - others) / samples
    tel = nbytes[TEL] / samples
    assert per_sample == pytest.approx(8 * (tel + mavlink.COMMAND_LEN + 2 * oh), rel=1e-12)


def test_exact_and_at_samples_send_what_their_model_says():
    """"exact" adds a frame per switch and arrival between samples (about two per sample for this
    fleet); "at-samples" none while samples come, the same control on the tick grid; "plan" none."""
    exact = run(channel__commands="exact")
    plan = run(channel__commands="plan")
    ats = run(channel__commands="at-samples", policy__lost_frames=0)
    ratio = {k: v["messages_by_type"][CMD] / v["messages_by_type"][TEL] for k, v in
             (("exact", exact), ("plan", plan), ("at", ats))}
    assert ratio["exact"] > 1.5 and ratio["plan"] == 1.0
    assert 1.0 <= ratio["at"] < 1.01  # a tick's command of a stale plan now and then
    assert plan["air_load_bps"] < 0.75 * exact["air_load_bps"]
    for s in (exact, plan, ats):
        assert s["safety_violations"] == 0


def test_at_samples_plans_switch_and_arrive_on_the_tick_grid():
    """After every tick the running plans of "at-samples" switch and arrive at sample ticks (to
    rounding); those of "exact" inside the periods too."""
    def off_grid(commands):
        sc = shared(channel__commands=commands, policy__lost_frames=0, duration=1.0)
        Ts, fractions = sc.timing.Ts, []

        def look(view):
            st = view.state
            live = st.plan_u[:, 0] != 0
            for t in st.plan_t[live].T:  # the switch and the arrival
                q = t / Ts
                fractions.extend(np.abs(q - np.rint(q)).tolist())

        Engine(sc, observers=[look]).run()
        return np.asarray(fractions)

    assert np.max(off_grid("at-samples")) < 1e-7
    assert np.max(off_grid("exact")) > 0.1


@pytest.mark.parametrize("commands", ["plan", "at-samples"])
def test_continuous_feedback_sends_one_command_per_sample(commands):
    s = run(policy__kind="continuous", channel__commands=commands, policy__lost_frames=0, channel__bitrate=1e12)
    assert s["messages_by_type"][CMD] == s["messages_by_type"][TEL]
    assert s["link_duty"] == 1.0 and s["safety_violations"] == 0


def test_continuous_with_exact_commands_is_refused():
    with pytest.raises(InputError) as info:
        shared(policy__kind="continuous", channel__commands="exact")
    assert info.value.key == "channel.commands"


def test_at_samples_without_room_is_blamed_on_the_commands():
    """With two lost frames allowed the deferred switches leave no off-time at 50 Hz ("plan" designs)."""
    shared(channel__commands="plan", policy__lost_frames=2)
    with pytest.raises(InputError) as info:
        shared(channel__commands="at-samples", policy__lost_frames=2)
    assert info.value.key == "channel.commands"
    assert "'plan'" in info.value.message


def test_unknown_commands_mode_is_refused():
    with pytest.raises(InputError) as info:
        shared(channel__commands="often")
    assert info.value.key == "channel.commands"


# ---------------------------------------------------------------------------- the linear baseline
def test_linear_baseline_one_command_per_sample_and_no_violation():
    s = run(policy__kind="continuous-linear", channel__bitrate=1e12)
    assert s["messages_by_type"][CMD] == s["messages_by_type"][TEL]
    assert s["safety_violations"] == 0 and s["axes_never_in_S_star"] == 0 and s["link_duty"] == 1.0
    assert s["max_gauge"] < 1.0


def test_linear_baseline_holds_under_the_worst_case_adversary():
    ov = {**WORST, "policy.kind": "continuous-linear"}
    s = summary(Engine(load_scenario(SHARED, ov)).run())
    assert s["safety_violations"] == 0 and s["deadline_misses"] == 0


def test_linear_baseline_level_is_held_over_the_period():
    """u = sat(-K x, umax) is constant over each sample period and within umax."""
    sc = shared(policy__kind="continuous-linear", duration=1.0, channel__bitrate=1e12)
    res = Engine(sc, record=Record(drones=1, every=1)).run()
    u = res.inputs["u"][1:]  # row 0: the initial state, no control yet
    k = np.flatnonzero(np.any(np.diff(u, axis=0) != 0, axis=1)) + 1  # steps whose control differs from the step before
    assert k.size > 10 and np.all(k % sc.timing.tick_steps == 0)
    assert np.max(np.abs(u)) <= sc.axes["north"].model.umax
    assert len(np.unique(np.round(np.abs(u[u != 0]), 9))) > 10  # levels, not bang-bang


DRAG = dict(A=[[0.0, 1.0], [0.0, -0.3]], B=[0.0, 1.0], umax=5.0, scales=[1.5, 2.0])


@settings(max_examples=examples(6), deadline=None)
@given(dmax=st.floats(0.2, 2.0), delay=st.booleans(), lost=st.integers(0, 2))
def test_linear_invariant_set_is_invariant_under_sampled_worst_disturbances(dmax, delay, lost):
    """From states on the invariant set's boundary, one period of the ZOH loop (the control from a
    prediction off by up to 2 A_D(Ts), bang-bang disturbances with one switch) stays in the set and
    in W: checked here independently with scipy's expm on a fresh grid."""
    from scipy.linalg import expm

    model = AxisModel.build(dmax=dmax, **DRAG)
    Ts = 0.02
    try:
        lin = design_linear(model, Ts, delay, lost)
    except ModelError:
        return
    A, B = np.asarray(DRAG["A"]), np.asarray(DRAG["B"])
    w_, V = np.linalg.eigh(lin.P)
    theta = np.linspace(0, 2 * np.pi, 97)
    x = (np.stack([np.cos(theta), np.sin(theta)], -1) / np.sqrt(w_)) @ V.T * np.sqrt(lin.level)
    n_sub = 40
    h = Ts / n_sub
    Eh = expm(A * h)
    M = np.zeros((3, 3))
    M[:2, :2], M[:2, 2] = A, B
    Gh = expm(M * h)[:2, 2]
    sigma = np.linspace(0.0, Ts, 2001)
    g = np.abs([lin.K @ expm(A * s_) @ B for s_ in sigma])
    k_e = 2 * dmax * np.sum(0.5 * (g[1:] + g[:-1]) * np.diff(sigma))  # h of 2 A_D(Ts) in the direction K
    for e_scale in ((-1.0, 1.0) if delay else (0.0,)):
        u = np.clip(-(x @ lin.K) + e_scale * k_e, -model.umax, model.umax)
        for switch in (0, 13, 27, n_sub):
            for sign in (-1.0, 1.0):
                xs = x.copy()
                for j in range(n_sub):
                    d = sign * dmax * (1 if j < switch else -1)
                    xs = xs @ Eh.T + np.outer(u + d, Gh)
                    assert np.all(model.region.gauge(xs) <= 1 + 1e-9)
                assert np.all(np.einsum("ki,ij,kj->k", xs, lin.P, xs) <= lin.level * (1 + 1e-6))


def test_linear_baseline_without_an_invariant_set_is_refused():
    model = AxisModel.build(dmax=4.0, **DRAG)
    with pytest.raises(ModelError) as info:
        design_linear(model, 0.02, True, 1)
    assert info.value.key == "policy.kind"


@pytest.mark.parametrize("scales", [[0.5, 0.4], [0.5, 4e4], [5e4, 0.4], [1.0, 1e5], [1e5, 1.0]])
def test_linear_level_inside_an_elongated_W_is_not_missed(scales):
    """The largest level set of x'Px inside a weighted ball W (``level_in_W``) is the closed form
    1 / lambda_max(S^-1 P^-1 S^-1), S = diag(scales), even with one scale 1e5 times the other: the
    maximum of sqrt(eta' P^-1 eta) / h_W(eta) then lies in a band of directions 1e-5 rad wide, which the
    search (a grid through the axes' directions, zoomed into its peaks) finds to rounding."""
    checked = 0
    for A, B in (([[0.0, 1.0], [0.0, -0.5]], [0.0, 1.0]), ([[-1.0, 0.0], [0.0, 2.0]], [1.0, 1.0])):
        model = AxisModel.build(A=A, B=B, umax=2.0, dmax=0.3, scales=scales)
        try:
            lin = design_linear(model, 0.01)
        except ModelError:  # no invariant level at all: nothing to compare
            continue
        S_inv = np.diag(1.0 / np.asarray(scales))
        exact = 1.0 / np.max(np.linalg.eigvalsh(S_inv @ np.linalg.inv(lin.P) @ S_inv))
        assert lin.level_in_W == pytest.approx(exact, rel=1e-12)
        checked += 1
    assert checked >= 1


def test_design_refuses_a_hopeless_linear_baseline_with_exit_2(tmp_path):
    text = SHARED.read_text().replace("dmax = 1.7", "dmax = 2.6").replace('kind = "intermittent"',
                                                                            'kind = "continuous-linear"')
    path = tmp_path / "hopeless.toml"
    path.write_text(text)
    out = subprocess.run([sys.executable, "-m", "fleet_sim", "design", str(path)], capture_output=True, text=True,
                         cwd=ROOT)
    assert out.returncode == 2
    assert out.stderr.count("\n") == 1 and "policy.kind" in out.stderr and "invariant set" in out.stderr


# ---------------------------------------------------------------------------- the plan frame
def test_plan_frame_carries_the_plan_in_the_ignored_fields():
    fleet = mavlink.MavlinkFleet(2)
    frame = fleet.plan_command(1, 0.5, (5.0, -5.0, 0.0), (0.013, 0.0, 0.0), (0.031, 0.004, 0.0))
    name, f = mavlink.decode(frame)
    assert name == CMD and len(frame) == mavlink.COMMAND_LEN
    assert f["type_mask"] == mavlink.ACCEL_ONLY_TYPE_MASK and f["target_system"] == 2
    assert (f["afx"], f["afy"], f["afz"]) == (5.0, -5.0, 0.0)
    assert f["x"] == pytest.approx(0.013) and f["vx"] == pytest.approx(0.031) and f["vy"] == pytest.approx(0.004)
    held = fleet.plan_command(0, 0.5, (2.5, 0.0, 0.0), (np.inf,) * 3, (np.inf,) * 3)
    assert mavlink.decode(held)[1]["vx"] == np.inf


def test_plan_tlog_reads_with_the_common_dialect(tmp_path):
    """The plan frames of a run are SET_POSITION_TARGET_LOCAL_NED that pymavlink reads back,
    one per telemetry frame."""
    from fleet_sim.runner import simulate

    path = tmp_path / "plan.tlog"
    sc = shared(duration=1.0, **{"fleet.drones": 4})
    simulate(sc, tlog_path=path)
    names = [r.msg_type for r in mavlink.read_tlog(path)]
    assert names.count(CMD) == names.count(TEL) > 0 and "BAD_DATA" not in names


# ---------------------------------------------------------------------------- what design and compare say
def test_design_reports_each_mode_and_the_linear_baseline(tmp_path):
    """``fleet-sim design --json``: per mode the command frames and bits of a sample (at most) and
    the off-time left (at-samples a sixth of it with one lost frame, refused with two); the linear
    baseline's gain and set."""
    import json

    path = tmp_path / "linear.toml"
    path.write_text(SHARED.read_text().replace('kind = "intermittent"', 'kind = "continuous-linear"'))
    out = subprocess.run([sys.executable, "-m", "fleet_sim", "design", str(SHARED), "--json"], capture_output=True,
                         text=True, cwd=ROOT, check=True)
    modes = json.loads(out.stdout)["commands"]["modes"]
    assert modes["plan"]["command_frames_per_sample"] == 1 and modes["exact"]["command_frames_per_sample"] == 5
    assert modes["plan"]["t_off_used"] == modes["exact"]["t_off_used"] > 0
    assert modes["at-samples"]["refused"] is None and modes["plan"]["refused"] is None
    assert 0 < modes["at-samples"]["t_off_used"] < 0.2 * modes["plan"]["t_off_used"]
    assert modes["at-samples"]["bits_per_sample"] == modes["plan"]["bits_per_sample"]
    lossy = tmp_path / "lossy.toml"
    lossy.write_text(SHARED.read_text().replace("lost_frames = 1 ", "lost_frames = 2 "))
    out = subprocess.run([sys.executable, "-m", "fleet_sim", "design", str(lossy), "--json"], capture_output=True,
                         text=True, cwd=ROOT, check=True)
    modes2 = json.loads(out.stdout)["commands"]["modes"]
    assert modes2["at-samples"]["refused"] and modes2["plan"]["refused"] is None
    assert modes["plan"]["bits_per_sample"] == 8 * (mavlink.TELEMETRY_MAX_LEN + mavlink.COMMAND_LEN + 2 * 12)
    out = subprocess.run([sys.executable, "-m", "fleet_sim", "design", str(path), "--json"], capture_output=True,
                         text=True, cwd=ROOT, check=True)
    lin = json.loads(out.stdout)["axes"]["north"]["linear"]
    assert len(lin["gain"]) == 2 and 0 < lin["invariant_size"] <= 1 and max(abs(complex(*p)) for p in lin["poles"]) < 1


def test_compare_runs_continuous_with_plan_frames_on_an_exact_scenario():
    from fleet_sim.compare import policy_overrides

    base = shared(channel__commands="exact")
    assert policy_overrides(base, "continuous")["channel.commands"] == "plan"
    assert "channel.commands" not in policy_overrides(base, "intermittent")
    assert "channel.commands" not in policy_overrides(shared(), "continuous")


LAG = ROOT / "scenarios" / "quadrotor-actuator-lag.toml"


def test_continuous_feedback_on_axes_of_order_3_takes_exact_or_at_samples():
    """A plan frame cannot carry plans of two switches: under continuous feedback such a
    fleet keeps every policy's default, "exact" (not refused, since nothing else carries
    the same control), and "at-samples"; "plan" is refused with the one left that fits."""
    assert load_scenario(LAG, {"policy.kind": "continuous"}).channel.commands == "exact"
    assert load_scenario(LAG, {"policy.kind": "continuous", "channel.commands": "at-samples",
                               "axes.north.arrival_samples": 1, "axes.east.arrival_samples": 1}
                         ).channel.commands == "at-samples"
    with pytest.raises(InputError) as info:
        load_scenario(LAG, {"policy.kind": "continuous", "channel.commands": "plan"})
    assert info.value.key == "channel.commands" and "'exact'" in str(info.value)


def test_compare_on_axes_of_order_3_runs_continuous_one_command_a_sample(tmp_path):
    """``fleet-sim compare`` of the actuator-lag example: continuous feedback at the samples
    (one command frame a sample, final plans of one period where the file sets longer
    ones), and the linear baseline, designed for order 2, named as not run."""
    from fleet_sim.compare import applicable, compare, policy_overrides

    base = load_scenario(LAG)
    overrides = policy_overrides(base, "continuous")
    assert overrides["channel.commands"] == "at-samples"
    assert overrides["axes.north.arrival_samples"] == overrides["axes.east.arrival_samples"] == 1
    assert "axes.down.arrival_samples" not in overrides  # the 2-state axis keeps its own
    kinds, why = applicable(base)
    assert "continuous-linear" not in kinds and "n = 3" in why["continuous-linear"]
    table = compare(load_scenario(LAG, {"duration": 1.0}), out=tmp_path / "cmp").set_index("policy")
    assert list(table.index) == kinds
    assert table.loc["continuous", "command_frames_per_sample"] == 1.0
    assert (table["safety_violations"] == 0).all()
    assert "Not run: `continuous-linear`" in (tmp_path / "cmp" / "compare.md").read_text()


def test_summary_says_the_mode_and_what_a_sample_cost():
    s = run(channel__commands="exact", duration=1.0)
    assert s["commands"] == "exact"
    assert s["command_frames_per_sample"] == s["messages_by_type"][CMD] / s["messages_by_type"][TEL] > 1
    assert s["bits_per_sample"] == pytest.approx(8 * s["air_bytes"] / s["messages_by_type"][TEL])


@pytest.mark.parametrize("commands", ["at-samples", "exact"])
def test_fused_pass_equals_tick_by_tick_in_each_mode(commands):
    """On an unconstrained channel the compiled pass of many ticks gives the tick-by-tick
    results, bit for bit, with switches at the ticks too."""
    free = unconstrained_with({"duration": 1.0, "channel.commands": commands, "policy.lost_frames": 0,
                                "fleet.initial_state": {"north": "random", "east": "random"}})
    a, b = Engine(free).run(), Engine(free, fused=False).run()
    assert summary(a) == summary(b)
    assert a.intervals.equals(b.intervals)


@pytest.mark.parametrize("channel, fused", [("shared", False), ("free", True), ("free", False)])
def test_a_drones_links_never_overlap_with_off_times_shorter_than_a_period(channel, fused):
    """With "at-samples", one lost frame and an arrival ball of 2 cm the off-time on the shared
    channel (5 ms, with the command delay) is shorter than a period: an axis wakes before the other axis's planned
    arrival, and the drone's link stays on between them instead of starting again before it
    stopped; link duty at most 1. Without the delay (free channel, tick by tick and in the fused
    pass) the links never overlap either."""
    ov = {"channel.commands": "at-samples", "policy.lost_frames": 1, "policy.arrival_tolerance": 0.02,
          "duration": 2.0, "fleet.drones": 6}
    sc = load_scenario(SHARED, ov) if channel == "shared" else unconstrained_with(ov)
    assert (sc.axes["north"].design.t_off < sc.timing.Ts) == (channel == "shared")
    eng = Engine(sc, fused=fused)
    s = summary(eng.run())
    drone, start, end = eng.links.arrays()
    for d in range(6):
        a, b = start[drone == d], end[drone == d]
        order = np.argsort(a)
        assert np.all(a[order][1:] >= b[order][:-1] - 1e-9)  # to the rounding of the tick grid
    assert s["link_duty"] < 1.0  # some links did go off: the test sees stops and starts
