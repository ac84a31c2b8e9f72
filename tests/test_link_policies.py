"""Every link policy through the one protocol the engine uses."""

from __future__ import annotations

import numpy as np
import pytest

from policies.continuous import Continuous
from policies.event_triggered import EventTriggered
from policies.intermittent import Intermittent
from policies.link import LinkPolicy
from policies.periodic import Periodic

N = 6
POLICIES = {
    "intermittent": lambda: Intermittent(np.linspace(0.1, 0.6, N)),
    "continuous": lambda: Continuous(N),
    "periodic": lambda: Periodic(0.2, 0.3, phase=np.linspace(0.0, 0.4, N)),
    "event-triggered": lambda: EventTriggered(0.5, N),
}


@pytest.mark.parametrize("name", POLICIES)
def test_conformance(name):
    """Shapes and types of the three answers, for every policy."""
    policy = POLICIES[name]()
    assert isinstance(policy, LinkPolicy) and policy.name == name
    off = policy.off_time()
    assert off.shape == (N,) and np.all(off >= 0)
    for t in (0.0, 0.13, 1.7):
        on = policy.turn_on(t, np.linspace(0.0, 1.0, N))
        down = policy.turn_off(t)
        assert on.shape == (N,) and on.dtype == bool
        assert down.shape == (N,) and down.dtype == bool
        assert not np.any(on & down)  # never both at once


def test_what_each_policy_says():
    """The policies differ only in when the link switches."""
    gauge = np.array([0.0, 0.2, 0.49, 0.5, 0.9, 1.2])
    np.testing.assert_allclose(POLICIES["intermittent"]().off_time(), np.linspace(0.1, 0.6, N))
    assert np.all(POLICIES["continuous"]().off_time() == 0)
    ev = POLICIES["event-triggered"]()
    assert np.all(np.isinf(ev.off_time()))
    np.testing.assert_array_equal(ev.turn_on(0.0, gauge), gauge >= 0.5)
    per = POLICIES["periodic"]()
    t = 0.25  # windows [phase, phase + 0.2) every 0.5 s
    phase = np.linspace(0.0, 0.4, N)
    inside = np.mod(t - phase, 0.5) < 0.2
    np.testing.assert_array_equal(per.turn_on(t, gauge), inside)
    np.testing.assert_array_equal(per.turn_off(t), ~inside)
