"""``fleet-sim sweep``: a grid of scenario variants with replicates, resumable.

Sweep file (TOML)::

    base = "fleet.toml"          # a scenario file, relative to this file
    replicates = 3               # runs per grid point, seeds base.seed + 0, 1, 2
    [grid]                       # dotted scenario keys -> values; the runs are the product
    "fleet.drones" = [10, 50]
    "policy.kind" = ["intermittent", "continuous"]

Every finished run is written at once to ``DIR/runs/NNNNN.json`` (through a
temporary file and a rename), so an interrupted sweep, restarted, skips what is
done and loses nothing. ``results.csv`` and ``results.parquet`` hold one row per
run, in run order, whatever the number of workers or where they ran: each run
depends only on its scenario and seed.
"""

from __future__ import annotations

import itertools
import json
import math
import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
import pandas as pd

from .errors import InputError
from .memory import check_memory
from .scenario import load_scenario, read_toml
from .tables import Table

__all__ = ["Sweep", "Run", "load_sweep", "run_sweep"]


@dataclass(frozen=True)
class Run:
    """One run of a sweep: its index, grid values (dotted keys) and seed."""

    index: int
    values: dict
    seed: int

    @property
    def overrides(self) -> dict:
        return {**self.values, "seed": self.seed}


@dataclass(frozen=True)
class Sweep:
    """A validated sweep file."""

    file: str
    base: Path
    replicates: int
    grid: dict
    runs: tuple[Run, ...]


MAX_RUNS = 100_000
"""Most runs of one sweep (grid points x replicates)."""


def load_sweep(path, parallel: int = 1) -> Sweep:
    """Read and check a sweep file, and every scenario variant of its grid.

    ``parallel`` runs at once on this machine must fit in its memory at every grid
    point (:func:`fleet_sim.memory.check_memory`).
    """
    path = Path(path)
    t = Table(read_toml(path), "", str(path))
    base = (path.parent / t.string("base")).resolve()
    if not base.is_file():
        raise t.error("base", f"no scenario file {base}")
    replicates = t.integer("replicates", 1, minimum=1)
    grid_t = t.sub("grid", {})
    grid = {}
    for key in grid_t.names():
        values = grid_t.raw(key)
        if not isinstance(values, list) or not values:
            raise grid_t.error(key, "must be a non-empty list of values")
        grid[key] = values
    t.finish()
    points = math.prod(len(v) for v in grid.values())
    if points * replicates > MAX_RUNS:
        raise t.error("grid" if points > MAX_RUNS else "replicates",
                      f"{points} grid point(s) x {replicates} replicate(s) are {points * replicates} runs, more than "
                      f"a sweep may hold ({MAX_RUNS})")
    base_seed = load_scenario(base).seed
    runs, index = [], 0
    for combo in itertools.product(*grid.values()) if grid else [()]:
        values = dict(zip(grid, combo))
        try:  # every variant must be a valid scenario that fits in memory before anything runs
            check_memory(load_scenario(base, values), parallel)
        except InputError as exc:
            raise _at_grid_point(exc, values, str(path)) from None
        first = values.get("seed", base_seed)  # a grid over seed: each grid seed plus the replicate
        for r in range(replicates):
            runs.append(Run(index, values, first + r))
            index += 1
    return Sweep(str(path), base, replicates, grid, tuple(runs))


def _at_grid_point(exc: InputError, values: dict, file: str) -> InputError:
    """The error ``exc`` of the grid point ``values``: on the grid key that set the bad
    value (``grid.KEY`` in the sweep file), else where the base scenario holds it."""
    for key in values:
        if exc.key is not None and (exc.key == key or exc.key.startswith(key + ".")):
            return InputError(f"grid point {values}: {exc.message}", file=file, key=f"grid.{exc.key}")
    return InputError(f"at grid point {values}: {exc.message}", file=exc.file, key=exc.key)


def _execute(base: str, run: Run) -> dict:
    """Run one variant; the row of ``results.csv`` (grid keys, seed, summary scalars)."""
    from .metrics import summary
    from .runner import simulate

    scenario = load_scenario(base, run.overrides)
    s = summary(simulate(scenario, seed=run.seed))
    row = {"run": run.index, **run.values, "seed": run.seed}
    for key, value in s.items():
        if not isinstance(value, (dict, list)):
            row[key] = value
    return row


def _one_thread() -> None:
    """Pool workers run one simulation each: no compiled-kernel threads on top of them."""
    import numba

    numba.set_num_threads(1)


def _save(runs_dir: Path, row: dict) -> None:
    target = runs_dir / f"{row['run']:05d}.json"
    tmp = target.with_suffix(".tmp")
    tmp.write_text(json.dumps(row))
    os.replace(tmp, target)  # atomic: a run is either recorded whole or not at all


def run_sweep(path, out, workers: int | None = None, cluster: str | None = None,
              progress: bool = True) -> pd.DataFrame:
    """Run every missing run of the sweep at ``path`` into ``out``; returns the results."""
    sweep = load_sweep(path)
    out = Path(out)
    runs_dir = out / "runs"
    runs_dir.mkdir(parents=True, exist_ok=True)
    done = {int(p.stem) for p in runs_dir.glob("*.json")}
    for r in sweep.runs:  # finished runs must be runs of this sweep
        if r.index in done:
            row = json.loads((runs_dir / f"{r.index:05d}.json").read_text())
            if row.get("seed") != r.seed or any(row.get(k) != v for k, v in r.values.items()):
                raise InputError(f"{out} holds results of another sweep (run {r.index} differs); "
                                 "use a new --out folder", file=sweep.file)
    todo = [r for r in sweep.runs if r.index not in done]
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(sweep.runs), initial=len(done), unit="run", desc="sweep")
    base = str(sweep.base)
    try:
        if cluster is not None:
            from dask.distributed import Client, as_completed as dask_completed

            with Client(cluster) as client:
                futures = [client.submit(_execute, base, r, pure=False) for r in todo]
                for fut in dask_completed(futures):
                    _save(runs_dir, fut.result())
                    if bar is not None:
                        bar.update(1)
        elif todo:
            workers = workers or os.cpu_count() or 1
            with ProcessPoolExecutor(max_workers=min(workers, len(todo)), initializer=_one_thread) as pool:
                futures = [pool.submit(_execute, base, r) for r in todo]
                for fut in as_completed(futures):
                    _save(runs_dir, fut.result())
                    if bar is not None:
                        bar.update(1)
    finally:
        if bar is not None:
            bar.close()
    rows = [json.loads((runs_dir / f"{r.index:05d}.json").read_text()) for r in sweep.runs]
    table = pd.DataFrame(rows).sort_values("run", kind="stable").reset_index(drop=True)
    table.to_csv(out / "results.csv", index=False)
    table = pd.read_csv(out / "results.csv")  # what is on disk, None read back as NaN
    try:
        table.to_parquet(out / "results.parquet", index=False)
    except ImportError:  # pyarrow is optional: the CSV holds the same rows
        pass
    write_report(table, sweep, out)
    return table


FIGURES = ["safety_violations", "deadline_misses", "link_duty", "comm_time_s", "messages", "offered_load_bps",
           "energy_j", "control_effort", "max_gauge"]


def grid_summary(table: pd.DataFrame, sweep: Sweep) -> pd.DataFrame:
    """Per grid point: violations and misses summed over the replicates, the other figures averaged."""
    keys = list(sweep.grid) or ["seed"]
    agg = {f: ("sum" if f in ("safety_violations", "deadline_misses") else "mean") for f in FIGURES}
    out = table.groupby(keys, sort=False).agg(agg).reset_index()
    out.insert(len(keys), "runs", table.groupby(keys, sort=False).size().to_numpy())
    return out


def write_report(table: pd.DataFrame, sweep: Sweep, out: Path) -> None:
    """``report.md`` (a table per grid point) and ``sweep.png`` next to the results."""
    from .plots import plot_sweep, save_figure
    from .report import markdown_table

    summary = grid_summary(table, sweep)
    summary.to_csv(out / "grid_summary.csv", index=False)
    lines = [f"# Sweep {Path(sweep.file).name}", "",
             f"Base scenario `{sweep.base.name}`, {len(table)} runs: {len(summary)} grid point(s) x "
             f"{sweep.replicates} replicate(s). Violations and deadline misses are summed over the "
             "replicates; the other figures are means.", "",
             markdown_table(list(summary.columns), summary.values.tolist()), ""]
    save_figure(plot_sweep(table, list(sweep.grid)), out / "sweep.png")
    lines += ["![sweep](sweep.png)", ""]
    lines += ["Data: `results.csv` (one row per run), `grid_summary.csv` (this table).", ""]
    (out / "report.md").write_text("\n".join(lines))


def sweep_command(args) -> int:
    table = run_sweep(args.sweep, args.out, workers=args.workers, cluster=args.cluster,
                      progress=not args.quiet)
    print(f"{len(table)} runs: {args.out}/results.csv"
          + (" and results.parquet" if (Path(args.out) / "results.parquet").exists() else ""))
    return 0
