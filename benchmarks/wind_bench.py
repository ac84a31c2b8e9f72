"""Cost of the wind models per simulation step: single samples against blocks.

Run:  python benchmarks/wind_bench.py [--quick]
Prints microseconds per step for every model at 10, 100, 1000 and 10000 drones, for
one ``sample(t)`` call per step and for ``sample_block(t, steps)`` with 20 and 200
steps per block (dt = 0.01 s; best of several repeats).
"""

from __future__ import annotations

import sys
import time

import numpy as np

from fleet_sim.wind import WIND_MODELS, make_wind

TABLES = {
    "none": {"model": "none"},
    "constant": {"model": "constant", "velocity": [1.0, -2.0, 0.5]},
    "uniform": {"model": "uniform", "bound": 1.0, "hold": 0.05},
    "dryden": {"model": "dryden", "mean": [5.0, 2.0, 0.0], "altitude": 20.0,
               "intensity": "moderate"},
    "gust": {"model": "gust", "amplitude": [4.0, -2.0, 1.0], "period": 20.0, "hold": 1.0,
             "stagger": 0.2},
}
DRONES = (10, 100, 1000, 10000)
BLOCKS = (20, 200)
DT = 0.01


def per_step_us(name: str, drones: int, block: int | None, budget: float) -> float:
    """Best-of-repeats time per step (µs) for ``block`` steps per call (None: sample)."""
    model = make_wind(TABLES[name], drones=drones, dt=DT, rng=np.random.default_rng(0))
    k = 0
    # enough calls to cover ~budget seconds per repeat, at least one block
    step = 1 if block is None else block
    calls = 1
    best = float("inf")
    for repeat in range(6):
        t0 = time.perf_counter()
        for _ in range(calls):
            if block is None:
                model.sample(k * DT)
            else:
                model.sample_block(k * DT, block)
            k += step
        elapsed = time.perf_counter() - t0
        if repeat == 0:  # calibrate
            calls = max(1, int(budget / max(elapsed, 1e-9)))
            continue
        best = min(best, elapsed / (calls * step))
    return 1e6 * best


def main() -> None:
    budget = 0.02 if "--quick" in sys.argv else 0.1
    head = f"{'model':<9} {'drones':>6} {'sample':>10} " + " ".join(
        f"{f'block {b}':>10}" for b in BLOCKS) + "   (µs per step)"
    print(head)
    for name in WIND_MODELS:
        for drones in DRONES:
            cells = [per_step_us(name, drones, None, budget)]
            cells += [per_step_us(name, drones, b, budget) for b in BLOCKS]
            print(f"{name:<9} {drones:>6} " + " ".join(f"{c:>10.2f}" for c in cells))


if __name__ == "__main__":
    main()
