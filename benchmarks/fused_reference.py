"""The speed limit of an engine: a bare fused kernel doing the minimum per axis-step.

Every axis of every drone, every step: the min-max feedback from the switching
curve of the drag axis ``x' = [[0, 1], [0, -k]] x + [0, 1](u + d)`` (one ``log1p``:
``x1 = -x2/k + sign(x2) (v/k^2) ln(1 + k|x2|/v)``), a bounded random disturbance held
for ``hold`` seconds (a xorshift generator per drone), and the exact zero-order-hold
update with the step's precomputed transition. No sampling, no link policy, no
records, no outputs: what fleet-sim's whole process is measured against
(``benchmarks/engine_bench.py --whole``).

Run:  python benchmarks/fused_reference.py [--drones 2000] [--duration 20] [--dt 0.001]
Prints axis-steps per second (the fastest of ``--repeat`` runs, threads on all cores).
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
from numba import njit, prange


@njit(cache=True, parallel=True, fastmath=False)
def fused(x, k, umax, dmax, vmax, Phi, Gam, steps, dt, hold_steps, seed):
    """Advance ``x`` (N, 2) through ``steps`` steps in place; axis ``i`` has drag ``k[i]``."""
    N = x.shape[0]
    for i in prange(N):
        p, v = x[i, 0], x[i, 1]
        ki, um, dm, vm = k[i], umax[i], dmax[i], vmax[i]
        a00, a01, a10, a11 = Phi[i, 0, 0], Phi[i, 0, 1], Phi[i, 1, 0], Phi[i, 1, 1]
        g0, g1 = Gam[i, 0], Gam[i, 1]
        s = np.uint64(seed * 0x9E3779B97F4A7C15 + i * 0xBF58476D1CE4E5B9 + 1)
        d = 0.0
        for j in range(steps):
            if j % hold_steps == 0:  # a new disturbance value, uniform in [-dmax, dmax]
                s ^= s << np.uint64(13)
                s ^= s >> np.uint64(7)
                s ^= s << np.uint64(17)
                d = dm * (2.0 * ((s >> np.uint64(11)) * (1.0 / 9007199254740992.0)) - 1.0)
            curve = -v / ki + math.copysign(vm / (ki * ki) * math.log1p(ki * abs(v) / vm), v)
            u = -um if p > curve else um
            if p == curve:
                u = -um if v > 0 else um
            w = u + d
            p, v = a00 * p + a01 * v + g0 * w, a10 * p + a11 * v + g1 * w
        x[i, 0], x[i, 1] = p, v


def setup(drones: int, dt: float):
    """Three axes per drone like benchmarks/fleet-2000-uniform.toml: drag 0.4, 0.4, 0.5 1/s."""
    k = np.tile([0.4, 0.4, 0.5], drones)
    umax = np.full(k.size, 4.0)
    dmax = np.tile([1.5, 1.5, 1.0], drones)
    e = np.exp(-k * dt)
    Phi = np.zeros((k.size, 2, 2))
    Phi[:, 0, 0] = 1.0
    Phi[:, 0, 1] = (1 - e) / k
    Phi[:, 1, 1] = e
    Gam = np.stack([(dt - (1 - e) / k) / k, (1 - e) / k], axis=1)
    rng = np.random.default_rng(1)
    x = rng.uniform(-0.3, 0.3, (k.size, 2))
    return x, k, umax, dmax, umax - dmax, Phi, Gam


def measure(drones: int = 2000, duration: float = 20.0, dt: float = 0.001, hold: float = 0.1,
            repeat: int = 3) -> float:
    """Axis-steps per second of the fused kernel (the fastest of ``repeat`` runs)."""
    x, *args = setup(drones, dt)
    steps = int(round(duration / dt))
    fused(x.copy(), *args, 10, dt, max(1, round(hold / dt)), 0)  # compile / load once
    best = math.inf
    for r in range(repeat):
        y = x.copy()
        t0 = time.perf_counter()
        fused(y, *args, steps, dt, max(1, round(hold / dt)), r)
        best = min(best, time.perf_counter() - t0)
        assert np.all(np.isfinite(y))
    return x.shape[0] * steps / best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--drones", type=int, default=2000)
    parser.add_argument("--duration", type=float, default=20.0)
    parser.add_argument("--dt", type=float, default=0.001)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    rate = measure(args.drones, args.duration, args.dt, repeat=args.repeat)
    print(f"fused reference: {args.drones} drones x 3 axes x {args.duration:g} s at dt {args.dt:g} s: "
          f"{rate:.3g} axis-steps/s")


if __name__ == "__main__":
    main()
