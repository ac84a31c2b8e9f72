"""``fleet-sim run``: simulate a scenario and write its outputs.

Writes into the output folder:

``summary.json``   the summary (its keys: README.md, "Outputs of fleet-sim run")
``intervals.csv``  ``drone, axis, phase, start, end``: every on/off phase (s); ``intervals.parquet``
                   instead for a large run (more than ``outputs.CSV_ROWS`` phases) or when asked
``axes.csv``       one row per drone and axis: phases, violations, effort
``drones.csv``     one row per drone: link time, frames, bytes, energy
``trajectory.png`` the paper's Fig. 2 for the first drone: state path with ``W`` and ``S*``
``timeseries.png`` state and input of the first recorded drone against time, phases shaded, ``t_off`` and
                   ``t_max`` marked (its first ``report.TIMESERIES_PHASES`` phases)
``timeline.png``   on/off timeline per drone
``gauge.png``      distribution of ``||x||/alpha`` (the ``W``-gauge)
``channel.png``    shared channel only: utilisation over time, queueing delays, deadline misses
``report.md``      a readable report with the figures
``scenario.toml``  the scenario as run (overrides and seed written out): runs again to the same results
``metadata.json``  versions, git commit, command line, seed, start and wall time
"""

from __future__ import annotations

import json
from pathlib import Path

from .errors import InputError
from .files import check_out_dir, check_out_file, default_out
from .memory import check_memory
from .metrics import axes_frame, drones_frame, intervals_frame, summary, timeseries_frame
from .outputs import write_table
from .provenance import Clock, resolved_data, write_metadata, write_toml

__all__ = ["run_scenario", "run_summary", "simulate", "write_outputs", "write_record"]


def simulate(scenario, seed=None, tlog_path=None, progress: bool = False, *, record=None, live=None):
    """Run the engine; returns the :class:`~fleet_sim.engine.RunResult`.

    Parameters
    ----------
    scenario : Scenario
    seed : int, optional
        Overrides the scenario's seed.
    tlog_path : path, optional
        Write every frame of the channel to this tlog.
    progress : bool, optional
        A progress bar on stderr.
    record : Record, optional
        Which drones' time series are kept, and how densely (default: the first 3).
    live : LiveStream-like, optional
        Stream the run to a ground station (:mod:`fleet_sim.live`): the run goes tick
        by tick, paced by the stream.

    Raises
    ------
    InputError
        When the run would need more memory than is available (before anything is
        allocated; see :mod:`fleet_sim.memory`).
    """
    from contextlib import ExitStack

    from .engine import Engine
    from .ledger import FrameSinks

    check_memory(scenario, record=record)
    if tlog_path is not None:
        check_tlog(scenario, tlog_path)

    bar = None
    callback = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=scenario.steps, unit="step", delay=2.0, leave=False, desc=scenario.name)

        def callback(k, total):
            bar.update(k - bar.n)

    with ExitStack() as stack:
        if bar is not None:
            stack.callback(bar.close)
        sinks, observers = [], []
        if tlog_path is not None:
            from .mavlink import TlogWriter

            sinks.append(stack.enter_context(TlogWriter(tlog_path)))
        view = None
        if live is not None:
            from .live import LiveView

            view = LiveView(live)
            sinks.append(view.frames)
            observers.append(view)
        sink = sinks[0] if len(sinks) == 1 else FrameSinks(sinks) if sinks else None
        result = Engine(scenario, seed=seed, tlog=sink, record=record, observers=observers).run(callback)
        if view is not None:
            view.finish()
    return result


def run_summary(result, elapsed: float | None = None) -> dict:
    """The summary of ``summary.json``: :func:`fleet_sim.metrics.summary` and, given the
    simulation's wall time ``elapsed`` (s), ``wall_time_s`` and ``axis_steps_per_s``."""
    summ = summary(result)
    if elapsed is not None:
        summ["wall_time_s"] = elapsed
        summ["axis_steps_per_s"] = result.scenario.steps * len(result.drone_of) / max(elapsed, 1e-9)
    return summ


def write_outputs(result, out: Path, elapsed: float | None = None, intervals: str = "auto",
                  summ: dict | None = None, workers: int = 1) -> dict:
    """Write every output file of a run into ``out``; returns the summary.

    ``intervals``: the interval table's form, ``"csv"``, ``"parquet"`` or ``"auto"``
    (CSV for small runs, Parquet for large ones: :mod:`fleet_sim.outputs`); ``summ``:
    the run's :func:`run_summary` when the caller has it (a copy gets ``intervals_file``);
    ``workers``: processes drawing the figures, the calling one included
    (:class:`fleet_sim.figwriter.FigureWriter`; the files are the same for any number).
    """
    from .figwriter import FigureWriter
    from .report import run_report

    out.mkdir(parents=True, exist_ok=True)
    summ = run_summary(result, elapsed) if summ is None else dict(summ)
    with FigureWriter(_figures(result, out), workers):
        summ["intervals_file"] = write_table(intervals_frame(result), out, "intervals", intervals).name
        axes = axes_frame(result)
        axes.to_csv(out / "axes.csv", index=False)
        drones_frame(result, axes).to_csv(out / "drones.csv", index=False)
        (out / "summary.json").write_text(json.dumps(summ, indent=2) + "\n")
        (out / "report.md").write_text(run_report(result, summ))
    return summ


def _figures(result, out: Path) -> list:
    """The figures of a run: ``(draw, path)`` pairs, the slowest to draw first (so
    that, drawn on several cores, none is left to draw alone at the end)."""
    from . import plots
    from .report import timeseries_view

    jobs = []
    view = timeseries_view(result)
    if view is not None:
        drone, end = view
        jobs.append((lambda: plots.plot_timeseries(timeseries_frame(result, drone), result.scenario, drones=drone,
                                                   t_range=(0.0, end)), out / "timeseries.png"))
    jobs.append((lambda: plots.plot_trajectory(result), out / "trajectory.png"))
    if result.channel["constrained"]:
        jobs.append((lambda: plots.plot_channel(result), out / "channel.png"))
    jobs.append((lambda: plots.plot_timeline(result), out / "timeline.png"))
    jobs.append((lambda: plots.plot_gauge(result), out / "gauge.png"))
    return jobs


def run_scenario(path, out=None, seed=None, tlog=None, progress: bool = True, intervals: str = "auto",
                 command=None, mavlink: str | None = None, speed: float | None = None) -> int:
    """The ``run`` command: check everything, simulate (through :func:`fleet_sim.run`), write
    the outputs (:meth:`fleet_sim.api.Result.save`) and print a summary.

    ``intervals``: the interval table's form (:data:`fleet_sim.outputs.FORMATS`);
    ``command``: the command line, for ``metadata.json``; ``mavlink``: stream the run to
    this address at ``speed`` times real time (default 1; :mod:`fleet_sim.live`).
    """
    from contextlib import ExitStack

    from .api import run
    from .figwriter import usable_cores
    from .scenario import load_scenario

    clock = Clock()
    if speed is not None and mavlink is None:
        raise InputError("only paces a live stream: give --mavlink ADDRESS too", key="--speed")
    scenario = load_scenario(path)
    check_memory(scenario)
    if tlog is not None:
        check_tlog(scenario, tlog)
    out = check_out_dir(out if out is not None else default_out(scenario.name))
    with ExitStack() as stack:
        stream = None
        if mavlink is not None:  # opened before the run: a bad address stops it here
            from .live import open_stream

            stream = stack.enter_context(open_stream(mavlink, scenario, 1.0 if speed is None else speed))
        result = run(scenario, seed=seed, progress=progress, tlog=tlog, live=stream, clock=clock)
    summ = result.save(out, intervals=intervals, command=command, workers=usable_cores())
    print(terminal_summary(summ, out))
    if stream is not None:
        print(f"live stream: {stream.frames} MAVLink frames ({stream.display_frames} display frames) to {mavlink}"
              + (f"; it ended {stream.lag_s:.2f} s behind its pace (the simulation ran slower than --speed)"
                 if stream.lag_s > 0.05 else ""))
    return 0


def check_tlog(scenario, path) -> None:
    """Refuse a ``--tlog`` file that cannot be written, or a fleet MAVLink cannot number."""
    if scenario.fleet.drones > 254:
        raise InputError("--tlog needs at most 254 drones (MAVLink system ids)", file=scenario.file,
                         key="fleet.drones")
    check_out_file(path, "--tlog")


def write_record(out: Path, scenario, clock, command, seed: int, **extra) -> None:
    """``scenario.toml`` (the scenario as run, with ``seed``) and ``metadata.json`` in ``out``."""
    write_toml(out / "scenario.toml", resolved_data(scenario, seed),
               header=f"The scenario {scenario.name!r} as run by fleet-sim (overrides applied).")
    write_metadata(out, clock, command, seed, **extra)


def terminal_summary(s: dict, out: Path) -> str:
    """A short table for the terminal."""
    def f(v, unit="", fmt="{:.4g}"):
        return "-" if v is None else fmt.format(v) + unit

    rows = [
        ("scenario", f"{s['scenario']} (seed {s['seed']}), {s['drones']} drones x {s['axes_per_drone']} axes, "
                     f"{s['duration_s']:g} s"),
        ("policy / wind", f"{s['policy']} / {s['wind']}, channel {s['channel']} at {s['sample_rate_hz']:g} Hz"),
        ("safety violations", f"{s['safety_violations']} (time outside W {f(s['violation_time_s'], ' s')}, "
                              f"worst excess {f(s['worst_excess'])}, max ||x||/alpha {f(s['max_gauge'])})"),
        ("link on", f"{f(s['comm_time_s'], ' s')} in all, duty {f(100 * s['link_duty'], ' %', '{:.1f}')}"),
        ("mean on / off phase", f"{f(s['mean_on_time_s'], ' s')} / {f(s['mean_off_time_s'], ' s')}"),
        ("traffic", f"{s['messages']} MAVLink frames, {s['bytes']} bytes, offered load "
                    f"{f(s['offered_load_bps'] / 1000, ' kbit/s')}"
                    + ("" if s["air_load_bps"] is None else
                       f", {f(s['air_load_bps'] / 1000, ' kbit/s')} on air with radio overhead")),
        ("commands", f"{s['commands']}: {f(s['command_frames_per_sample'], '', '{:.3g}')} command frame(s) and "
                     f"{f(s['bits_per_sample'], '', '{:.0f}')} bits per sample; links switched {s['switching']}"),
        ("radio energy / effort", f"{f(s['energy_j'], ' J')} / {f(s['control_effort'], ' (units of u) s')}"),
    ]
    if s["scheduler"] is not None:
        rows.insert(4, ("shared channel", f"{s['scheduler']}: utilisation mean {f(100 * s['utilisation_mean'], ' %', '{:.1f}')}"
                                          f", peak {f(100 * s['utilisation_peak'], ' %', '{:.1f}')}; "
                                          f"{s['deadline_misses']} deadline misses ({s['drones_with_misses']} drones,"
                                          f" longest {f(s['max_miss_delay_s'], ' s')}), {s['lost_frames']} lost frames"))
    if s["beyond_dmax"] is not None:
        from .report import beyond_dmax_notes, percent

        shares = ", ".join(f"{n} {percent(a['beyond_dmax_share'])}" for n, a in s["axes"].items())
        rows.insert(3, ("wind beyond dmax", f"{shares} of the steps (beyond_dmax = {s['beyond_dmax']})"))
        rows[4:4] = [("", note) for note in beyond_dmax_notes(s)]
    if s["axes_outside_X0"]:
        rows.append(("outside X_0", f"{s['axes_outside_X0']} axis state(s) outside the null-controllable region: "
                                    "no admissible feedback brings them back (Lemma 12)"))
    if "axis_steps_per_s" in s:
        rows.append(("speed", f"{s['wall_time_s']:.2f} s wall, {s['axis_steps_per_s']:.3g} axis-steps/s"))
    width = max(len(r[0]) for r in rows)
    lines = [f"{k.ljust(width)}  {v}" for k, v in rows]
    lines.append(f"{'outputs'.ljust(width)}  {out}/ (report.md, summary.json, {s.get('intervals_file', 'intervals.csv')}, "
                 "plots, scenario.toml, metadata.json)")
    return "\n".join(lines)
