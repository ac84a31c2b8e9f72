"""Sweep speed-up: wall time of the same sweep on 1 and on 2 local workers.

Run:  python benchmarks/sweep_bench.py [--runs 100] [--drones 100] [--duration 5]
Aim (issue "Studies"): near-linear speed-up from 1 to 2 workers.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from fleet_sim.sweep import run_sweep

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=100)
    parser.add_argument("--drones", type=int, default=100)
    parser.add_argument("--duration", type=float, default=5.0, help="simulated s per run")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        base = tmp / "base.toml"
        base.write_text((ROOT / "scenarios" / "fleet-100.toml").read_text())
        sweep = tmp / "sweep.toml"
        sweep.write_text(f'base = "base.toml"\nreplicates = {args.runs}\n[grid]\n'
                         f'"fleet.drones" = [{args.drones}]\n"duration" = [{args.duration}]\n')
        times = {}
        for workers in (1, 2):
            started = time.perf_counter()
            run_sweep(sweep, tmp / f"out{workers}", workers=workers, progress=False)
            times[workers] = time.perf_counter() - started
            print(f"{args.runs} runs of {args.drones} drones x {args.duration:g} s on {workers} worker(s): "
                  f"{times[workers]:.1f} s wall")
        print(f"speed-up 2 vs 1 workers: {times[1] / times[2]:.2f}x")


if __name__ == "__main__":
    main()
