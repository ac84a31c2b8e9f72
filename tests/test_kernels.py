"""The compiled kernels' one-thread and threaded builds: own cache entries, the same numbers."""

from __future__ import annotations

from pathlib import Path

import numpy as np

import fleet_sim.engine as engine_module
from fleet_sim import kernels, wind
from fleet_sim.engine import Engine
from fleet_sim.scenario import load_scenario
from policies import _kernels
from policies.model import AxisModel
from policies.time_optimal import MinMaxFeedback, PlanTable

ROOT = Path(__file__).resolve().parents[1]
PAIRS = [(_kernels._plan_serial, _kernels._plan_parallel), (kernels._serial, kernels._parallel),
         (wind._dryden_serial, wind._dryden_parallel)]


def test_threaded_builds_have_their_own_cache_entries():
    """numba's on-disk cache keys a build by the function's qualified name, not by
    ``parallel``: the threaded twin must be named apart, or whichever build ran
    first would serve both (the threaded plans then ran on one core)."""
    for serial, threaded in PAIRS:
        assert threaded.targetoptions.get("parallel") and not serial.targetoptions.get("parallel")
        assert serial.py_func.__qualname__ != threaded.py_func.__qualname__
        assert serial.py_func.__code__ is threaded.py_func.__code__  # one implementation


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


def test_threaded_dynamics_equal_one_thread(monkeypatch):
    """A tick of a 100-drone run in Dryden turbulence: every output array equal."""
    calls = []

    def record(*args):
        calls.append([a.copy() if isinstance(a, np.ndarray) else a for a in args])
        kernels.integrate_tick(*args)

    monkeypatch.setattr(engine_module, "integrate_tick", record)
    Engine(load_scenario(ROOT / "scenarios" / "fleet-100.toml", {"duration": 0.5})).run()
    args = calls[len(calls) // 2]
    runs = []
    for kernel in PAIRS[1]:
        copies = [a.copy() if isinstance(a, np.ndarray) else a for a in args]
        kernel(*copies)
        runs.append(copies)
    for serial, threaded in zip(*runs):
        if isinstance(serial, np.ndarray):
            np.testing.assert_array_equal(serial, threaded)
