"""Scheduler and channel properties on random demands (hypothesis)."""

from __future__ import annotations

import itertools
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from conftest import examples

from fleet_sim.channel import Channel
from fleet_sim.scheduler import EDF, FIFO, TDMA, Requests, RoundRobin, Scheduler, Stagger, _cycles, _cycles_total
from fleet_sim.scenario import SCHEDULERS

KINDS = ["edf", "edf-early", "stagger", "stagger-slack", "tdma", "round-robin", "fifo"]
EARLY = {"edf-early", "stagger", "stagger-slack"}
"""The schedulers that wake drones early."""
DEADLINES = ["edf", "edf-early", "stagger", "stagger-slack"]
"""The schedulers that grant the earliest deadlines first."""


def make(kind: str, drones: int) -> Scheduler:
    """A scheduler of ``kind`` for ``drones`` drones, ticks of 1 s."""
    return {"edf": lambda: EDF(early_wake=False), "edf-early": lambda: EDF(early_wake=True, lookahead=1.0),
            "stagger": lambda: Stagger(drones, 1.0, on_time=2.0),
            "stagger-slack": lambda: Stagger(drones, 1.0, slack=2, on_time=3.0),
            "tdma": lambda: TDMA(drones, max(1, drones // 3)), "round-robin": lambda: RoundRobin(drones),
            "fifo": FIFO}[kind]()


def test_every_scheduler_of_a_scenario_is_tested():
    assert {k.split("-")[0] if k != "round-robin" else k for k in KINDS} == set(SCHEDULERS)


def may_wake_early(req: Requests) -> np.ndarray:
    """Drones that a scheduler may switch on early: link off, off-phase running."""
    return ~req.want & np.isfinite(req.wake_at) & (req.wake_at > req.t)


@st.composite
def demands(draw):
    D = draw(st.integers(1, 12))
    want = np.array(draw(st.lists(st.booleans(), min_size=D, max_size=D)))
    deadline = np.array(draw(st.lists(st.floats(0, 5), min_size=D, max_size=D)))
    since = np.array(draw(st.lists(st.floats(-3, 0), min_size=D, max_size=D)))
    wake = np.array(draw(st.lists(st.floats(0, 3), min_size=D, max_size=D)))
    tick = draw(st.integers(0, 20))
    capacity = draw(st.integers(0, D + 2))
    req = Requests(float(tick), tick, want, np.where(want, deadline, np.inf), np.where(want, since, np.inf),
                   np.where(want, np.inf, wake))
    return D, req, capacity


@settings(max_examples=examples(300), deadline=None)
@given(demands(), st.sampled_from(KINDS))
def test_grants_are_unique_eligible_and_within_capacity(demand, kind):
    """No slot granted twice, no drone beyond capacity, only drones that ask (or, for
    edf's early wake-up, whose off-phase ends within the look-ahead; for stagger's,
    whose off-phase is running), and the grant is the prefix ``fit`` accepted."""
    D, req, capacity = demand
    sched = make(kind, D)
    assert isinstance(sched, Scheduler)
    asked = []

    def fit(order):
        asked.append(np.array(order))
        return min(len(order), capacity)

    granted = sched.grant(req, fit)
    assert granted.dtype.kind == "i"
    assert len(set(granted.tolist())) == granted.size
    assert granted.size <= capacity
    eligible = req.want.copy()
    if kind == "edf-early":
        eligible |= ~req.want & (req.wake_at <= req.t + 1.0)
    if kind.startswith("stagger"):
        eligible = req.want | may_wake_early(req)
    assert eligible[granted].all()
    if granted.size:
        assert any(np.array_equal(granted, order[: granted.size]) for order in asked)
    if kind in ("edf", "round-robin", "fifo"):  # work-conserving: they fill what fits
        assert granted.size == min(capacity, int(req.want.sum()))
    if kind in ("stagger", "stagger-slack"):  # the same, and maybe early wake-ups after
        assert granted.size >= min(capacity, int(req.want.sum()))
    if kind in EARLY and granted.size > req.want.sum():  # woke drones early only with room left
        assert req.want[granted[: int(req.want.sum())]].all()


def edf_misses(release, deadline, capacity) -> int:
    """Jobs (one per drone) released at tick ``release`` and due by tick ``deadline``,
    ``capacity`` samples per tick, under edf: how many end up late."""
    return misses("edf", release, deadline, capacity)


def misses(kind: str, release, deadline, capacity) -> int:
    """The same under the scheduler ``kind``; a drone granted before its release (woken
    early, at the end of its off-phase ``release``) has its job done."""
    n = len(release)
    served = np.zeros(n, dtype=bool)
    sched = make(kind, n)
    late = 0
    for t in range(max(deadline) + 1):
        pending = (release <= t) & ~served
        off = (release > t) & ~served
        req = Requests(float(t), t, pending, np.where(pending, deadline.astype(float), np.inf),
                       np.where(pending, release.astype(float), np.inf), np.where(off, release.astype(float), np.inf))
        granted = sched.grant(req, lambda order: min(len(order), capacity))
        assert (pending | off)[granted].all()
        served[granted] = True
        late += int(np.count_nonzero(pending & ~served & (deadline == t)))
    return late


def feasible(release, deadline, capacity) -> bool:
    """Exhaustive search: can every job get a tick in [release, deadline], at most
    ``capacity`` per tick?"""
    choices = [range(r, d + 1) for r, d in zip(release, deadline)]
    for ticks in itertools.product(*choices):
        if max(np.bincount(ticks)) <= capacity:
            return True
    return False


JOBS = st.integers(1, 6).flatmap(lambda n: st.tuples(
    st.lists(st.integers(0, 3), min_size=n, max_size=n),
    st.lists(st.integers(0, 3), min_size=n, max_size=n),
    st.integers(1, 2)))
"""Small job sets: release ticks, slacks, samples per tick."""


@settings(max_examples=examples(400), deadline=None)
@given(JOBS)
def test_edf_never_misses_when_the_demand_fits(case):
    """Whenever some schedule meets every deadline (exhaustive search), edf does too."""
    rel, slack, capacity = case
    release = np.array(rel)
    deadline = release + np.array(slack)
    if feasible(release, deadline, capacity):
        assert edf_misses(release, deadline, capacity) == 0
    else:
        assert edf_misses(release, deadline, capacity) > 0  # nothing can meet them all


@settings(max_examples=examples(300), deadline=None)
@given(JOBS, st.sampled_from(DEADLINES))
def test_deadline_first_schedulers_never_miss_when_the_demand_fits(case, kind):
    """Whenever some schedule meets every deadline (exhaustive search), every scheduler
    that grants the earliest deadlines first does too, early wake-ups included: they
    only take what is left once every drone that asks has its sample."""
    rel, slack, capacity = case
    release = np.array(rel)
    deadline = release + np.array(slack)
    if feasible(release, deadline, capacity):
        assert misses(kind, release, deadline, capacity) == 0


@st.composite
def fleets(draw):
    """A small fleet going round its on/off cycles for some ticks (1 s each): per drone
    the ticks it stays on once woken and the ticks it is off, the tick its first
    off-phase ends, and the samples each tick carries."""
    D = draw(st.integers(1, 10))
    ticks = draw(st.integers(5, 40))
    ints = lambda lo, hi, n: draw(st.lists(st.integers(lo, hi), min_size=n, max_size=n))  # noqa: E731
    return (D, ints(1, 6, D), ints(1, 8, D), ints(1, 8, D), ints(0, D + 1, ticks), draw(st.integers(1, 2)))


def go_round(kind: str, fleet, checks=None, sched=None, stays=0):
    """Run ``fleet`` (from :func:`fleets`) tick by tick under ``kind`` (or the scheduler
    ``sched``); returns every grant, the drones on at each tick and the deadline misses.
    ``checks(req, granted, cap)`` sees each tick. The drones' plans arrive ``stays`` ticks
    before they go off."""
    D, on_len, off_len, first_off, capacity, slack = fleet
    if sched is None:
        sched = make(kind, D) if kind != "stagger-slack" else Stagger(D, 1.0, slack=slack, on_time=3.0)
    on = np.zeros(D, dtype=bool)
    began = np.zeros(D)  # tick the on-phase began
    link_start = np.full(D, -np.inf)
    last_ok = np.full(D, -np.inf)
    off_until = np.array(first_off, dtype=float) - 0.5  # off-phases end between ticks
    grants, occupancy, late = [], [], 0
    for t, cap in enumerate(capacity):
        woke = ~on & (off_until <= t)
        on[woke], began[woke], link_start[woke], last_ok[woke] = True, t, off_until[woke], -np.inf
        deadline = np.where(on, np.floor(np.maximum(link_start, last_ok) + slack + 1e-9), np.inf)
        due = np.where(on, np.maximum(np.ceil(link_start - 1e-9), last_ok + 1), np.inf)
        req = Requests(float(t), t, on.copy(), deadline, due, np.where(on, np.inf, off_until),
                       np.where(on, began + np.array(on_len) - stays, -np.inf))
        granted = sched.grant(req, lambda order: min(len(order), cap))
        if checks is not None:
            checks(req, granted, cap)
        early = granted[~on[granted]]
        on[early], began[early], link_start[early] = True, t, t
        last_ok[granted] = t
        late += int(np.count_nonzero(on & (deadline <= t) & (last_ok < t)))
        grants.append(granted.tolist())
        occupancy.append(int(on.sum()))
        done = on & (t + 1 - began >= np.array(on_len))  # the plan arrives within the tick
        on[done] = False
        off_until[done] = t + 0.5 + np.array(off_len)[done]
    return grants, occupancy, late


@settings(max_examples=examples(150), deadline=None)
@given(fleets(), st.sampled_from(["stagger", "stagger-slack", "edf-early"]))
def test_early_wakes_keep_the_deadlines_first_and_fit(fleet, kind):
    """Tick by tick through on/off cycles: a grant fits and holds no drone twice; the
    drones that ask are served in deadline order, and a drone whose deadline is now goes
    without a sample only in a full tick without early wake-ups; a drone is woken early
    only when its link is off and its off-phase running, and only after every drone
    that asks has its sample. The same fleet gives the same grants again."""

    def checks(req, granted, cap):
        assert granted.dtype.kind == "i" and len(set(granted.tolist())) == granted.size <= cap
        asking = np.flatnonzero(req.want)
        order = asking[np.lexsort((asking, req.deadline[asking]))]
        served = granted[req.want[granted]]
        assert np.array_equal(served, order[: served.size])  # earliest deadlines first
        early = granted[~req.want[granted]]
        assert may_wake_early(req)[early].all()
        if early.size:
            assert served.size == asking.size
        if (req.want & (req.deadline <= req.t) & ~np.isin(np.arange(req.want.size), granted)).any():
            assert granted.size == cap and not early.size

    first = go_round(kind, fleet, checks)
    assert go_round(kind, fleet) == first


def test_stagger_spreads_a_synchronised_fleet():
    """Twelve drones whose off-phases all end at tick 8, on for 4 ticks and off for 8,
    through ticks of 8 samples: under edf all twelve come on together, again and again,
    and miss; the staggering scheduler wakes some early into the free ticks before, the
    phases spread and none misses."""
    fleet = (12, [4] * 12, [8] * 12, [8] * 12, [8] * 60, 1)
    _, on_edf, late_edf = go_round("edf", fleet)
    grants, on_stagger, late_stagger = go_round("stagger", fleet)
    assert max(on_edf) == 12 and late_edf > 0
    assert max(on_stagger) <= 8 and late_stagger == 0
    assert sum(len(g) for g in grants[:8]) > 0  # woken before their off-phases ended
    assert np.std(on_stagger[20:]) < 0.5 * np.std(on_edf[20:])


@pytest.mark.parametrize("stays", [0, 3])
def test_stagger_learns_how_long_a_drone_stays_on(stays):
    """Drones whose plans arrive ``stays`` ticks before their links go off (on-phases of
    6-11 ticks, off-phases of 3): after a few cycles the forecast keeps a drone on for
    the ticks until its plans arrive and ``stays`` more, whatever its age, where the
    prior said one more."""
    on_len = [6, 7, 8, 9, 10, 11, 6, 9]
    fleet = (8, on_len, [3] * 8, list(range(1, 9)), [8] * 80, 1)
    sched = Stagger(8, 1.0, on_time=8.0)
    assert (sched.stay_ticks(np.arange(1, 6), np.zeros(5)) == np.arange(2, 7)).all()  # the prior: x + 1
    go_round("stagger", fleet, sched=sched, stays=stays)
    for age in (1, 3):
        x = np.arange(1, 6)
        np.testing.assert_array_equal(sched.stay_ticks(x, np.full(5, age)), x + stays)


@settings(max_examples=examples(200), deadline=None)
@given(st.integers(0, 6), st.integers(1, 8), st.integers(1, 8), st.integers(1, 50), st.integers(0, 3))
def test_cycle_totals_are_the_sums_of_the_cycles(k, L, T, H, seed):
    """The fast forecast (totals from the phases' ends) equals the drone-by-drone one."""
    rng = np.random.default_rng(seed)
    costs = np.array([0.5, 0.7, 2.0, 0.5, 0.7])
    start = rng.integers(-12, 30, k)
    first = np.maximum(rng.integers(1, 15, k), 1 - start)  # a phase begun in the past still covers tick 0
    n, pts = _cycles(start, first, 0.3, L, T, H, costs)
    n_total, pts_total = _cycles_total(start, first, 0.3, L, T, H, costs)
    np.testing.assert_allclose(n.sum(0), n_total)
    np.testing.assert_allclose(pts.sum(0), pts_total)


@settings(max_examples=examples(200), deadline=None)
@given(st.integers(1, 40), st.booleans(), st.floats(2e4, 2e6), st.integers(0, 30),
       st.lists(st.integers(13, 53), min_size=40, max_size=40), st.integers(0, 40), st.integers(16, 250))
def test_granted_samples_never_exceed_the_tick(drones, packing, bitrate, overhead, lengths, reserved, max_packet):
    """Samples granted through ``fit`` next to reserved frames never take a tick past
    its airtime: the exact packing is never costlier than the estimate (also with
    radio packets smaller than a frame)."""
    spec = SimpleNamespace(bitrate=bitrate, latency=0.001, packet_overhead=overhead, max_packet=max_packet,
                           packing=packing)
    chan = Channel(spec, drones, 0.02, 65, ticks=1)
    rng = np.random.default_rng(reserved)
    who = rng.integers(0, drones, size=reserved)
    chan.reserve(up=(who, 22), down=(who, 44))
    free = chan.open_tick()
    tel = np.array(lengths[:drones], dtype=float)
    order = rng.permutation(drones)
    k = chan.fit(order, tel)
    granted = order[:k]
    reserved_air = chan.budget - free
    chan.close_tick(granted, tel, np.ones(k, dtype=bool))
    if reserved_air <= chan.budget:
        assert chan.air_total <= chan.budget * (1 + 1e-12)
        assert chan.backlog == 0
    else:
        assert k == 0  # reserved frames alone overflow: nothing granted


def test_queueing_delay_quantile_of_the_open_bin_is_the_maximum():
    """Delays beyond the histogram (20 sample periods) are reported by their maximum."""
    spec = SimpleNamespace(bitrate=1e6, latency=0.0, packet_overhead=12, max_packet=250, packing=True)
    chan = Channel(spec, 4, 0.02, 65, ticks=1)
    chan.add_delays(np.array([0.001, 0.002, 1.5, 2.5]))
    assert chan.delay_quantile(0.5) <= 0.02 / 20 * 3
    assert chan.delay_quantile(0.99) == chan.delay_max == 2.5
