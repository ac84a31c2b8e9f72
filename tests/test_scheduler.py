"""Scheduler and channel properties on random demands (hypothesis)."""

from __future__ import annotations

import itertools
from types import SimpleNamespace

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from conftest import examples

from fleet_sim.channel import Channel
from fleet_sim.scheduler import EDF, FIFO, TDMA, Requests, RoundRobin, Scheduler

KINDS = ["edf", "edf-early", "tdma", "round-robin", "fifo"]


def make(kind: str, drones: int) -> Scheduler:
    return {"edf": lambda: EDF(early_wake=False), "edf-early": lambda: EDF(early_wake=True, lookahead=1.0),
            "tdma": lambda: TDMA(drones, max(1, drones // 3)), "round-robin": lambda: RoundRobin(drones),
            "fifo": FIFO}[kind]()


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
    edf's early wake-up, whose off-phase ends within the look-ahead), and the grant is
    the prefix ``fit`` accepted."""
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
    assert eligible[granted].all()
    if granted.size:
        assert any(np.array_equal(granted, order[: granted.size]) for order in asked)
    if kind in ("edf", "round-robin", "fifo"):  # work-conserving: they fill what fits
        assert granted.size == min(capacity, int(req.want.sum()))
    if kind == "edf-early" and granted.size > req.want.sum():  # woke drones early only with room left
        assert req.want[granted[: int(req.want.sum())]].all()


def edf_misses(release, deadline, capacity) -> int:
    """Jobs (one per drone) released at tick ``release`` and due by tick ``deadline``,
    ``capacity`` samples per tick, under edf: how many end up late."""
    n = len(release)
    served = np.zeros(n, dtype=bool)
    sched = EDF(early_wake=False)
    late = 0
    for t in range(max(deadline) + 1):
        pending = (release <= t) & ~served
        req = Requests(float(t), t, pending, np.where(pending, deadline.astype(float), np.inf),
                       np.where(pending, release.astype(float), np.inf), np.full(n, np.inf))
        granted = sched.grant(req, lambda order: min(len(order), capacity))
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


@settings(max_examples=examples(400), deadline=None)
@given(st.integers(1, 6).flatmap(lambda n: st.tuples(
    st.lists(st.integers(0, 3), min_size=n, max_size=n),
    st.lists(st.integers(0, 3), min_size=n, max_size=n),
    st.integers(1, 2))))
def test_edf_never_misses_when_the_demand_fits(case):
    """Whenever some schedule meets every deadline (exhaustive search), edf does too."""
    rel, slack, capacity = case
    release = np.array(rel)
    deadline = release + np.array(slack)
    if feasible(release, deadline, capacity):
        assert edf_misses(release, deadline, capacity) == 0
    else:
        assert edf_misses(release, deadline, capacity) > 0  # nothing can meet them all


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
