"""The compiled kernels' one-thread and threaded builds: own cache entries, the same numbers."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fleet_sim import fused, kernels, wind
from fleet_sim.engine import Engine
from fleet_sim.scenario import load_scenario
from policies import _kernels
from policies.model import AxisModel
from policies.time_optimal import MinMaxFeedback, PlanTable

ROOT = Path(__file__).resolve().parents[1]
PAIRS = [(_kernels._plan_serial, _kernels._plan_parallel), *kernels._KERNELS.values(),
         (wind._dryden_serial, wind._dryden_parallel), (fused._chunk_serial, fused._chunk_parallel)]


def test_threaded_builds_have_their_own_cache_entries():
    """numba's on-disk cache keys a build by the function's qualified name, not by
    ``parallel``: the threaded twin must be named apart, or whichever build ran
    first would serve both (the threaded plans then ran on one core)."""
    for serial, threaded in PAIRS:
        assert threaded.targetoptions.get("parallel") and not serial.targetoptions.get("parallel")
        assert serial.py_func.__qualname__ != threaded.py_func.__qualname__
        assert serial.py_func.__code__ is threaded.py_func.__code__  # one implementation
    names = [kernel.py_func.__qualname__ for pair in PAIRS for kernel in pair]
    assert len(set(names)) == len(names)  # the builds by fleet order too


def test_threaded_plans_equal_one_thread():
    models = [AxisModel.build([[0.0, 1.0], [0.0, -0.4]], [0.0, 1.0], 4.0, 1.5, scales=[1.0, 1.5]),
              AxisModel.build([[1.0, 0.0], [0.0, 10.0]], [1.0, 1.0], 1.0, 0.2, alpha=0.1),
              AxisModel.build([[0.5, 1.0], [0.0, -2.0]], [0.0, 1.0], 2.0, 0.5, alpha=0.5)]
    table = PlanTable([MinMaxFeedback(m) for m in models])
    rng = np.random.default_rng(5)
    x = rng.uniform(-1.0, 1.0, (5000, 2)) * rng.choice([0.01, 0.1, 1.0], (5000, 1))
    model = rng.integers(0, len(models), 5000)
    outs = []
    for kernel in PAIRS[0]:
        out = [np.empty(5000) for _ in range(3)]
        kernel(x, model, table._Z, table._la, table._lb, table._orient, table._span, *out)
        outs.append(out)
    for serial, threaded in zip(*outs):
        np.testing.assert_array_equal(serial, threaded)
    assert np.isfinite(outs[0][2]).mean() > 0.5  # most states are planned, not outside X_0


def test_threaded_dynamics_equal_one_thread():
    """A tick of a 100-drone run in Dryden turbulence, from the state the run had half-way:
    every output array of the threaded build equals the one-thread build's, and the
    builds for fleets of order 2 (the one this run uses) equal those for mixed orders."""
    seen = []
    eng = Engine(load_scenario(ROOT / "scenarios" / "fleet-100.toml", {"duration": 0.5}),
                 observers=[lambda v: seen.append(v.state._replace(**{k: a.copy() for k, a in
                                                                      v.state._asdict().items()}))])
    eng.run()
    state = seen[len(seen) // 2]
    wind = np.random.default_rng(3).normal(0.0, 2.0, (eng.period_steps, eng.D, 3))
    runs = []
    for kernel in (*kernels._KERNELS[0], *kernels._KERNELS[2]):
        st = state._replace(**{k: a.copy() for k, a in state._asdict().items()})
        rec = eng.recorder.arrays._replace(x=eng.recorder.arrays.x.copy(),
                                           index=np.full(eng.period_steps, 1, dtype=np.int64))
        kernel(eng.period_steps * 12, eng.period_steps, eng.dt, False, True, wind, eng.tab, st, rec)
        runs.append((st, rec))
    (st1, rec1), *others = runs
    for st2, rec2 in others:
        for name in st1._fields:
            np.testing.assert_array_equal(getattr(st1, name), getattr(st2, name), err_msg=name)
        np.testing.assert_array_equal(rec1.x, rec2.x)
    assert kernels.fleet_order(eng.tab) == 2
    assert not np.array_equal(st1.xi, state.xi)  # the tick moved the fleet
