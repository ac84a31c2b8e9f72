"""The fused pass (independent drones, many ticks in one compiled call) gives exactly the
results of the tick-by-tick phases, and the phases can be driven and observed one by one."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fleet_sim import phases
from fleet_sim.engine import Engine
from fleet_sim.metrics import summary
from fleet_sim.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
FLEET = ROOT / "scenarios" / "fleet-10.toml"

CASES = {
    "intermittent, Dryden": (FLEET, {"duration": 2.0}),
    "continuous": (FLEET, {"duration": 1.0, "policy.kind": "continuous"}),
    "periodic": (FLEET, {"duration": 2.0, "policy.kind": "periodic", "policy.on_time": 0.3, "policy.off_time": 0.2}),
    "event-triggered": (FLEET, {"duration": 2.0, "policy.kind": "event-triggered"}),
    "latency (a command a tick later)": (FLEET, {"duration": 2.0, "channel.latency": 0.002}),
    "worst-case adversary": (FLEET, {"duration": 1.0, "wind": {"model": "worst-case"}, "channel.sample_rate": 250.0}),
    "axes apart": (FLEET, {"duration": 2.0, "policy.wake_together": False}),
    "paper example": (ROOT / "scenarios" / "paper-example.toml", {"duration": 0.3}),
}


def _same(a, b) -> None:
    sa, sb = summary(a), summary(b)
    assert sa == sb
    assert a.intervals.equals(b.intervals)
    assert a.link_intervals == b.link_intervals
    np.testing.assert_array_equal(a.gauge_hist, b.gauge_hist)
    for row in a.trajectories:
        np.testing.assert_array_equal(a.trajectories[row], b.trajectories[row])
    for key in ("u", "d", "on"):
        np.testing.assert_array_equal(a.inputs[key], b.inputs[key])


@pytest.mark.parametrize("case", CASES)
def test_fused_pass_equals_the_tick_phases(case):
    """Summary, interval table, link intervals, gauge histogram and recorded time series
    are bit-identical whichever way the ticks run."""
    path, overrides = CASES[case]
    sc = load_scenario(path, overrides)
    tick, fused = Engine(sc, fused=False), Engine(sc)
    assert fused.fused and not tick.fused
    _same(tick.run(), fused.run())


def test_fused_pass_with_many_drones_in_threads():
    """Enough drones for the threaded build and several drone blocks: still the same."""
    sc = load_scenario(ROOT / "scenarios" / "fleet-1000.toml", {"duration": 0.2, "fleet.drones": 150})
    _same(Engine(sc, fused=False).run(), Engine(sc).run())


def test_a_shared_channel_runs_tick_by_tick():
    """Drones that share a channel (or lose frames, or write a tlog) are coupled: no fused pass."""
    shared = load_scenario(ROOT / "scenarios" / "fleet-30-shared.toml", {"duration": 0.2})
    lossy = load_scenario(FLEET, {"duration": 0.2, "channel.loss": 0.01})
    assert not Engine(shared).fused and not Engine(lossy).fused
    assert not Engine(load_scenario(FLEET, {"duration": 0.2}), tlog=object()).fused


def test_observers_see_every_tick_in_order():
    """An observer sees each tick once, in time order, with the state after it."""
    sc = load_scenario(FLEET, {"duration": 0.5})
    for fused in (False, True):
        seen = []
        eng = Engine(sc, fused=fused, observers=[lambda v: seen.append((v.clock.tick, v.clock.t1,
                                                                        v.state.xi.copy()))])
        eng.run()
        assert [s[0] for s in seen] == list(range(len(seen)))
        assert seen[-1][1] == pytest.approx(sc.duration)
        np.testing.assert_array_equal(seen[-1][2], eng.st.xi)


def test_the_phases_can_be_run_one_by_one():
    """Driving the named phases by hand for every tick gives the engine's own run."""
    sc = load_scenario(FLEET, {"duration": 0.6, "channel.latency": 0.002})
    whole = Engine(sc, fused=False).run()
    eng = Engine(sc, fused=False)
    ticks = []

    def tick(clock):
        ticks.append(clock)
        phases.wake_and_sleep(eng, clock)
        previous = phases.apply_commands(eng, clock)
        grants = phases.schedule(eng, clock)
        phases.plan(eng, clock, grants, previous)
        phases.track_deadlines(eng, clock, grants)
        phases.integrate(eng, clock)
        eng.ledger.after_tick(clock.t0, clock.t1, eng.Ts)

    eng.tick = tick
    by_hand = eng.run()
    assert len(ticks) == round(sc.duration * sc.channel.sample_rate)
    _same(whole, by_hand)


def test_large_interval_tables_go_to_parquet(tmp_path, monkeypatch):
    """Beyond CSV_ROWS phases the interval table is Parquet (the report says so), the same
    rows as the CSV; a form asked for is written whatever the size, and no stale twin stays."""
    import pandas as pd

    from fleet_sim import outputs
    from fleet_sim.runner import write_outputs

    result = Engine(load_scenario(FLEET, {"duration": 2.0})).run()
    rows = len(result.intervals)
    write_outputs(result, tmp_path / "small")
    assert (tmp_path / "small" / "intervals.csv").exists()
    monkeypatch.setattr(outputs, "CSV_ROWS", rows - 1)
    s = write_outputs(result, tmp_path / "small")
    assert s["intervals_file"] == "intervals.parquet" and not (tmp_path / "small" / "intervals.csv").exists()
    back = pd.read_parquet(tmp_path / "small" / "intervals.parquet")
    assert isinstance(back["axis"].dtype, pd.CategoricalDtype)  # the repeated strings stored once
    text = {"axis": str, "phase": str}
    pd.testing.assert_frame_equal(back.astype(text), result.intervals.astype(text))
    assert "intervals.parquet" in (tmp_path / "small" / "report.md").read_text()
    write_outputs(result, tmp_path / "small", intervals="csv")
    assert not (tmp_path / "small" / "intervals.parquet").exists()
    pd.testing.assert_frame_equal(pd.read_csv(tmp_path / "small" / "intervals.csv").astype(text),
                                  result.intervals.astype(text))


def test_a_small_fleet_gives_every_thread_work():
    """Drone blocks shrink for a small fleet (about four per thread) and never exceed
    ``BLOCK``: 10 drones on one block of 16 ran on one core."""
    from fleet_sim.fused import BLOCK, block_size

    for drones, threads in [(10, 2), (30, 2), (100, 4), (7, 2), (1, 8)]:
        block = block_size(drones, threads)
        assert 1 <= block <= BLOCK
        assert -(-drones // block) >= min(drones, 4 * threads)
    assert block_size(2000, 2) == BLOCK
