"""``[fleet] start = "staggered"``: the first off-phases of a fleet at the origin spread over
one off-time, safely; refused where it would have no effect."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import shared_scenario, unconstrained
from fleet_sim.engine import Engine
from fleet_sim.errors import InputError
from fleet_sim.metrics import summary


def _first_phases(result):
    iv = result.intervals
    return iv.sort_values("start").groupby(["drone", "axis"], sort=True).first()


@pytest.mark.parametrize("k", [1, 8])
def test_a_staggered_start_spreads_the_first_wakes_over_the_off_time_from_the_origin(k):
    """Drone d's first off-phase lasts (d + 1) / D of the longest off-phase from the origin
    itself, longer than the design's t_off (which holds from anywhere in the arrival set E,
    and shrinks with longer final plans) and the same for any k."""
    sc = shared_scenario(1.0, fleet__start="staggered", **{f"axes.{a}.arrival_samples": k for a in ("north", "east")})
    D = sc.fleet.drones
    first = _first_phases(Engine(sc).run())
    assert (first["phase"] == "off").all() and (first["start"] == 0.0).all()
    for axis, spec in sc.axes.items():
        longest = spec.design.t_off_origin
        assert longest > spec.design.t_off
        ends = first.xs(axis, level="axis")["end"].to_numpy()
        # each first off-phase ends when its timer does, or at the tick after (the fleet-wide grid)
        planned = longest * (np.arange(D) + 1) / D
        assert np.all(ends >= planned - 1e-12) and np.all(ends <= planned + sc.timing.Ts + 1e-12)


def test_the_off_time_from_the_origin_is_tight_under_the_worst_case_disturbance():
    """A_D(t_off_origin + reaction) touches S*_used: inside it at the design's value, outside a
    little later (support functions in closed form, maximised over directions apart from the
    design's own search)."""
    from fleet_sim.margins import _gap

    d = shared_scenario(1.0).axes["north"].design
    reaction = d.t_contact - d.t_off
    t = d.t_off_origin + reaction
    assert _gap(d, t, d.t_max_used)[0] == pytest.approx(0.0, abs=1e-9)
    assert _gap(d, 0.999 * t, d.t_max_used)[0] < 0 < _gap(d, 1.001 * t, d.t_max_used)[0]


def test_together_every_link_is_on_at_the_start():
    first = _first_phases(Engine(shared_scenario(1.0)).run())
    assert (first["phase"] == "on").all() and (first["start"] == 0.0).all()


def test_a_staggered_start_has_no_first_burst_and_stays_safe():
    """All 30 drones ask at t = 0 when they start together; staggered, the first tick
    carries a sample of only the drones whose first off-phase ends within it. Under the
    worst-case adversary the state never leaves W."""
    together = Engine(shared_scenario(1.0)).run()
    staggered = Engine(shared_scenario(1.0, fleet__start="staggered")).run()
    assert together.channel["drones_on"][0] == 30
    assert staggered.channel["drones_on"][0] <= 2
    for k in (1, 8):
        worst = summary(Engine(shared_scenario(3.0, fleet__start="staggered", wind={"model": "worst-case"},
                                               **{f"axes.{a}.arrival_samples": k for a in ("north", "east")})).run())
        assert worst["safety_violations"] == 0 and worst["deadline_misses"] == 0
        assert worst["max_gauge"] <= 1.0


def test_the_compiled_pass_equals_tick_by_tick_with_a_staggered_start():
    sc = unconstrained(shared_scenario(1.0, fleet__start="staggered"))
    a, b = Engine(sc).run(), Engine(sc, fused=False).run()
    assert _first_phases(a)["phase"].eq("off").all()
    assert summary(a) == summary(b)
    assert a.intervals.equals(b.intervals)


@pytest.mark.parametrize("overrides, words", [
    ({"policy.kind": "continuous"}, "policy 'continuous' has none"),
    ({"fleet.initial_state": {"north": "random", "east": "random"}}, "no axis of the fleet starts there"),
    ({"fleet.start": "later"}, "later"),
])
def test_a_start_without_effect_or_unknown_is_refused(overrides, words):
    with pytest.raises(InputError) as info:
        shared_scenario(1.0, **{"fleet__start": "staggered",
                                **{k.replace(".", "__"): v for k, v in overrides.items()}})
    assert info.value.key == "fleet.start" and words in str(info.value)


def test_the_other_policies_of_compare_start_together():
    from fleet_sim.compare import policy_overrides

    base = shared_scenario(1.0, fleet__start="staggered")
    assert policy_overrides(base, "continuous")["fleet.start"] == "together"
    assert "fleet.start" not in policy_overrides(base, "intermittent")
