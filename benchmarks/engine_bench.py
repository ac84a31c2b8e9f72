"""Engine throughput as a user measures it, beside the engine alone and the fused reference.

Run:  python benchmarks/engine_bench.py [--quick] [--busy] [--repeat N] [--sizes 10,100,1000,2000,10000]

For each fleet size (scenario ``benchmarks/fleet-2000-uniform.toml`` with the fleet
size changed: 3 axes a drone, dt = 1 ms, feedback at 200 Hz, uniform wind, an
unconstrained channel) it prints

* **whole process**: the wall clock of ``fleet-sim run SCENARIO --quiet --out DIR``
  in a fresh process (start-up, design, simulation, every output file and plot),
  its axis-steps per second and peak memory (max RSS);
* **per axis-step, start-up excluded**: the difference of two whole runs that differ
  only in duration (the fixed costs cancel; at least ``PER_STEP_SPAN`` axis-steps
  apart, so a small fleet runs longer there), for comparing fleet sizes, and each
  size's figure against that of 1000 drones;
* **engine alone**: ``Engine(scenario).run()`` in this process (no start-up, no outputs);
* the **fused reference** (``benchmarks/fused_reference.py``: the bare minimum per
  axis-step, compiled and threaded), measured in the same run, and each figure's
  ratio to it.

With ``--busy`` every whole-process run is repeated with one other CPU-bound process
running, with the default threads and with one thread (``NUMBA_NUM_THREADS=1``).
Each figure is the fastest of ``--repeat`` runs (default 2). The kernels are
compiled (or loaded) once before anything is timed.
"""

from __future__ import annotations

import argparse
import math
import os
import resource
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
SCENARIO = HERE / "fleet-2000-uniform.toml"

import fused_reference  # noqa: E402


def scenario_file(folder: Path, drones: int, duration: float) -> Path:
    """The benchmark scenario with ``drones`` drones for ``duration`` s."""
    text = SCENARIO.read_text()
    text = text.replace("drones = 2000", f"drones = {drones}").replace("duration = 20.0 ", f"duration = {duration} ")
    path = folder / f"bench-{drones}-{duration:g}.toml"
    path.write_text(text)
    return path


def whole(path: Path, out: Path, env: dict | None = None) -> tuple[float, float]:
    """Wall time (s) and peak memory (MiB) of ``fleet-sim run`` in a fresh process."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    started = time.perf_counter()
    subprocess.run([sys.executable, "-m", "fleet_sim", "run", str(path), "--quiet", "--out", str(out)],
                   check=True, stdout=subprocess.DEVNULL, env={**os.environ, **(env or {})})
    wall = time.perf_counter() - started
    peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    return wall, max(peak, before) / 1024


def engine_alone(path: Path) -> float:
    """Wall time (s) of the engine alone on the scenario (in this process)."""
    from fleet_sim.engine import Engine
    from fleet_sim.scenario import load_scenario

    sc = load_scenario(path)
    started = time.perf_counter()
    Engine(sc).run()
    return time.perf_counter() - started


@contextmanager
def cpu_hog():
    """One other CPU-bound process, for the time of the block."""
    hog = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        time.sleep(0.5)
        yield
    finally:
        hog.kill()
        hog.wait()


PER_STEP_SPAN = 2e7
"""Axis-steps between the two runs whose difference gives the cost per axis-step: at
least this many (a small fleet runs longer), so that the difference is not noise."""


def marginal(repeat: int, tmp: Path, drones: int, duration: float) -> float:
    """Whole-process ns per axis-step with the fixed costs cancelled: the difference of a
    run of ``duration`` s and one of a quarter of it, each the fastest of ``repeat``."""
    wall = best(repeat, whole, scenario_file(tmp, drones, duration), tmp / "out")[0]
    wall_short = best(repeat, whole, scenario_file(tmp, drones, duration / 4), tmp / "out")[0]
    return (wall - wall_short) / (drones * 3 * round(duration / 0.001) * 0.75) * 1e9


def best(repeat: int, fn, *args, **kwargs):
    runs = [fn(*args, **kwargs) for _ in range(repeat)]
    return min(runs, key=lambda r: r[0] if isinstance(r, tuple) else r)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="shorter runs (5 s of simulated time)")
    parser.add_argument("--busy", action="store_true", help="also with one other CPU-bound process running")
    parser.add_argument("--repeat", type=int, default=2, help="runs per figure, the fastest counts")
    parser.add_argument("--sizes", default="10,100,1000,2000,10000", help="fleet sizes")
    args = parser.parse_args()
    sizes = [int(s) for s in args.sizes.split(",")]
    long = 5.0 if args.quick else 20.0
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        whole(scenario_file(tmp, 2, 0.05), tmp / "warm")  # compile or load every kernel once
        reference = fused_reference.measure(2000, long, 0.001, repeat=args.repeat)
        print(f"fused reference (2000 drones x 3 axes, {long:g} s): {reference:.3g} axis-steps/s")
        print(f"{'drones':>6} {'axis-steps':>11} {'whole s':>8} {'whole /s':>9} {'ratio':>6} {'MiB':>5} "
              f"{'ns/step excl. start-up':>22} {'engine /s':>10} {'ratio':>6}" + (
                  f" {'busy, threads':>13} {'busy, 1 thread':>14}" if args.busy else ""))
        per_step = {}
        for drones in sizes:
            duration = long if drones <= 2000 else long / 4
            axis_steps = drones * 3 * round(duration / 0.001)
            path = scenario_file(tmp, drones, duration)
            wall, mib = best(args.repeat, whole, path, tmp / "out")
            span = max(duration, math.ceil(PER_STEP_SPAN / (drones * 3e3)))  # s
            per_step[drones] = marginal(args.repeat, tmp, drones, span)
            engine = min(engine_alone(path) for _ in range(args.repeat))
            line = (f"{drones:>6} {axis_steps:>11.3g} {wall:>8.2f} {axis_steps / wall:>9.3g} "
                    f"{axis_steps / wall / reference:>6.2f} {mib:>5.0f} {per_step[drones]:>22.1f} "
                    f"{axis_steps / engine:>10.3g} {axis_steps / engine / reference:>6.2f}")
            if args.busy:
                with cpu_hog():
                    threads, _ = best(args.repeat, whole, path, tmp / "out")
                    one, _ = best(args.repeat, whole, path, tmp / "out", env={"NUMBA_NUM_THREADS": "1"})
                line += f" {threads:>12.2f}s {one:>13.2f}s"
            print(line, flush=True)
        if 1000 in per_step:
            print("ns/step excl. start-up against 1000 drones: " + ", ".join(
                f"{d} drones {v / per_step[1000]:.2f}x" for d, v in per_step.items()))


if __name__ == "__main__":
    main()
