"""``[channel] switching``: who switches a drone's link on and off.

``"commanded"`` (the default): the ground station sends a COMMAND_LONG at every switch
and the drone answers with a COMMAND_ACK. ``"onboard"``: the drone switches its own
telemetry stream where its link policy decides (the end of an off-time, a final plan
received), and only a wake-up that the ground station chooses (a scheduler's early
wake-up) costs the two frames. The control, and so every phase and state, is the same.
"""

from __future__ import annotations

import numpy as np
import pytest

from conftest import shared_scenario, unconstrained
from fleet_sim import mavlink
from fleet_sim.engine import Engine
from fleet_sim.errors import InputError
from fleet_sim.metrics import summary

SWITCH = ("COMMAND_LONG", "COMMAND_ACK")


def free(**overrides):
    """The example fleet on an unconstrained channel (no bitrate, no scheduler)."""
    return unconstrained(shared_scenario(1.5, **overrides))


def _traffic_free(s: dict) -> dict:
    """A summary without what the switching setting changes: frames, bytes, airtime, energy."""
    return {k: v for k, v in s.items() if k not in ("switching", "messages", "bytes", "messages_by_type",
                                                    "bytes_by_type", "offered_load_bps", "bits_per_sample",
                                                    "wall_time_s", "axis_steps_per_s")}


@pytest.mark.parametrize("fused", [True, False])
def test_onboard_switching_sends_no_switch_frame_and_changes_no_phase(fused):
    """Unconstrained: nobody wakes a drone early, so no COMMAND_LONG and no COMMAND_ACK at all;
    every interval, axis and drone record is that of the commanded run, and the saving is
    exactly the switch frames of the commanded run."""
    a = Engine(free(channel__switching="commanded"), fused=fused).run()
    b = Engine(free(channel__switching="onboard"), fused=fused).run()
    sa, sb = summary(a), summary(b)
    assert sa["switching"] == "commanded" and sb["switching"] == "onboard"
    frames_a, frames_b = sa["messages_by_type"], sb["messages_by_type"]
    assert frames_a["COMMAND_LONG"] == frames_a["COMMAND_ACK"] > 0
    assert frames_b.get("COMMAND_LONG", 0) == frames_b.get("COMMAND_ACK", 0) == 0
    assert a.intervals.equals(b.intervals)
    assert _traffic_free(sa) == _traffic_free(sb)
    saved = sum(sa["bytes_by_type"][k] for k in SWITCH)
    assert sa["bytes"] - sb["bytes"] == saved
    samples = sa["messages_by_type"]["LOCAL_POSITION_NED"]
    assert sa["bits_per_sample"] - sb["bits_per_sample"] == pytest.approx(8 * saved / samples, rel=1e-12)


def test_the_compiled_pass_equals_tick_by_tick_with_onboard_switching():
    sc = free(channel__switching="onboard", fleet__start="staggered")
    a, b = Engine(sc).run(), Engine(sc, fused=False).run()
    assert summary(a) == summary(b)
    assert a.intervals.equals(b.intervals)


def test_on_a_shared_channel_only_early_wake_ups_are_commanded():
    """Staggered on the shared channel: the scheduler wakes drones early; each early wake-up of a
    drone whose link was off costs one COMMAND_LONG and one COMMAND_ACK, nothing else does.
    """
    over = dict(fleet__start="staggered", scheduler__kind="stagger", channel__bitrate=7e5)  # tight: early wakes
    cmd = summary(Engine(shared_scenario(3.0, channel__switching="commanded", **over)).run())
    onb = summary(Engine(shared_scenario(3.0, channel__switching="onboard", **over)).run())
    n_cmd, n_onb = cmd["messages_by_type"]["COMMAND_LONG"], onb["messages_by_type"].get("COMMAND_LONG", 0)
    assert onb["early_wakes"] > 0
    assert 0 < n_onb <= onb["early_wakes"] < n_cmd
    assert onb["messages_by_type"]["COMMAND_ACK"] == n_onb
    assert onb["bits_per_sample"] < cmd["bits_per_sample"]  # (air load: the runs miss different samples)
    assert onb["safety_violations"] == cmd["safety_violations"] == 0


def test_onboard_switching_keeps_the_guarantee_under_the_worst_case_adversary():
    s = summary(Engine(shared_scenario(3.0, channel__switching="onboard", fleet__start="staggered",
                                       wind={"model": "worst-case"})).run())
    assert s["safety_violations"] == 0 and s["deadline_misses"] == 0
    assert s["axes_never_in_S_star"] == 0


def test_the_tlog_holds_a_command_long_only_for_each_commanded_wake_up(tmp_path):
    """The frames written to the tlog are the frames counted: a COMMAND_LONG (with its
    COMMAND_ACK) per commanded wake-up, none at the switches the drones make themselves."""
    from fleet_sim.runner import simulate

    path = tmp_path / "onboard.tlog"
    sc = shared_scenario(2.0, channel__switching="onboard", fleet__start="staggered", channel__bitrate=2.5e5,
                         **{"fleet.drones": 10})
    result = simulate(sc, tlog_path=path)
    names = [r.msg_type for r in mavlink.read_tlog(path)]
    s = summary(result)
    assert names.count("COMMAND_LONG") == s["messages_by_type"].get("COMMAND_LONG", 0) <= s["early_wakes"]
    assert names.count("COMMAND_ACK") == names.count("COMMAND_LONG")
    assert names.count("LOCAL_POSITION_NED") == s["messages_by_type"]["LOCAL_POSITION_NED"] > 0


def test_an_unknown_switching_is_refused():
    with pytest.raises(InputError) as info:
        shared_scenario(1.0, channel__switching="sometimes")
    assert info.value.key == "channel.switching"
    assert "one of commanded, onboard" in str(info.value)


@pytest.mark.parametrize("policy", ["continuous", "continuous-linear"])
def test_a_link_on_from_the_start_costs_no_switch_frames(policy):
    """Continuous feedback's links are on from the start and never switch: not one
    COMMAND_LONG or COMMAND_ACK, with either switching, on a shared channel."""
    for switching in ("commanded", "onboard"):
        s = summary(Engine(shared_scenario(1.0, channel__switching=switching, policy__kind=policy)).run())
        assert s["messages_by_type"].get("COMMAND_LONG", 0) == s["messages_by_type"].get("COMMAND_ACK", 0) == 0
        assert s["messages_by_type"]["LOCAL_POSITION_NED"] > 0


def test_intermittent_links_pay_for_every_switch_but_the_first():
    """Every link on at t = 0 (start together) was switched on before the run; each later
    switch on and each switch off costs a COMMAND_LONG and its ACK: per link-on phase two,
    less one for each phase that began at t = 0 and one for each still on at the end."""
    sc = free(channel__switching="commanded")
    result = Engine(sc).run()
    s = summary(result)
    links = np.array(result.link_intervals)
    from_start = int((links[:, 1] == 0.0).sum())
    to_end = int((links[:, 2] == sc.duration).sum())
    assert from_start == sc.fleet.drones
    frames = s["messages_by_type"]["COMMAND_LONG"]
    assert frames == s["messages_by_type"]["COMMAND_ACK"] == 2 * len(links) - from_start - to_end > 0
