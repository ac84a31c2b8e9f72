"""Engine throughput: axis-steps per second for 10 ... 10,000 drones x 3 axes.

Run:  python benchmarks/engine_bench.py [--quick] [--channel] [--repeat N]
Aims: >= 2e7 axis-steps/s at 1000 drones on a 2-core machine, and a flat cost per
axis-step as the fleet grows; on a shared channel (``--channel``: the same Dryden
runs with a bitrate that leaves room for everything, and with one 20 % short of
that run's air load) at least half the unconstrained throughput. Each figure is
the fastest of ``--repeat`` runs (default 3: a shared machine's other work only
ever slows a run down). Prints the split of the wall time (planning, wind,
dynamics kernel, the rest) and the peak memory.
"""

from __future__ import annotations

import argparse
import resource
import time
from pathlib import Path

from fleet_sim.engine import Engine
from fleet_sim.metrics import summary
from fleet_sim.scenario import load_scenario

SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "fleet-1000.toml"


def measure(drones: int, duration: float, wind: str, bitrate: float | None = None, repeat: int = 1) -> dict:
    """The fastest of ``repeat`` runs (the same seed, so the same work)."""
    overrides = {"fleet.drones": drones, "duration": duration}
    if wind == "worst-case":
        overrides["wind"] = {"model": "worst-case"}
    if bitrate is not None:
        overrides["channel.bitrate"] = bitrate
    sc = load_scenario(SCENARIO, overrides)
    wall = float("inf")
    for _ in range(repeat):
        candidate = Engine(sc)
        t0 = time.perf_counter()
        outcome = candidate.run()
        elapsed = time.perf_counter() - t0
        if elapsed < wall:
            wall, engine, result = elapsed, candidate, outcome
    axis_steps = sc.steps * engine.N
    row = {"drones": drones, "axes": engine.N, "steps": sc.steps, "wall_s": wall,
           "axis_steps_per_s": axis_steps / wall, "ns_per_axis_step": 1e9 * wall / axis_steps,
           "air_load_bps": summary(result)["air_load_bps"]}
    for k, v in engine.timing.items():
        row[k] = v / wall
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="shorter runs")
    parser.add_argument("--channel", action="store_true", help="also on a shared channel (Dryden wind)")
    parser.add_argument("--repeat", type=int, default=3, help="runs per figure, the fastest counts")
    args = parser.parse_args()
    # load the compiled kernels once, outside the timings: their one-thread and
    # threaded builds (threads from about 200 drones)
    for drones in (2, 300):
        Engine(load_scenario(SCENARIO, {"fleet.drones": drones, "duration": 0.1})).run()
    budget = 2e6 if args.quick else 2e7  # axis-steps per configuration
    print(f"{'wind / channel':<20} {'drones':>6} {'axes':>6} {'steps':>6} {'wall s':>7} {'axis-steps/s':>13} "
          f"{'ns/axis-step':>12} {'plan':>5} {'wind':>5} {'dyn':>5}")

    def show(label, r):
        print(f"{label:<20} {r['drones']:>6} {r['axes']:>6} {r['steps']:>6} {r['wall_s']:>7.2f} "
              f"{r['axis_steps_per_s']:>13.3g} {r['ns_per_axis_step']:>12.0f} {r['plan']:>5.0%} "
              f"{r['wind']:>5.0%} {r['dynamics']:>5.0%}")

    for wind in ("dryden", "worst-case"):
        for drones in (10, 100, 1000, 10000):
            duration = max(0.2, min(20.0, budget / (drones * 3) * 0.002))
            r = measure(drones, duration, wind, repeat=args.repeat)
            show(wind, r)
            if args.channel and wind == "dryden":
                plenty = measure(drones, duration, wind, bitrate=1e12, repeat=args.repeat)
                show("dryden, plenty", plenty)
                show("dryden, 80 % of load", measure(drones, duration, wind, repeat=args.repeat,
                                                     bitrate=0.8 * plenty["air_load_bps"]))
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak memory (max RSS): {peak:.0f} MiB")


if __name__ == "__main__":
    main()
