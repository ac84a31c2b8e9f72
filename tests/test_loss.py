"""Frame loss: the Gilbert-Elliott chain per drone link, bursts of lost samples against the
``lost_frames`` slack, and the checks of ``[channel.loss]``.

The statistical tests draw long sequences from fixed seeds (so they never flake) and
compare them with the chain's theory within 4.5 of its standard errors (a chance of
about 7e-6 per comparison to fail for a correct chain with another seed).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from conftest import examples
from fleet_sim.engine import Engine
from fleet_sim.errors import InputError
from fleet_sim.loss import BURST_BINS, BurstLog, BurstyLoss, GilbertElliott
from fleet_sim.metrics import summary
from fleet_sim.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT / "scenarios" / "fleet-30-shared.toml"
Z = 4.5
"""Standard errors allowed between a long sequence's statistic and the theory."""


def draws(spec: BurstyLoss, drones: int, ticks: int, seed: int = 5):
    """Every drone sampled at every tick: states and frame verdicts, arrays (ticks, drones)."""
    chain = GilbertElliott(spec, drones, seed)
    everyone = np.arange(drones)
    bad = np.empty((ticks, drones), dtype=bool)
    tel = np.empty((ticks, drones), dtype=bool)
    cmd = np.empty((ticks, drones), dtype=bool)
    for k in range(ticks):
        tel[k], cmd[k] = chain.frames_ok(k, everyone)
        bad[k] = chain.bad
    return bad, tel, cmd


def runs_of(flags: np.ndarray) -> np.ndarray:
    """Lengths of the runs of True in a 1-d bool array."""
    edges = np.diff(np.concatenate([[0], flags.astype(np.int8), [0]]))
    return np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1)


def spec(p, r, good=0.0, bad=1.0) -> BurstyLoss:
    as_tuple = lambda v: tuple(np.atleast_1d(np.asarray(v, float)).tolist())  # noqa: E731
    return BurstyLoss(as_tuple(p), as_tuple(r), as_tuple(good), as_tuple(bad))


# ----------------------------------------------------------------------------
# The chain against its theory
# ----------------------------------------------------------------------------
SETS = spec(p=[0.02, 0.05, 0.3], r=[0.25, 0.1, 0.6], good=[0.0, 0.01, 0.05], bad=[1.0, 0.6, 0.5])
TICKS = 120_000


@pytest.fixture(scope="module")
def sequences():
    return draws(SETS, 3, TICKS)


def test_stationary_loss_rate(sequences):
    """Each drone's telemetry loss rate is ``p/(p+r) bad + r/(p+r) good``; the standard error
    of the mean of a two-state chain's losses is ``sqrt(s2 / n)`` with
    ``s2 = l (1 - l) + 2 (bad - good)^2 pi_b pi_g lam / (1 - lam)``, ``lam = 1 - p - r``."""
    _, tel, _ = sequences
    p, r, g, b = (np.asarray(getattr(SETS, k)) for k in ("p", "r", "good", "bad"))
    pi_b = p / (p + r)
    rate = pi_b * b + (1 - pi_b) * g
    lam = 1 - p - r
    s2 = rate * (1 - rate) + 2 * (b - g) ** 2 * pi_b * (1 - pi_b) * lam / (1 - lam)
    se = np.sqrt(s2 / TICKS)
    measured = 1 - tel.mean(axis=0)
    assert np.all(np.abs(measured - rate) <= Z * se), (measured, rate, se)
    np.testing.assert_allclose(SETS.loss_rate(), rate)


def test_bad_state_share_and_stays(sequences):
    """The bad state's share is ``p/(p+r)`` and its stays are geometric with mean ``1/r`` ticks
    (standard error ``sqrt((1 - r) / r^2 / stays)``)."""
    bad, _, _ = sequences
    p, r = np.asarray(SETS.p), np.asarray(SETS.r)
    for d in range(3):
        stays = runs_of(bad[:, d])[1:-1]  # whole stays only
        se = np.sqrt((1 - r[d]) / r[d] ** 2 / stays.size)
        assert abs(stays.mean() - 1 / r[d]) <= Z * se
        good = runs_of(~bad[:, d])[1:-1]
        assert abs(good.mean() - 1 / p[d]) <= Z * np.sqrt((1 - p[d]) / p[d] ** 2 / good.size)
    np.testing.assert_allclose(SETS.mean_bad_ticks(), 1 / r)


def test_gilbert_bursts_have_mean_one_over_r():
    """good = 0, bad = 1: the runs of lost samples are the bad stays, mean ``1/r`` samples; the
    burst log of the run counts exactly these runs."""
    g = spec(p=0.04, r=0.2)
    bad, tel, cmd = draws(g, 2, 60_000, seed=9)
    log = BurstLog(2, slack=3)
    for k in range(bad.shape[0]):
        ok = tel[k] & cmd[k]
        log.samples(np.flatnonzero(~ok), np.flatnonzero(ok))
    log.end(np.arange(2))
    lengths = np.concatenate([runs_of(~(tel[:, d] & cmd[:, d])) for d in range(2)])
    np.testing.assert_array_equal(lengths, np.concatenate([runs_of(bad[:, d]) for d in range(2)]))
    se = np.sqrt((1 - 0.2) / 0.2 ** 2 / lengths.size)
    assert abs(lengths.mean() - 1 / 0.2) <= Z * se
    assert log.count.sum() == lengths.size and log.longest.max() == lengths.max()
    assert log.beyond.sum() == np.count_nonzero(lengths > 3)
    np.testing.assert_array_equal(log.hist, np.bincount(np.minimum(lengths, BURST_BINS) - 1,
                                                        minlength=BURST_BINS))
    s = log.summary()
    assert s["mean"] == pytest.approx(lengths.mean()) and s["longer_than_slack"] == log.beyond.sum()


def test_drones_are_independent():
    """Two drones with the same parameters: the correlation of their bad-state indicators is
    within the standard error of two independent chains, ``sqrt((1 + lam^2) / (1 - lam^2) / n)``."""
    g = spec(p=0.05, r=0.2)
    bad, _, _ = draws(g, 2, TICKS, seed=3)
    rho = np.corrcoef(bad[:, 0], bad[:, 1])[0, 1]
    lam = 1 - 0.05 - 0.2
    assert abs(rho) <= Z * np.sqrt((1 + lam ** 2) / (1 - lam ** 2) / TICKS)


def test_same_seed_same_losses_whatever_the_fleet():
    """A drone's losses follow from the seed and its index only: the same in a larger fleet,
    different with another seed."""
    g = spec(p=0.05, r=0.3, good=0.01, bad=0.7)
    small, large, other = draws(g, 3, 2000), draws(g, 5, 2000), draws(g, 3, 2000, seed=6)
    for a, b in zip(small, large):
        np.testing.assert_array_equal(a, b[:, :3])
    assert not np.array_equal(small[1], other[1])


def test_chain_steps_one_tick_at_a_time():
    chain = GilbertElliott(spec(0.1, 0.2), 2, 1)
    chain.advance(0)
    with pytest.raises(ValueError):
        chain.advance(2)


# ----------------------------------------------------------------------------
# Bursts against the slack, in the engine
# ----------------------------------------------------------------------------
class _Pattern:
    """A loss model that loses the samples of given (drone, tick) pairs, both frames."""

    lost: set = set()

    def __init__(self, spec, drones, seed):
        pass

    def frames_ok(self, tick, granted):
        ok = np.array([(int(d), tick) not in self.lost for d in granted], dtype=bool)
        return ok, ok.copy()


@pytest.mark.parametrize("L", [0, 1, 2])
def test_bursts_longer_than_the_slack_miss_and_shorter_do_not(L, monkeypatch):
    """Continuous feedback on a wide shared channel (every drone sampled at every tick), with
    ``lost_frames = L``: drone 0 loses bursts of ``L`` samples, drone 1 one of ``L + 1``, drone 2
    one of ``L + 3``, drone 3 bursts of ``L`` one good sample apart. Exactly the bursts longer
    than ``L`` cause deadline misses, one each."""
    bursts = {0: [(40, L), (90, L)], 1: [(60, L + 1)], 2: [(70, L + 3)], 3: [(40, L), (41 + L, L)]}
    _Pattern.lost = {(d, t0 + i) for d, spans in bursts.items() for t0, n in spans for i in range(n)}
    monkeypatch.setattr("fleet_sim.engine.GilbertElliott", _Pattern)
    sc = load_scenario(SHARED, {"duration": 3.0, "fleet.drones": 5, "policy.kind": "continuous",
                                "policy.lost_frames": L, "channel.bitrate": 1e12,
                                "channel.loss": {"p": 0.1, "r": 0.5}})
    r = Engine(sc).run()
    pdr = r.per_drone
    longest = [max((n for _, n in bursts.get(d, [])), default=0) for d in range(5)]
    np.testing.assert_array_equal(pdr["longest_loss_burst"], longest)
    np.testing.assert_array_equal(pdr["deadline_misses"], [0, 1, 1, 0, 0])
    np.testing.assert_array_equal(pdr["loss_bursts_beyond_slack"], [0, 1, 1, 0, 0])
    s = summary(r)
    assert s["loss_bursts"]["longer_than_slack"] == s["deadline_misses"] == 2
    assert s["loss_bursts"]["slack"] == L


def test_same_seed_same_run_with_bursty_loss():
    over = {"duration": 2.0, "fleet.drones": 8, "channel.loss": {"p": 0.03, "r": [0.3, 0.5]}}
    a = summary(Engine(load_scenario(SHARED, over)).run())
    b = summary(Engine(load_scenario(SHARED, over)).run())
    c = summary(Engine(load_scenario(SHARED, {**over, "seed": 99})).run())
    assert a == b and a["lost_frames"] > 0
    assert a["loss_bursts"] != c["loss_bursts"]
    assert a["loss_model"]["kind"] == "gilbert-elliott" and len(a["loss_model"]["sets"]) == 2


def test_independent_loss_counts_bursts_too():
    s = summary(Engine(load_scenario(SHARED, {"duration": 2.0, "fleet.drones": 8, "channel.loss": 0.1})).run())
    b = s["loss_bursts"]
    assert b["count"] > 0 and sum(b["histogram"].values()) == b["count"]
    assert s["loss_model"] == {"kind": "independent", "loss": 0.1}


# ----------------------------------------------------------------------------
# [channel.loss] checks
# ----------------------------------------------------------------------------
@pytest.mark.parametrize("table, key, fragment", [
    ({"p": 1.5, "r": 0.3}, "channel.loss.p", "[0, 1]"),
    ({"p": 0.1, "r": -0.1}, "channel.loss.r", "[0, 1]"),
    ({"p": 0.1, "r": "x"}, "channel.loss.r", "[0, 1]"),
    ({"r": 0.3}, "channel.loss.p", "required"),
    ({"p": 0.1}, "channel.loss.r", "required"),
    ({"p": 0.0, "r": 0.3}, "channel.loss", "never lose"),
    ({"p": 0.1, "r": 0.3, "bad": 0.0}, "channel.loss", "never lose"),
    ({"p": 0.0, "r": 0.3, "good": 0.1}, "channel.loss.p", "no effect"),
    ({"p": 0.1, "r": 0.3, "good": 0.2, "bad": 0.2}, "channel.loss.bad", "no effect"),
    ({"p": 0.1, "r": 0.3, "good": 0.3, "bad": 0.2}, "channel.loss.bad", "at least good"),
    ({"p": 0.1, "r": 0.0}, "channel.loss.r", "never be left"),
    ({"p": 0.0, "r": 0.0, "good": 0.1}, "channel.loss.r", "never changes"),
    ({"p": [0.1, 0.2], "r": [0.3, 0.3, 0.3]}, "channel.loss.p", "one length"),
    ({"p": [], "r": 0.3}, "channel.loss.p", "non-empty"),
    ({"p": 0.1, "r": 0.3, "q": 0.2}, "channel.loss.q", "unknown key"),
])
def test_bad_loss_tables_name_the_key(table, key, fragment):
    with pytest.raises(InputError) as err:
        load_scenario(SHARED, {"channel.loss": table})
    assert err.value.key == key and fragment in err.value.message


@settings(max_examples=examples(30), deadline=None)
@given(st.lists(st.tuples(st.floats(0.001, 1.0), st.floats(0.001, 1.0), st.floats(0.0, 0.4),
                          st.floats(0.5, 1.0)), min_size=1, max_size=4), st.integers(1, 9))
def test_per_drone_sets_cycle_over_the_fleet(sets, drones):
    """A list of K parameter sets gives drone d set d mod K; a valid table always loads."""
    table = {k: [s[i] for s in sets] for i, k in enumerate(("p", "r", "good", "bad"))}
    ch = load_scenario(SHARED, {"channel.loss": table}).channel
    assert ch.lossy and ch.loss == 0.0 and ch.bursty.sets == len(sets)
    per = ch.bursty.per_drone(drones)
    for d in range(drones):
        assert per["p"][d] == sets[d % len(sets)][0] and per["bad"][d] == sets[d % len(sets)][3]
    rate = ch.bursty.loss_rate()
    assert np.all((rate > 0) & (rate <= 1))
