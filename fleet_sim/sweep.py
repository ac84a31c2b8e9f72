"""``fleet-sim sweep``: a grid of scenario variants with replicates, resumable.

Sweep file (TOML)::

    base = "fleet.toml"          # a scenario file, relative to this file
    replicates = 3               # runs per grid point, seeds base.seed + 0, 1, 2
    [grid]                       # dotted scenario keys -> values; the runs are the product
    "fleet.drones" = [10, 50]
    "policy.kind" = ["intermittent", "continuous"]

Every finished run is written at once to ``DIR/runs/NNNNN.json`` (the run store of
:mod:`fleet_sim.store`), so an interrupted sweep, restarted, skips what is done and
loses nothing; a run whose scenario (after the grid's overrides), seed or fleet-sim
version changed since, or whose file is damaged, is computed again. A grid over
``seed`` sets each grid point's first seed (its replicates follow it). ``results.csv``
and ``results.parquet`` hold one row per run, in run order, whatever the number of
workers or where they ran: each run depends only on its scenario and seed.
"""

from __future__ import annotations

import itertools
import math
import os
import sys
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from .errors import InputError
from .files import check_out_dir
from .memory import check_memory
from .provenance import Clock, resolved_data, write_metadata, write_toml
from .scenario import Source, read_toml, source_of
from .store import Job, RunStore, Tally, fingerprint, progress_bar
from .tables import Table, plain

__all__ = ["Sweep", "Run", "load_sweep", "make_sweep", "run_sweep"]


@dataclass(frozen=True)
class Run:
    """One run of a sweep: its index, grid values (dotted keys), seed, and the
    fingerprint of what produces it (:func:`fleet_sim.store.fingerprint`)."""

    index: int
    values: dict
    seed: int
    fingerprint: str = ""

    @property
    def overrides(self) -> dict:
        return {**self.values, "seed": self.seed}

    @property
    def key(self) -> dict:
        """What the run is, in its record: index, grid values and seed."""
        return {"run": self.index, "values": self.values, "seed": self.seed}


@dataclass(frozen=True)
class Sweep:
    """A validated sweep: its base scenario, grid, replicates and runs."""

    file: str | None
    """The sweep file; ``None`` for a sweep made in Python (:func:`make_sweep`)."""
    base: Path | None
    """The base scenario's file (``None``: a scenario given as data)."""
    replicates: int
    grid: dict
    runs: tuple[Run, ...]
    base_scenario: object = None
    """The base scenario, loaded."""
    source: Source | None = None
    """The base scenario as data: what the workers load."""

    @property
    def label(self) -> str:
        """The sweep file's name, or a description of a sweep made in Python."""
        return Path(self.file).name if self.file is not None else f"of {self.source.label}"


MAX_RUNS = 100_000
"""Most runs of one sweep (grid points x replicates)."""


def load_sweep(path, parallel: int = 1) -> Sweep:
    """Read and check a sweep file, and every scenario variant of its grid.

    ``parallel`` runs at once on this machine (at most as many as the sweep has) must
    fit in its memory at every grid point (:func:`fleet_sim.memory.check_memory`).
    """
    path = Path(path)
    t = Table(read_toml(path), "", str(path))
    base = (path.parent / t.string("base")).resolve()
    if not base.is_file():
        raise t.error("base", f"no scenario file {base}")
    return _sweep(t, source_of(base), parallel)


def make_sweep(base, grid: dict, replicates: int = 1, parallel: int = 1) -> Sweep:
    """A sweep of the scenario ``base`` (anything :func:`fleet_sim.scenario.source_of`
    takes) over ``grid`` (dotted keys -> lists of values) with ``replicates``, checked as
    :func:`load_sweep` checks a sweep file (bad values are errors on ``grid.KEY``)."""
    return _sweep(Table(plain({"grid": dict(grid), "replicates": replicates})), source_of(base), parallel)


def _sweep(t: Table, base: Source, parallel: int) -> Sweep:
    """The sweep of table ``t`` (``grid``, ``replicates``) on ``base``, every variant checked."""
    replicates = t.integer("replicates", 1, minimum=1)
    grid_t = t.sub("grid", {})
    grid = {}
    for key in grid_t.names():
        values = grid_t.raw(key)
        if not isinstance(values, (list, tuple)) or not values:
            raise grid_t.error(key, "must be a non-empty list of values")
        grid[key] = list(values)
    t.finish(known=("base",))
    points = math.prod(len(v) for v in grid.values())
    if points * replicates > MAX_RUNS:
        raise t.error("grid" if points > MAX_RUNS else "replicates",
                      f"{points} grid point(s) x {replicates} replicate(s) are {points * replicates} runs, more than "
                      f"a sweep may hold ({MAX_RUNS})")
    base_scenario = base.load()
    runs, index = [], 0
    for combo in itertools.product(*grid.values()) if grid else [()]:
        values = dict(zip(grid, combo))
        try:  # every variant must be a valid scenario that fits in memory before anything runs
            variant = base.load(values)
            check_memory(variant, min(parallel, points * replicates))
        except InputError as exc:
            raise _at_grid_point(exc, values, t.file) from None
        for r in range(replicates):  # seeds: the variant's (a grid over seed sets it) plus the replicate
            runs.append(Run(index, values, variant.seed + r, fingerprint(variant.source, variant.seed + r)))
            index += 1
    return Sweep(t.file, None if base.file is None else Path(base.file), replicates, grid, tuple(runs),
                 base_scenario, base)


def _at_grid_point(exc: InputError, values: dict, file: str | None) -> InputError:
    """The error ``exc`` of the grid point ``values``: on the grid key that set the bad
    value (``grid.KEY`` in the sweep file), else where the base scenario holds it."""
    for key in values:
        if exc.key is not None and (exc.key == key or exc.key.startswith(key + ".")):
            return InputError(f"grid point {values}: {exc.message}", file=file, key=f"grid.{exc.key}")
    return InputError(f"at grid point {values}: {exc.message}", file=exc.file, key=exc.key)


def _execute(base: Source, run: Run) -> dict:
    """Run one variant; the row of ``results.csv`` (grid keys, seed, summary scalars)."""
    from .metrics import summary
    from .runner import simulate

    scenario = base.load(run.overrides)
    s = summary(simulate(scenario, seed=run.seed))
    row = {"run": run.index, **run.values, "seed": run.seed}
    if "seed" in run.values:  # a grid over seed: the grid point's seed apart from the run's
        row["grid_seed"] = run.values["seed"]
    for key, value in s.items():
        if not isinstance(value, (dict, list)):
            row[key] = value
    return row


def run_sweep(path, out, workers: int | None = None, cluster: str | None = None,
              progress: bool = True, command=None) -> pd.DataFrame:
    """Run every missing run of the sweep at ``path`` (a sweep file, or a :class:`Sweep`)
    into ``out``; returns the results.

    ``out`` gets ``runs/`` (one record per run, :mod:`fleet_sim.store`), the tables, the
    report, ``scenario.toml`` and ``sweep.toml`` (the study as run: ``fleet-sim sweep
    OUT/sweep.toml`` repeats it) and ``metadata.json`` (``command``: the command line).
    The store's tally of reused and recomputed runs is ``table.attrs["tally"]``.
    """
    clock = Clock()
    local = workers or os.cpu_count() or 1
    sweep = path if isinstance(path, Sweep) else load_sweep(path, parallel=1 if cluster is not None else local)
    out = check_out_dir(out)
    jobs = [Job(f"{r.index:05d}", r.key, r.fingerprint, (sweep.source, r)) for r in sweep.runs]
    with RunStore(out / "runs", _execute, workers=local, cluster=cluster) as store:
        other = store.other_run(jobs)
        if other is not None:  # finished runs must be runs of this sweep
            raise InputError(f"{out} holds results of another sweep (run {other[0].name} differs); "
                             "use a new --out folder", file=sweep.file)
        with progress_bar(progress, "sweep") as store.bar:
            rows = store.run(jobs)
    table = pd.DataFrame([rows[j.name] for j in jobs]).sort_values("run", kind="stable").reset_index(drop=True)
    table.to_csv(out / "results.csv", index=False)
    table = pd.read_csv(out / "results.csv")  # what is on disk, None read back as NaN
    table.to_parquet(out / "results.parquet", index=False)
    write_report(table, sweep, out, store.tally)
    _write_record(sweep, out, clock, command)
    table.attrs["tally"] = store.tally
    return table


def _write_record(sweep: Sweep, out: Path, clock: Clock, command) -> None:
    """``scenario.toml`` (the base scenario), ``sweep.toml`` (the study, on it) and
    ``metadata.json`` in ``out``."""
    base = sweep.base_scenario
    write_toml(out / "scenario.toml", resolved_data(base), header=f"The base scenario {base.name!r} of the sweep.")
    study = {"base": "scenario.toml", "replicates": sweep.replicates, "grid": sweep.grid}
    write_toml(out / "sweep.toml", study, header=f"The sweep {sweep.label} as run.")
    write_metadata(out, clock, command, base.seed, runs=len(sweep.runs))


FIGURES = ["safety_violations", "deadline_misses", "link_duty", "comm_time_s", "messages", "offered_load_bps",
           "energy_j", "control_effort", "max_gauge"]


def grid_columns(sweep: Sweep) -> list[str]:
    """The columns of ``results.csv`` that hold the grid keys (a grid over ``seed``:
    ``grid_seed``, the ``seed`` column being each run's own)."""
    return ["grid_seed" if k == "seed" else k for k in sweep.grid]


def grid_summary(table: pd.DataFrame, sweep: Sweep) -> pd.DataFrame:
    """Per grid point: violations and misses summed over the replicates, the other figures averaged."""
    keys = grid_columns(sweep) or ["seed"]
    agg = {f: ("sum" if f in ("safety_violations", "deadline_misses") else "mean") for f in FIGURES}
    out = table.groupby(keys, sort=False).agg(agg).reset_index()
    out.insert(len(keys), "runs", table.groupby(keys, sort=False).size().to_numpy())
    return out


def write_report(table: pd.DataFrame, sweep: Sweep, out: Path, tally: Tally | None = None) -> None:
    """``report.md`` (a table per grid point) and ``sweep.png`` next to the results."""
    from .plots import plot_sweep, save_figure
    from .report import markdown_table

    summary = grid_summary(table, sweep)
    summary.to_csv(out / "grid_summary.csv", index=False)
    lines = [f"# Sweep {sweep.label}", "",
             f"Base scenario `{sweep.source.label}`, {len(table)} runs: {len(summary)} grid point(s) x "
             f"{sweep.replicates} replicate(s). Violations and deadline misses are summed over the "
             "replicates; the other figures are means.", "",
             markdown_table(list(summary.columns), summary.values.tolist()), ""]
    save_figure(plot_sweep(table, grid_columns(sweep)), out / "sweep.png")
    lines += ["![sweep](sweep.png)", ""]
    if tally is not None:
        lines += [f"Runs: {tally.sentence()}.", ""]
    lines += ["Data: `results.csv` (one row per run), `grid_summary.csv` (this table); `sweep.toml` and "
              "`scenario.toml` run the study again.", ""]
    (out / "report.md").write_text("\n".join(lines))


def sweep_command(args) -> int:
    """The ``sweep`` command: :func:`fleet_sim.sweep` into ``--out``, then what it did."""
    from .api import sweep

    table = sweep(args.sweep, out=args.out, workers=args.workers, cluster=args.cluster,
                  progress=not args.quiet, command=getattr(args, "command_line", None))
    tally = table.attrs["tally"]
    for warning in tally.warnings:
        print(f"fleet-sim: warning: {warning}", file=sys.stderr)
    print(f"{len(table)} runs: {tally.sentence()}")
    print(f"outputs: {args.out}/results.csv"
          + (" and results.parquet" if (Path(args.out) / "results.parquet").exists() else "")
          + ", report.md, sweep.toml, scenario.toml, metadata.json")
    return 0
