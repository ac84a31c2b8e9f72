"""The Python API: load a scenario, run it, look at the results, run studies.

The command line is built on these functions (``fleet-sim run`` is :func:`run` then
:meth:`Result.save`; ``compare``, ``sweep`` and ``size`` are :func:`compare`,
:func:`sweep` and :func:`size`), so a script gets exactly what the commands write.
Nothing here prints; bad input raises :class:`fleet_sim.errors.InputError` (naming the
file and key), the error the command line turns into its one line and exit status 2.

>>> import fleet_sim
>>> sc = fleet_sim.load("scenarios/fleet-30-shared.toml", {"duration": 5.0})  # doctest: +SKIP
>>> result = fleet_sim.run(sc, record={"drones": [0, 5], "every": 1})        # doctest: +SKIP
>>> result.summary["deadline_misses"], result.timeseries().head()            # doctest: +SKIP
>>> result.plot.timeseries(drones=5)                                          # doctest: +SKIP
>>> result.save("out/five-seconds")                                           # doctest: +SKIP
>>> fleet_sim.compare(sc.replace(fleet__drones=10))                           # doctest: +SKIP
"""

from __future__ import annotations

import os
import tempfile
import time
from contextlib import contextmanager
from functools import cached_property
from numbers import Integral, Real
from pathlib import Path
from typing import Any, Mapping, Sequence

import pandas as pd

from .compare import compare
from .records import Record
from .scenario import Scenario, load_scenario, source_of

__all__ = ["load", "run", "Result", "ResultPlots", "compare", "sweep", "size", "as_record"]


def load(scenario, overrides: Mapping[str, Any] | None = None) -> Scenario:
    """A validated scenario, designed offline, from a file or from data.

    Parameters
    ----------
    scenario : str, Path, mapping or Scenario
        A scenario file (TOML), the parsed data of one (a mapping as ``tomllib`` gives
        it), or a scenario (then the same as ``scenario.replace(overrides)``).
    overrides : mapping of str to value, optional
        Dotted keys and values set before validation, e.g. ``{"fleet.drones": 4,
        "channel.bitrate": 1e6}``.

    Returns
    -------
    Scenario
        Change it later with :meth:`Scenario.replace`, which validates and designs again.

    Raises
    ------
    InputError
        Naming the file and the key of a bad value.
    """
    return load_scenario(scenario, overrides)


def as_record(record, drones: int) -> Record:
    """The :class:`~fleet_sim.records.Record` meant by ``record`` for a fleet of ``drones``.

    Parameters
    ----------
    record : None, Record, int, sequence of int or mapping
        ``None``: the first three drones, at most about 20000 rows each; an int ``k``:
        the first ``k`` drones; a sequence: these drone indices (0-based); a mapping:
        the fields of a Record, e.g. ``{"drones": [0, 5], "every": 1}`` (``every``:
        keep every ``every``-th step; ``samples``: rows to aim at when ``every`` is not
        given).
    drones : int
        Drones of the fleet.

    Raises
    ------
    ValueError
        For drones outside the fleet or fields that are not whole numbers >= 1.
    """
    if record is None:
        return Record()
    if isinstance(record, Record):
        chosen = record
    elif isinstance(record, Integral) and not isinstance(record, bool):
        chosen = Record(drones=int(record))
    elif isinstance(record, Mapping):
        unknown = set(record) - {"drones", "every", "samples"}
        if unknown:
            raise ValueError(f"record takes drones, every and samples; got {sorted(unknown)}")
        chosen = as_record(record.get("drones", Record.drones), drones)
        chosen = Record(chosen.drones, record.get("every"), record.get("samples", Record.samples))
    elif isinstance(record, Sequence) and not isinstance(record, str):
        chosen = Record(drones=tuple(record))
    else:
        raise ValueError(f"record must be a Record, a number of drones, a list of drone indices or a mapping; "
                         f"got {record!r}")
    for name in ("every", "samples"):
        value = getattr(chosen, name)
        if value is not None and (isinstance(value, bool) or not isinstance(value, Integral) or value < 1):
            raise ValueError(f"record {name} must be a whole number >= 1, got {value!r}")
    if isinstance(chosen.drones, Integral):
        if isinstance(chosen.drones, bool) or chosen.drones < 0:
            raise ValueError(f"record drones must be a number >= 0 or drone indices, got {chosen.drones!r}")
    else:
        if not all(isinstance(d, Integral) and not isinstance(d, bool) for d in chosen.drones):
            raise ValueError(f"record drones must be whole numbers (drone indices), got {list(chosen.drones)}")
        chosen = Record(tuple(int(d) for d in chosen.drones), chosen.every, chosen.samples)
    chosen.rows_of(drones)  # drone indices within the fleet
    return chosen


def run(scenario, seed: int | None = None, progress: bool = False, record=None, *, tlog=None, live=None,
        clock=None) -> "Result":
    """Simulate a scenario.

    Parameters
    ----------
    scenario : Scenario, str or Path
        A scenario (:func:`load`) or a scenario file.
    seed : int, optional
        Overrides the scenario's seed.
    progress : bool, optional
        Show a progress bar (on stderr).
    record : None, Record, int, sequence of int or mapping, optional
        Whose time series to keep, and how densely (:func:`as_record`): e.g. ``2`` (the
        first two drones), ``[0, 5]``, ``{"drones": [0, 5], "every": 1}`` (every step).
        Default the first three drones, at most about 20000 rows each.
    tlog : str or Path, optional
        Write every MAVLink frame of the channel to this telemetry log.
    live : LiveStream, optional
        Stream the run to a ground station (:func:`fleet_sim.live.open_stream`); the run
        goes tick by tick at the stream's speed.
    clock : fleet_sim.provenance.Clock, optional
        When the work began, for ``metadata.json`` (default: now).

    Returns
    -------
    Result

    Raises
    ------
    InputError
        When the run would not fit in memory, or the tlog cannot be written.
    """
    from .provenance import Clock
    from .runner import simulate

    clock = Clock() if clock is None else clock
    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario)
    chosen = as_record(record, scenario.fleet.drones)
    started = time.perf_counter()
    raw = simulate(scenario, seed=seed, tlog_path=tlog, progress=progress, record=chosen, live=live)
    return Result(raw, time.perf_counter() - started, clock)


class Result:
    """One run: its summary, tables, time series and figures, and its output folder.

    Parameters
    ----------
    raw : RunResult
        The engine's record of the run (:class:`fleet_sim.engine.RunResult`), kept as
        :attr:`raw`.
    elapsed : float
        Wall time of the simulation, s.
    clock : fleet_sim.provenance.Clock
        When the work began (for ``metadata.json``).

    Attributes
    ----------
    raw : RunResult
    scenario : Scenario
        The scenario as run.
    seed : int
        The seed it ran with.
    elapsed : float
        Wall time of the simulation, s.
    plot : ResultPlots
        The run's figures (``result.plot.trajectory()``, ...).
    """

    def __init__(self, raw, elapsed: float, clock):
        self.raw = raw
        self.scenario = raw.scenario
        self.seed = raw.seed
        self.elapsed = elapsed
        self._clock = clock
        self.plot = ResultPlots(self)

    def __repr__(self) -> str:
        s = self.summary
        return (f"<Result {s['scenario']!r} seed {s['seed']}: {s['drones']} drones x {s['axes_per_drone']} axes, "
                f"{s['duration_s']:g} s; {s['safety_violations']} safety violations, "
                f"{s['deadline_misses']} deadline misses, link duty {s['link_duty']:.3f}>")

    @cached_property
    def summary(self) -> dict:
        """The summary of ``summary.json`` (its keys: README, "Outputs of fleet-sim run"),
        with the simulation's ``wall_time_s`` and ``axis_steps_per_s``."""
        from .runner import run_summary

        return run_summary(self.raw, self.elapsed)

    @property
    def intervals(self) -> pd.DataFrame:
        """Every on/off phase: ``drone, axis, phase, start, end`` (s), as ``intervals.csv``."""
        return self.raw.intervals

    @cached_property
    def axes(self) -> pd.DataFrame:
        """One row per drone and axis, as ``axes.csv``: phases, violations, effort."""
        from .metrics import axes_frame

        return axes_frame(self.raw)

    @cached_property
    def drones(self) -> pd.DataFrame:
        """One row per drone, as ``drones.csv``: link time, frames, bytes, energy, misses."""
        from .metrics import drones_frame

        return drones_frame(self.raw, self.axes)

    @property
    def recorded(self) -> list[int]:
        """The drones whose time series were kept (chosen with ``run(..., record=...)``)."""
        from .metrics import recorded_drones

        return recorded_drones(self.raw)

    def timeseries(self, drones=None) -> pd.DataFrame:
        """State, input and phase against time of the recorded drones.

        Parameters
        ----------
        drones : int or sequence of int, optional
            Recorded drones to include (default all of :attr:`recorded`).

        Returns
        -------
        pandas.DataFrame
            Columns ``t`` (s), ``drone``, ``axis``, ``x0, x1, ...`` (state components in
            the axis's units, e.g. position m and velocity m/s; NaN beyond an axis's
            order), ``u``, ``d`` (control and disturbance over the step ending at ``t``,
            input units, NaN at ``t = 0``) and ``phase`` (``"on"`` / ``"off"`` over that
            step). See :func:`fleet_sim.metrics.timeseries_frame`.

        Raises
        ------
        ValueError
            For a drone that was not recorded.
        """
        from .metrics import timeseries_frame

        return timeseries_frame(self.raw, drones)

    def save(self, folder, *, intervals: str = "auto", command: Sequence[str] | None = None,
             workers: int = 1) -> dict:
        """Write the outputs of ``fleet-sim run`` into ``folder``.

        ``summary.json``, ``intervals.csv`` (or ``.parquet``), ``axes.csv``,
        ``drones.csv``, the figures (``trajectory.png``, ``timeseries.png``,
        ``timeline.png``, ``gauge.png``, ``channel.png`` on a shared channel),
        ``report.md``, ``scenario.toml`` (the scenario as run) and ``metadata.json``.

        Parameters
        ----------
        folder : str or Path
            Created if needed.
        intervals : {"auto", "csv", "parquet"}, optional
            The interval table's form (``auto``: CSV up to 200,000 phases).
        command : sequence of str, optional
            The command line, for ``metadata.json`` (``null`` from Python).
        workers : int, optional
            Processes drawing the figures, this one included (default 1). More are
            forked on platforms that fork (:mod:`fleet_sim.figwriter`): only where
            this process's own threads need not run in a fork (``fleet-sim run``
            uses every core); the files are the same for any number.

        Returns
        -------
        dict
            The summary as written to ``summary.json``.

        Raises
        ------
        InputError
            When ``folder`` cannot be written.
        """
        from .files import check_out_dir
        from .runner import write_outputs, write_record

        out = check_out_dir(folder, key="folder")
        written = write_outputs(self.raw, out, self.elapsed, intervals=intervals, summ=self.summary,
                                workers=workers)
        write_record(out, self.scenario, self._clock, None if command is None else list(command), self.seed)
        return written


class ResultPlots:
    """The figures of a run (:mod:`fleet_sim.plots`), each a matplotlib ``Figure`` that
    shows itself in Jupyter; ``ax=`` draws into given Axes (several for a figure of
    several panels), ``fig=`` into a given figure. Write one with
    ``fleet_sim.plots.save_figure(fig, path)`` or ``fig.savefig(path)``."""

    def __init__(self, result: Result):
        self._result = result

    def trajectory(self, drone: int = 0, *, axes=None, ax=None, fig=None):
        """The paper's Fig. 2 for one recorded drone: each axis's state path in its phase
        plane over ``W`` and ``S*`` (:func:`fleet_sim.plots.plot_trajectory`)."""
        from .plots import plot_trajectory

        return plot_trajectory(self._result.raw, drone, axes=axes, ax=ax, fig=fig)

    def timeseries(self, drones=None, *, axes=None, t_range=None, marks=None, bounds: bool = True, ax=None,
                   fig=None):
        """State components and input against time with the on/off phases shaded and
        ``t_off``, ``t_max`` marked (:func:`fleet_sim.plots.plot_timeseries`).

        Parameters
        ----------
        drones : int or sequence of int, optional
            Recorded drones, one column per drone and axis (default the first recorded).
        axes : str or sequence of str, optional
            Axis models (default all).
        t_range : (float, float), optional
            Time window, s.
        marks, bounds, ax, fig
            As for :func:`fleet_sim.plots.plot_timeseries`.
        """
        from .plots import plot_timeseries

        result = self._result
        if drones is None:
            recorded = result.recorded
            if not recorded:
                raise ValueError("no drone's time series was recorded; choose some with run(..., record=...)")
            drones = recorded[0]
        return plot_timeseries(result.timeseries(drones), result.scenario, drones=drones, axes=axes,
                               t_range=t_range, marks=marks, bounds=bounds, ax=ax, fig=fig)

    def timeline(self, *, max_drones: int = 40, ax=None, fig=None):
        """On/off timeline of the drones' links (:func:`fleet_sim.plots.plot_timeline`)."""
        from .plots import plot_timeline

        return plot_timeline(self._result.raw, max_drones=max_drones, ax=ax, fig=fig)

    def gauge(self, *, ax=None, fig=None):
        """Distribution of ``||x||/alpha`` after entering ``S*`` (:func:`fleet_sim.plots.plot_gauge`)."""
        from .plots import plot_gauge

        return plot_gauge(self._result.raw, ax=ax, fig=fig)

    def channel(self, *, panels=None, ax=None, fig=None):
        """The shared channel: utilisation, queueing delays, deadline misses
        (:func:`fleet_sim.plots.plot_channel`; an unconstrained channel's panels say so)."""
        from .plots import CHANNEL_PANELS, plot_channel

        return plot_channel(self._result.raw, panels=CHANNEL_PANELS if panels is None else panels, ax=ax, fig=fig)


def sweep(study, grid: Mapping[str, Sequence] | None = None, replicates: int = 1, out=None, *,
          workers: int | None = None, cluster: str | None = None, progress: bool = False,
          command: Sequence[str] | None = None) -> pd.DataFrame:
    """Run a grid of scenario variants with replicates; one row per run.

    Parameters
    ----------
    study : str, Path, Scenario or mapping
        Without ``grid``, a sweep file (TOML, with ``base``, ``grid`` and ``replicates``:
        ``fleet-sim sweep``'s input) or a Scenario (replicates of it alone); with
        ``grid``, the base scenario: a Scenario, a scenario file or its data.
    grid : mapping of str to sequence, optional
        Dotted scenario keys and their values; the runs are the product.
    replicates : int, optional
        Runs per grid point, seeds ``seed + 0, 1, ...``.
    out : str or Path, optional
        Keep the runs (``out/runs/``, reused when the sweep runs again) and write
        ``results.csv``, ``report.md``, ``sweep.png``, ``scenario.toml``, ``sweep.toml``
        and ``metadata.json`` there; default: a temporary folder, removed afterwards.
    workers : int, optional
        Local processes (default all cores).
    cluster : str, optional
        Address of a Dask scheduler instead.
    progress : bool, optional
        A progress bar of runs (stderr).
    command : sequence of str, optional
        The command line, for ``metadata.json``.

    Returns
    -------
    pandas.DataFrame
        One row per run: ``run``, the grid keys, ``seed``, every summary figure;
        ``attrs["tally"]`` says how many runs were reused and computed.
    """
    from .sweep import load_sweep, make_sweep, run_sweep

    local = workers or os.cpu_count() or 1
    parallel = 1 if cluster is not None else local
    if isinstance(study, (str, Path)) and grid is None:  # a sweep file
        if replicates != 1:
            raise ValueError(f"the sweep file {study} holds its replicates; give a grid to sweep a scenario file")
        plan = load_sweep(study, parallel=parallel)
    else:
        plan = make_sweep(source_of(study), {} if grid is None else grid, replicates, parallel=parallel)
    with _folder(out) as folder:
        return run_sweep(plan, folder, workers=workers, cluster=cluster, progress=progress, command=command)


def size(scenario, drones=None, policies: Sequence[str] | None = None, seeds: int = 3, tolerance: float = 0.02,
         duration: float | None = None, out=None, *, bitrates=None, holdout: int | None = None,
         target_misses: float | None = None, workers: int | None = None, cluster: str | None = None,
         progress: bool = False, command: Sequence[str] | None = None) -> pd.DataFrame:
    """The smallest air bitrate (bit/s) that carries each fleet size with no deadline miss
    and no safety violation, per link policy, or with ``bitrates`` the largest fleet each
    bitrate carries; checked on held-out seeds (:mod:`fleet_sim.sizing`).

    Parameters
    ----------
    scenario : Scenario, str, Path or mapping
        The scenario to size (its channel gets the bitrates of the search).
    drones : int, sequence of int or str
        Fleet sizes (a string as ``--drones`` takes it: ``"10,50,100"``).
    policies : sequence of str, optional
        Link policies (default intermittent and continuous).
    seeds : int, optional
        Runs per bitrate, seeds ``seed + 0 ... seeds - 1``.
    tolerance : float, optional
        Stop when ``hi / lo <= 1 + tolerance``.
    duration : float, optional
        Overrides the scenario's duration (s).
    bitrates : float, sequence of float or str, optional
        Air bitrates (bit/s; a string as ``--bitrate`` takes it: ``"250k,1M"``): find the
        largest fleet of each instead (then no ``drones``).
    holdout : int, optional
        Held-out seeds that must pass the answer (0: no validation; default
        :data:`fleet_sim.sizing.DEFAULT_HOLDOUT`).
    target_misses : float or str, optional
        Deadline misses per drone-hour allowed (default: none at all).
    out : str or Path, optional
        Keep the runs (``out/runs/``) and write ``sizing.csv``, ``sizing_runs.csv``,
        ``sizing.png``, ``report.md``, ``scenario.toml``, ``metadata.json``; default a
        temporary folder, removed afterwards.
    workers, cluster, progress, command
        As for :func:`sweep`.

    Returns
    -------
    pandas.DataFrame
        One row per fleet size and policy: ``min_bitrate`` (bit/s), ``found``, the
        bounds ``necessary_bps`` and ``worst_case_bps``, duties, ``bits_per_sample``, ...
        (the columns of ``sizing.csv``); ``attrs["tally"]`` as for :func:`sweep`.
    """
    from .sizing import parse_request, run_size

    def listed(v):
        return v if v is None or isinstance(v, str) else [v] if isinstance(v, Real) else list(v)

    source = source_of(scenario)
    request = parse_request(source, listed(drones), policies, seeds, tolerance, duration, bitrates=listed(bitrates),
                            holdout=holdout, target=target_misses)
    with _folder(out) as folder:
        sizing, _ = run_size(request, folder, workers=workers, cluster=cluster, progress=progress,
                             base=source.load(), command=command)
    return sizing


@contextmanager
def _folder(out):
    """``out`` as a folder, or a temporary folder removed at the end."""
    if out is not None:
        yield Path(out)
        return
    with tempfile.TemporaryDirectory(prefix="fleet-sim-") as tmp:
        yield Path(tmp)
