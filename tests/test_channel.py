"""The shared channel: capacity, deadline misses, lost frames, airtime and energy.

Runs of ``scenarios/fleet-30-shared.toml`` (30 quadrotors, two axes each, 50 Hz),
shortened, against the same scenario on other channels.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from conftest import shared_scenario, unconstrained
from fleet_sim.engine import Engine
from fleet_sim.errors import InputError
from fleet_sim.metrics import summary
from fleet_sim.runner import simulate, write_outputs
from fleet_sim.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT / "scenarios" / "fleet-30-shared.toml"


def shared(**overrides):
    return shared_scenario(6.0, **overrides)


def run(**overrides) -> dict:
    return summary(Engine(shared(**overrides)).run())


@pytest.fixture(scope="module")
def continuous_load() -> float:
    """Air bit/s that continuous feedback of the fleet uses when nothing holds it back."""
    return run(policy__kind="continuous", channel__bitrate=1e12)["air_load_bps"]


def test_plenty_of_capacity_equals_the_unconstrained_run():
    """A channel far faster than the traffic changes nothing but the airtime figures."""
    wide = shared(channel__bitrate=1e12)
    free = unconstrained(shared(channel__latency=0.004))  # commands act at the next tick as on any shared channel
    a, b = Engine(wide).run(), Engine(free).run()
    sa, sb = summary(a), summary(b)
    assert sa["deadline_misses"] == sb["deadline_misses"] == 0
    assert sa["early_wakes"] == 0 and sa["backlog_ticks"] == 0
    for key in ("safety_violations", "comm_time_s", "messages", "bytes", "messages_by_type", "control_effort",
                "mean_on_time_s", "mean_off_time_s", "max_gauge"):
        assert sa[key] == sb[key], key
    pd.testing.assert_frame_equal(a.intervals, b.intervals)
    assert sb["airtime_s"] is None and sa["airtime_s"] > 0


def test_intermittent_fits_where_continuous_misses(tmp_path, continuous_load):
    """At about 70 % of the bitrate continuous feedback uses, intermittent feedback with
    edf misses far fewer deadlines, without a violation; continuous feedback misses, and
    the report says so. (Continuous feedback sends one command per sample now, no longer
    a frame per switch and arrival near the origin: at 70 % of its fair bitrate the peaks
    of intermittent feedback without slack no longer fit either.)"""
    bitrate = 0.7 * continuous_load
    inter = shared(channel__bitrate=bitrate, policy__lost_frames=0)
    cont = shared(channel__bitrate=bitrate, policy__lost_frames=0, policy__kind="continuous")
    si = write_outputs(simulate(inter), tmp_path / "intermittent")
    sc = write_outputs(simulate(cont), tmp_path / "continuous")
    assert si["deadline_misses"] < 0.25 * sc["deadline_misses"] and si["safety_violations"] == 0
    assert si["utilisation_peak"] <= 1.0
    assert sc["deadline_misses"] > 0 and sc["drones_with_misses"] > 0
    report = (tmp_path / "continuous" / "report.md").read_text()
    assert f"**{sc['deadline_misses']} deadline miss(es)**" in report
    assert (tmp_path / "continuous" / "channel.png").stat().st_size > 0
    drones = pd.read_csv(tmp_path / "continuous" / "drones.csv")
    assert drones["deadline_misses"].sum() == sc["deadline_misses"]


def test_starved_channel_reports_misses_and_violations(tmp_path):
    """A channel too slow for a single sample per tick, in a strong wind: every drone
    misses its first deadline and never gets a sample, and the violations that follow
    are counted and reported."""
    sc = shared(channel__bitrate=40_000.0, wind__intensity="severe", wind__mean=[4.0, 4.0, 0.0], duration=4.0)
    s = write_outputs(simulate(sc), tmp_path)
    assert s["samples_per_tick"] == 0
    assert s["deadline_misses"] == s["drones_with_misses"] == sc.fleet.drones
    assert s["max_miss_delay_s"] == pytest.approx(sc.duration - 2 * sc.channel.sample_rate ** -1)
    assert s["safety_violations"] > 0 and s["violation_time_s"] > 0
    report = (tmp_path / "report.md").read_text()
    assert "cannot carry one sample in a tick" in report
    assert f"**{s['deadline_misses']} deadline miss(es)**" in report
    assert f"{s['safety_violations']} safety violation(s)" in report


def test_overloaded_channel_keeps_serving_and_counts_late_samples():
    """Room for a few samples per tick: every drone is still served now and then, the
    misses are counted with their delays, and the queueing delays show the wait. (With the
    traffic of "exact" commands, for which the channel's figures were tuned: "plan" frames
    leave more of a starved tick unused.)"""
    s = run(channel__bitrate=2e5, duration=4.0, channel__commands="exact")
    assert 0 < s["samples_per_tick"] < 30
    assert s["deadline_misses"] > 0 and s["drones_with_misses"] == 30
    assert s["queue_delay_s"]["p95"] > 0.1 and s["utilisation_mean"] > 0.85


@pytest.mark.parametrize("kind", ["edf", "stagger", "tdma", "round-robin", "fifo"])
def test_every_scheduler_respects_the_capacity(kind):
    """Under overload no tick carries more than its airtime (apart from a backlog of
    frames that answer no sample, which blocks new grants)."""
    sc = shared(channel__bitrate=6e5, scheduler__kind=kind, duration=2.0)
    eng = Engine(sc)
    s = summary(eng.run())
    util = eng.chan.utilisation
    assert util.max() <= 1.0 + 1e-9
    assert s["deadline_misses"] > 0
    assert s["airtime_s"] <= sc.duration * (1 + 1e-9)


def test_tdma_serves_each_drone_only_in_its_slot():
    """Drone d is only sampled in ticks d // slots (mod frame); every drone gets samples.
    (Frames that answer no sample, such as the plan commands of the drones waiting for
    their slot, go first and can crowd a slot out.)"""
    grants = []
    sc = shared(channel__bitrate=360_000.0, scheduler__kind="tdma", duration=2.0, policy__kind="continuous")
    eng = Engine(sc, observers=[lambda v: grants.append((v.clock.tick, v.grants.granted.copy()))])
    s = summary(eng.run())
    tdma = eng.scheduler
    assert 1 < tdma.slots < 30 and tdma.frame == -(-30 // tdma.slots)
    assert s["deadline_misses"] > 0  # continuous feedback needs every drone at every tick
    served = np.zeros(30, dtype=int)
    for tick, ids in grants:
        assert np.all(ids // tdma.slots == tick % tdma.frame), (tick, ids)
        served[ids] += 1
    assert served.min() >= 1 and served.sum() > len(grants)


def test_lost_frames_in_tlog_and_summary(tmp_path):
    """Lost frames are charged airtime, missing from the tlog, and mavloss counts them."""
    sc = shared(channel__loss=0.05, duration=3.0, fleet__drones=6)
    tlog = tmp_path / "lossy.tlog"
    r = simulate(sc, tlog_path=tlog)
    s = summary(r)
    assert s["lost_frames"] > 0 and s["lost_by_type"]["LOCAL_POSITION_NED"] > 0
    assert s["lost_by_type"]["SET_POSITION_TARGET_LOCAL_NED"] > 0
    from fleet_sim.mavlink import read_tlog

    records = read_tlog(tlog)
    assert len(records) == s["messages"]
    assert sum(rec.length for rec in records) == s["bytes"]
    tool = shutil.which("mavloss.py")
    if tool is not None:
        proc = subprocess.run([sys.executable, tool, str(tlog)], capture_output=True, text=True,
                              env={"MAVLINK20": "1", "PATH": ""})
        assert proc.returncode == 0, proc.stderr
        unseen = _losses_after_last_frame(records, r)  # mavloss sees a loss only by a later frame
        assert 0 <= unseen < s["lost_frames"]
        assert f" {s['lost_frames'] - unseen} lost " in proc.stdout, proc.stdout


def _losses_after_last_frame(records, result) -> int:
    """Lost frames that mavloss cannot see: those that no later frame of their system
    follows in the tlog, and those before its first logged frame (a drone loses only
    telemetry, the ground station only commands): the frames each system sent minus the
    sequence count from its first logged frame to its last."""
    from fleet_sim.mavlink import GCS_SYSTEM_ID

    frames: dict[int, list] = {}
    for rec in records:
        frames.setdefault(rec.src_system, []).append(rec)
    unseen = 0
    for system, recs in frames.items():
        wraps = sum(b.seq < a.seq for a, b in zip(recs, recs[1:]))
        counted = 256 * wraps + recs[-1].seq - recs[0].seq + 1  # frames sent from the first logged one to the last
        if system == GCS_SYSTEM_ID:
            lost = result.lost["SET_POSITION_TARGET_LOCAL_NED"]
        else:
            telemetry = sum(rec.msg_type == "LOCAL_POSITION_NED" for rec in recs)
            lost = int(result.per_drone["samples"][system - 1]) - telemetry
        unseen += len(recs) + lost - counted
    return unseen


def test_radio_energy_follows_airtime():
    """Each drone is charged tx power for what it sends and rx power for what it is sent."""
    sc = shared(duration=2.0)
    r = Engine(sc).run()
    s = summary(r)
    pd_ = r.per_drone
    expected = sc.energy.tx_power * pd_["tx_airtime"] + sc.energy.rx_power * pd_["rx_airtime"]
    np.testing.assert_allclose(pd_["energy"], expected)
    assert s["energy_j"] == pytest.approx(expected.sum())
    # the drones' own airtime is the whole airtime but the ground station's broadcast heartbeats
    gcs_heartbeat = s["messages_by_type"]["HEARTBEAT"] / (sc.fleet.drones + 1) * 21 * 8 / sc.channel.bitrate
    assert (pd_["tx_airtime"].sum() + pd_["rx_airtime"].sum()) <= s["airtime_s"] * (1 + 1e-9)
    assert (pd_["tx_airtime"].sum() + pd_["rx_airtime"].sum()) >= s["airtime_s"] - 2 * gcs_heartbeat
    parts = sum(s["airtime_by_type_s"].values())
    assert parts == pytest.approx(s["airtime_s"])


def test_packing_saves_overhead():
    """Frames packed into radio packets cost less airtime than one packet per frame."""
    packed = run(duration=2.0, channel__bitrate=1e8)  # room for all: the same frames either way
    single = run(duration=2.0, channel__bitrate=1e8, channel__packing=False)
    assert packed["messages"] == single["messages"]
    assert packed["airtime_by_type_s"]["radio packet overhead"] < single["airtime_by_type_s"]["radio packet overhead"]
    assert single["airtime_by_type_s"]["radio packet overhead"] == pytest.approx(
        single["messages"] * 12 * 8 / 1e8)


def test_same_seed_same_numbers_with_loss():
    """Frame loss is drawn from the scenario seed: repeatable, and another seed differs."""
    a = run(channel__loss=0.02, duration=2.0)
    b = run(channel__loss=0.02, duration=2.0)
    c = run(channel__loss=0.02, duration=2.0, seed=99)
    assert a == b
    assert a["lost_frames"] != c["lost_frames"] or a["messages"] != c["messages"]


def test_deadline_is_the_last_tick_within_the_slack():
    """A link that switches on between two ticks must be served at the first tick
    after it (its sample is due within one period); after a good sample, one period
    later (plus the lost-frame slack)."""
    from fleet_sim.phases import deadline_of as _deadline

    Ts = 0.02
    got = _deadline(np.array([0.013, 0.02, 0.0]), np.array([-np.inf, -np.inf, 0.04]), Ts, Ts)
    np.testing.assert_allclose(got, [0.02, 0.04, 0.06])
    np.testing.assert_allclose(_deadline(np.array([0.013]), np.array([-np.inf]), 2 * Ts, Ts), [0.04])


def test_only_drones_with_an_axis_on_are_sampled():
    """Every granted sample is planned for: a drone whose axes all arrived (a plan that
    took effect at this tick) no longer asks for one."""
    granted, planned = [], []
    eng = Engine(shared(duration=2.0, channel__bitrate=1e12),
                 observers=[lambda v: granted.append(set(v.grants.granted.tolist()))])
    plan = eng.plan_axes

    def record_plan(rows, x):
        planned.append(set(eng.drone_of[rows].tolist()))
        return plan(rows, x)
    eng.plan_axes = record_plan
    eng.run()
    granted = [g for g in granted if g]  # a tick without a grant plans nothing
    assert len(granted) == len(planned) > 0 and granted == planned


@pytest.mark.parametrize("change, key, fragment", [
    ({"scheduler.kind": "tdma", "scheduler.lookahead": 0.1}, "scheduler.lookahead", "unknown key"),
    ({"scheduler.kind": "edf", "scheduler.early_wake": False, "scheduler.lookahead": 0.1}, "scheduler.lookahead",
     "early_wake = true"),
    ({"scheduler.early_wake": True}, "scheduler.early_wake", "unknown key"),  # stagger always wakes early
    ({"channel.packing": False, "channel.max_packet": 100}, "channel.max_packet", "packing = true"),
    ({"channel.sample_rate": 250, "channel.latency": 0.002}, "channel.latency", "whole steps"),
    ({"channel.sample_rate": 220, "channel.latency": 0.00225}, "channel.sample_rate", "nearest valid rates"),
    ({"channel.latency": 0.01}, "channel.latency", "leave airtime"),
    ({"channel.max_packet": 0}, "channel.max_packet", ">= 1"),
    ({"channel.packet_overhead": -1}, "channel.packet_overhead", ">= 0"),
])
def test_bad_channel_settings(change, key, fragment):
    with pytest.raises(InputError) as err:
        load_scenario(SHARED, change)
    assert err.value.key == key and fragment in err.value.message


# ----------------------------------------------------------------------------
# The staggering scheduler
# ----------------------------------------------------------------------------
KEPT_LIKE = {"duration": 4.0, "fleet.drones": 20, "axes.north.dmax": 1.0, "axes.east.dmax": 1.0,
             "wind": {"model": "uniform", "bound": 3.0, "hold": 0.1}, "policy.lost_frames": 0, "seed": 12}
"""20 of the example's drones at 50 Hz in uniform wind within dmax (drag 0.3 x 3 m/s < 1.0 m/s^2),
no slack: every drone that is on needs a sample at every tick."""


def test_stagger_levels_the_drones_on_where_edf_misses():
    """At 800 kbit/s (about twice the fleet's air load) the drones' phases,
    all begun together, stay bunched under edf and its bursts miss deadlines; the
    staggering scheduler wakes drones early into free ticks, fewer drones are on at
    once and hardly any sample is late. No safety violation either way."""
    edf = summary(Engine(load_scenario(SHARED, {**KEPT_LIKE, "channel.bitrate": 8e5, "scheduler.kind": "edf"})).run())
    stagger = summary(Engine(load_scenario(SHARED, {**KEPT_LIKE, "channel.bitrate": 8e5})).run())
    assert stagger["scheduler"] == "stagger"
    assert edf["deadline_misses"] > 20 * max(stagger["deadline_misses"], 1)
    assert stagger["early_wakes"] > 0 and stagger["drones_on_p99"] < edf["drones_on_p99"]
    assert stagger["link_duty"] < 1.1 * edf["link_duty"]  # waking early costs little time on
    assert edf["safety_violations"] == stagger["safety_violations"] == 0


def test_stagger_serves_deadlines_first_and_wakes_only_running_off_phases(monkeypatch):
    """Through a run on a tight channel, at every tick: the grant fits; the drones that
    ask are served earliest deadline first, and one whose deadline is now goes without a
    sample only when it would not fit and nobody was woken early; the drones woken early
    had their link off and their off-phase running. The same run gives the same numbers."""
    from fleet_sim.scheduler import Stagger

    grant = Stagger.grant
    ticks = {"checked": 0, "early": 0}

    def checked(self, req, fit):
        granted = grant(self, req, fit)
        assert fit(granted) == granted.size
        asking = np.flatnonzero(req.want)
        order = asking[np.lexsort((asking, req.deadline[asking]))]
        served = granted[req.want[granted]]
        assert np.array_equal(served, order[: served.size])
        early = granted[~req.want[granted]]
        assert (np.isfinite(req.wake_at[early]) & (req.wake_at[early] > req.t)).all()
        due = np.setdiff1d(asking[req.deadline[asking] <= req.t + 1e-9], served)
        if due.size:
            assert not early.size and fit(np.append(served, due[0])) == served.size
        ticks["checked"] += 1
        ticks["early"] += early.size
        return granted

    monkeypatch.setattr(Stagger, "grant", checked)
    sc = load_scenario(SHARED, {**KEPT_LIKE, "channel.bitrate": 9e5, "duration": 2.0})
    first = summary(Engine(sc).run())
    assert ticks["checked"] == 100 and ticks["early"] == first["early_wakes"] > 0
    again = summary(Engine(sc).run())
    assert first == again


def test_stagger_is_the_default_on_a_constrained_channel():
    from fleet_sim.scenario import parse_scenario

    data = dict(shared().source)
    data.pop("scheduler")
    spec = parse_scenario(data, file="no-scheduler").scheduler
    assert spec.kind == "stagger" and spec.early_wake


def test_stagger_wakes_nobody_early_on_a_roomy_channel():
    """With room for every drone in every tick there is no burst to spread: no early
    wake-up, so the reference runs of ``size`` measure the policy's own duty."""
    s = summary(Engine(load_scenario(SHARED, {**KEPT_LIKE, "channel.bitrate": 1e12})).run())
    assert s["early_wakes"] == 0 and s["deadline_misses"] == 0


def test_occupancy_in_the_summary():
    """Per tick: drones on (after the early wake-ups) and samples granted, as mean, p99
    and peak; a sample only for a drone that is on, so never more samples than drones
    on; null on an unconstrained channel."""
    eng = Engine(shared(duration=2.0, channel__bitrate=1.2e6))
    s = summary(eng.run())
    on, granted = eng.chan.drones_on, eng.chan.granted
    assert on.size == granted.size == 100 and (granted <= on).all()
    assert s["drones_on_mean"] == pytest.approx(on.mean()) and s["drones_on_peak"] == on.max() == 30
    assert s["samples_granted_peak"] == granted.max() and s["samples_granted_mean"] == pytest.approx(granted.mean())
    assert np.count_nonzero(on > s["drones_on_p99"]) <= 1 and np.count_nonzero(on >= s["drones_on_p99"]) >= 1
    free = summary(Engine(load_scenario(ROOT / "scenarios" / "fleet-10.toml", {"duration": 1.0})).run())
    assert free["drones_on_mean"] is None and free["samples_granted_p99"] is None
