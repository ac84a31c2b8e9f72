"""The ``fleet-sim`` command line.

Exit status: 0 on success, 2 for bad input (one line on stderr naming the file and
key), 1 for an internal error.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import warnings

from . import __version__
from .errors import InputError

__all__ = ["main"]


def _design(args) -> int:
    from .files import check_out_file
    from .scenario import load_scenario
    from .wind import COVER_LEVEL, beyond_dmax

    if args.plot:
        check_out_file(args.plot, "--plot")
    scenario = load_scenario(args.scenario)
    wind = _wind_statistics(scenario)
    from .commands import mode_costs

    costs = mode_costs(scenario)
    result = {"scenario": scenario.name,
              "wind": {"model": scenario.wind.get("model", "none"), "beyond_dmax": beyond_dmax(scenario.wind),
                       "covering_level": COVER_LEVEL},
              "axes": {name: {**spec.design.summary(), "p_beyond_dmax": wind[name][0],
                              "dmax_covering_wind": wind[name][1],
                              **({"linear": spec.linear.summary()} if spec.linear is not None else {})}
                       for name, spec in scenario.axes.items()},
              "commands": {"used": scenario.channel.commands, "modes": costs}}
    measured = _measure(scenario) if args.measure else None
    if measured is not None:
        for name, entry in measured.items():
            result["axes"][name].update(entry)
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(_design_table(scenario, wind))
        print(_commands_table(scenario, costs))
        if scenario.policy.kind == "continuous-linear":
            print(_linear_table(scenario))
        if measured is not None:
            print()
            print(_measure_table(scenario, measured))
    if args.plot:
        from .plots import plot_design, save_figure

        save_figure(plot_design(list(scenario.axes.values())), args.plot)
        print(f"plot written to {args.plot}")
    return 0


def _measure(scenario) -> dict[str, dict]:
    """Per axis model that needs feedback: the measured longest safe off-times
    (:func:`fleet_sim.margins.measure_axis`) and the terms of the off-time cut
    (:func:`fleet_sim.margins.decompose`), as ``design --json`` shows them."""
    from .margins import decompose, measure

    with _compiling():
        found = measure(scenario)
    parts: dict[int, dict] = {}
    out = {}
    for name, m in found.items():
        spec = scenario.axes[name]
        if id(spec.design) not in parts:
            parts[id(spec.design)] = decompose(spec.model, spec.design.sampling)
        out[name] = {"measured": m.summary(), "decomposition": parts[id(spec.design)]}
    return out


_TERMS = {"shrink": "S* -> S*_used", "arrival": "arrival set E", "reaction": "reaction time"}
_CAUSES = {"sample_period": "sample period", "command_delay": "command delay", "lost_frames": "lost frames",
           "arrival_tolerance": "arrival tolerance"}


def _measure_table(scenario, measured: dict[str, dict]) -> str:
    """The ``--measure`` tables: measured longest safe off-times, then the terms of the cut."""
    fmt = lambda v, spec=".4f": "-" if v is None else format(v, spec)  # noqa: E731
    rows = [("axis", "t_off* s", "t_off used", "safe in W", "used/W", "kept in S*used", "used/S*", "dominant")]
    for name, entry in measured.items():
        m, parts = entry["measured"], entry["decomposition"]
        w, k = m["safe_in_W"], m["kept_in_S_star"]
        more = lambda b: ">" if b["first_unsafe"] is None else ""  # noqa: E731
        rows.append((name, fmt(m["t_off_ideal"]), fmt(m["t_off_used"]), more(w) + fmt(w["longest"]),
                     fmt(w["ratio"], ".3f"), more(k) + fmt(k["longest"]), fmt(k["ratio"], ".3f"),
                     f"{_TERMS[parts['dominant']['term']]} ({_CAUSES[parts['dominant']['cause']]})"))
    lines = _columns(rows)
    tol = next(iter(measured.values()))["measured"]["tolerance"]
    lines += ["", f"longest off-times found safe by search in the engine (bracket to {tol:g} relative; worst-case "
                  "adversary, the scenario's clock, every drone sampled at each tick):",
              "  safe in W: no excursion out of W; kept in S*used: also inside S*_used at every tick without a plan",
              "  (what the design's on-phase guarantee starts from); f_d* makes the min-max plans exact and ends "
              "the final (nominal) plan at one point of E", ""]
    head = ("axis", "term", *(_CAUSES[c] for c in _CAUSES), "sum s")
    rows = [head]
    for name, entry in measured.items():
        terms = entry["decomposition"]["terms"]
        for term, parts in terms.items():
            rows.append((name, _TERMS[term], *(f"{parts[c]:.4f}" for c in _CAUSES), f"{sum(parts.values()):.4f}"))
    lines += _columns(rows)
    lines += ["", "off-time cut t_off*(0) -> t_off used by term (causes added in the order of the columns; "
                  "the parts add up to the cut)"]
    return "\n".join(lines)


def _columns(rows) -> list[str]:
    """Rows of cells as aligned text lines (first column left, the others right), a rule under the head."""
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.rjust(w) if i else c.ljust(w) for i, (c, w) in enumerate(zip(r, widths))) for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return lines


def _wind_statistics(scenario) -> dict[str, tuple[float | None, float | None]]:
    """Per axis model: the share of time the scenario's wind puts ``|d|`` beyond its
    ``dmax``, and the ``dmax`` (m/s^2) covering ``|d|`` to ``wind.COVER_LEVEL``; None
    for the worst-case adversary (its ``|d|`` is ``dmax``)."""
    from .wind import axis_disturbance, wind_config

    if scenario.wind.get("model") == "worst-case":
        return {name: (None, None) for name in scenario.axes}
    config = wind_config(scenario.wind, dt=scenario.dt)
    return {name: axis_disturbance(config, spec.component, spec.drag, spec.model.dmax)
            for name, spec in scenario.axes.items()}


def _commands_table(scenario, costs) -> str:
    """What each ``[channel] commands`` mode costs: frames and bits per sample, off-time."""
    rows = [("commands", "cmd frames/sample", "bits/sample", "t_off used s", "duty", "")]
    for mode, c in costs.items():
        rows.append((mode, f"<= {c['command_frames_per_sample']}", f"<= {c['bits_per_sample']:.0f}",
                     "-" if c["t_off_used"] is None else f"{c['t_off_used']:.4f}",
                     "-" if c["duty"] is None else f"{c['duty']:.3f}",
                     ("refused" if c["refused"] else "") + (" (used)" if mode == scenario.channel.commands else "")))
    lines = [""] + _columns(rows)
    overhead = ", one radio packet each" if scenario.channel.constrained else ""
    lines.append(f"bits/sample: the longest telemetry frame and the command frames{overhead}; t_off used: the "
                 "shortest over the axes")
    for mode, c in costs.items():
        if c["refused"]:
            lines.append(f"{mode} refused: {c['refused']}")
    return "\n".join(lines)


def _linear_table(scenario) -> str:
    """The saturated linear baseline per axis: gain, closed-loop poles, invariant set."""
    rows = [("axis", "gain K", "|poles| per period", "invariant set", "")]
    for name, spec in scenario.axes.items():
        lin = spec.linear
        if lin is None:
            continue
        size = (lin.level / lin.level_in_W) ** 0.5
        rows.append((name, " ".join(f"{k:.4g}" for k in lin.K), " ".join(f"{abs(p):.4f}" for p in lin.poles),
                     f"x'Px <= {lin.level:.4g}", f"{size:.3f} of the largest inside W"))
    lines = [""] + _columns(rows)
    lines.append("continuous-linear: u = sat(-K x, umax) held over each period; K from the discrete LQR on the "
                 "ZOH axis (Q = diag(1/w_i^2), w_i the half-extents of W; R = 1/umax^2); violations count from "
                 "entering the invariant set")
    return "\n".join(lines)


def _design_table(scenario, wind) -> str:
    from .wind import COVER_LEVEL, beyond_dmax, wind_config

    cover = f"dmax {100 * COVER_LEVEL:g}%"
    rows = [("axis", "n", "v_max", "t_max s", "t_off* s", "t_max used", "t_off used", "final", "duty", "feedback",
             "dmax", "P(|d|>dmax)", cover)]
    for name, spec in scenario.axes.items():
        s = spec.design.summary()
        m = s["margins"]
        fmt = lambda v: "-" if v is None else f"{v:.4f}"  # noqa: E731
        share, covering = wind[name]
        rows.append((name, str(s["n"]), f"{s['v_max']:.4g}", fmt(s["t_max"]), fmt(s["t_off"]),
                     fmt(m["t_max_used"]), fmt(m["t_off_used"]), f"{m['arrival_samples']} Ts", f"{s['duty']:.3f}",
                     "needed" if s["feedback_needed"] else "never again", f"{spec.model.dmax:.4g}",
                     "-" if share is None else f"{share:.3g}", "-" if covering is None else f"{covering:.4g}"))
    lines = _columns(rows)
    ch = scenario.channel
    lines.append("")
    delay = " (a command acts at the next sample tick)" if scenario.timing.delay_ticks else ""
    lines.append(f"margins for feedback at {ch.sample_rate:g} Hz, latency {ch.latency:g} s{delay}, "
                 f"{scenario.policy.lost_frames} lost frame(s), arrival tolerance "
                 f"{scenario.policy.arrival_tolerance:g}")
    lines.append("duty = t_max used / (t_max used + t_off used): worst-case fraction of time the link is on")
    lines.append("final: a plan that arrives within this many sample periods Ts (arrival_samples) ends the "
                 "on-phase and runs open loop, without samples")
    model = scenario.wind.get("model", "none")
    if model == "worst-case":
        lines.append("wind worst-case: the adversary's |d| is dmax, never beyond")
    else:
        mode = beyond_dmax(scenario.wind)
        how = wind_config(scenario.wind, dt=scenario.dt).share_basis
        lines.append(f"P(|d|>dmax): share of time the wind puts d = drag x wind beyond dmax ({model}: {how})")
        lines.append(f"{cover}: the dmax that |d| stays within {100 * COVER_LEVEL:g} % of the time")
        if mode == "apply":
            lines.append("beyond_dmax = apply: where |d| > dmax the wind acts in full and the guarantee "
                         "does not cover that time")
        elif mode == "clip":
            lines.append("beyond_dmax = clip: runs bound d to dmax (a check of the theory, not of this wind)")
    return "\n".join(lines)


def _run(args) -> int:
    from .runner import run_scenario

    with _compiling():
        return run_scenario(args.scenario, out=args.out, seed=args.seed, tlog=args.tlog,
                            progress=not args.quiet, intervals=args.intervals,
                            command=args.command_line, mavlink=args.mavlink, speed=args.speed)


def _sweep(args) -> int:
    from .sweep import sweep_command

    return sweep_command(args)


def _compare(args) -> int:
    from .compare import run_compare

    with _compiling():
        return run_compare(args.scenario, out=args.out, seed=args.seed, command=args.command_line)


class _compiling:
    """Say when numba compiles the kernels (a fresh install's first run), and how long it took.

    On stdout: stderr holds nothing but the one line of an error, and the compilation
    may come before an input is found bad (the offline design compiles kernels too).
    """

    def __enter__(self):
        from .compiling import CompileWatch

        self.watch = CompileWatch(on_start=lambda: print(
            "fleet-sim: compiling the simulation kernels (first run only: they are kept in numba's cache) ...",
            flush=True))
        self.watch.__enter__()
        return self.watch

    def __exit__(self, kind, *exc):
        self.watch.__exit__(kind, *exc)
        if self.watch.count and kind is None:
            print(f"fleet-sim: kernels compiled in {self.watch.seconds:.1f} s ({self.watch.count} functions)",
                  flush=True)


def _size(args) -> int:
    from .sizing import size_command

    return size_command(args)


def _init(args) -> int:
    from .templates import DEFAULT_TEMPLATE, list_templates, template, write_template

    if args.list:
        templates = list_templates()
        width = max(len(t.name) for t in templates)
        for t in templates:
            extra = f" [sweep of {t.base}, written next to it]" if t.kind == "sweep" else ""
            print(f"{t.name.ljust(width)}  {t.description}{extra}")
        return 0
    chosen = template(args.template or DEFAULT_TEMPLATE)
    try:
        written = write_template(chosen.name, args.file, force=args.force)
    except OSError as exc:  # a folder that cannot be made or written
        raise InputError(f"cannot write {exc.filename or args.file}: {exc.strerror or exc}", key="FILE") from None
    command = "sweep" if chosen.kind == "sweep" else "run"
    print(f"wrote {', '.join(map(str, written))}; run it with: fleet-sim {command} {written[0]}")
    return 0


class _Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line on stderr and exit status 2."""

    def error(self, message: str):
        self.exit(2, f"fleet-sim: error: {message} (see {self.prog} --help)\n")


def _whole(text: str, minimum: int) -> int:
    """A whole number >= ``minimum`` from the command line."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a whole number >= {minimum}, got {text!r}") from None
    if value < minimum:
        raise argparse.ArgumentTypeError(f"must be a whole number >= {minimum}, got {value}")
    return value


def _seed(text: str) -> int:
    """``--seed``: a whole number >= 0."""
    return _whole(text, 0)


def _workers(text: str) -> int:
    """``--workers``: a whole number >= 1."""
    return _whole(text, 1)


def _speed(text: str) -> float:
    """``--speed``: times real time, a number > 0 or ``inf`` (as fast as possible)."""
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be a number > 0 (times real time) or inf, got {text!r}")
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="fleet-sim", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"fleet-sim {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("design", help="offline design of every axis model of a scenario")
    p.add_argument("scenario", help="scenario file (TOML)")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.add_argument("--plot", metavar="FILE.png", help="draw W, S*, the switching curve and A_D(t_off)")
    p.add_argument("--measure", action="store_true",
                   help="also search the engine for the longest safe off-time of every axis, and split the "
                        "off-time cut into the terms of the margin")
    p.set_defaults(func=_design)

    p = sub.add_parser("run", help="simulate a scenario and write its report")
    p.add_argument("scenario", help="scenario file (TOML)")
    p.add_argument("--out", default=None, help="output folder (default: out/NAME)")
    p.add_argument("--seed", type=_seed, default=None, help="override the scenario's seed (>= 0)")
    p.add_argument("--tlog", default=None, help="write every MAVLink frame to this .tlog file")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--intervals", choices=("auto", "csv", "parquet"), default="auto",
                   help="the interval table as CSV, Parquet, or auto (default: CSV up to 200,000 phases)")
    p.add_argument("--mavlink", default=None, metavar="ADDRESS",
                   help="stream the fleet live to a ground station, e.g. udpout:127.0.0.1:14550")
    p.add_argument("--speed", type=_speed, default=None, metavar="X",
                   help="with --mavlink: X times real time (default 1; inf: as fast as possible)")
    p.set_defaults(func=_run)

    p = sub.add_parser("sweep", help="a grid of scenario variants with replicates (resumable)")
    p.add_argument("sweep", help="sweep file (TOML)")
    p.add_argument("--out", required=True, help="output folder (results.csv, results.parquet, runs/)")
    _where_and_quiet(p, workers_type=_workers)
    p.set_defaults(func=_sweep)

    p = sub.add_parser("compare", help="the scenario under every link policy, side by side")
    p.add_argument("scenario", help="scenario file (TOML)")
    p.add_argument("--out", default=None, help="output folder (default: out/NAME-compare)")
    p.add_argument("--seed", type=_seed, default=None, help="override the scenario's seed (>= 0)")
    p.set_defaults(func=_compare)

    p = sub.add_parser("size", help="the smallest bitrate that carries each fleet size safely, or the largest "
                                    "fleet a bitrate carries (resumable)")
    p.add_argument("scenario", help="scenario file (TOML)")
    question = p.add_mutually_exclusive_group(required=True)
    question.add_argument("--drones", default=None, help="fleet sizes, a comma list, e.g. 10,50,100: find the "
                                                         "smallest bitrate of each")
    question.add_argument("--bitrate", default=None, help="air bitrates (bit/s), a comma list, e.g. 250000 or "
                                                          "250k,1M: find the largest fleet of each")
    p.add_argument("--policies", default=None, help="link policies, a comma list (default: intermittent,continuous)")
    p.add_argument("--seeds", default="3", help="search seeds, seed+0, 1, ... (default: 3)")
    p.add_argument("--holdout", default=None,
                   help="held-out seeds that must pass the answer, the next ones after the search seeds; "
                        "0: no validation (default: 30, fleet_sim.sizing.DEFAULT_HOLDOUT; all passing bound "
                        "the share of failing runs below 9.5 %% at 95 %% confidence)")
    p.add_argument("--target-misses", default=None, metavar="RATE",
                   help="deadline misses per drone-hour allowed, e.g. 1/drone-hour (default: none at all)")
    p.add_argument("--tolerance", default="0.02", help="stop when hi/lo <= 1 + tolerance (default: 0.02)")
    p.add_argument("--duration", default=None, metavar="S", help="override the scenario's duration (s)")
    p.add_argument("--out", default=None, help="output folder (default: out/NAME-size)")
    _where_and_quiet(p, workers_type=str)  # checked by the sizing, which names the flag
    p.set_defaults(func=_size)

    p = sub.add_parser("init", help="write a commented example scenario to start from")
    p.add_argument("template", nargs="?", default=None, help="template name (default: fleet-10); see --list")
    p.add_argument("file", nargs="?", default=None, help="file or folder to write (default: ./TEMPLATE.toml)")
    p.add_argument("--list", action="store_true", help="list the templates with a line on each")
    p.add_argument("--force", action="store_true", help="overwrite existing files")
    p.set_defaults(func=_init)
    return parser


def _where_and_quiet(p: argparse.ArgumentParser, workers_type) -> None:
    """``--workers N | --cluster ADDRESS`` and ``--quiet`` of the commands that run many simulations."""
    where = p.add_mutually_exclusive_group()
    where.add_argument("--workers", type=workers_type, default=None, help="local processes (default: all cores)")
    where.add_argument("--cluster", default=None, metavar="ADDRESS", help="an existing Dask scheduler")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, --version, or a bad flag (its one line is printed)
        return int(exc.code or 0)
    args.command_line = ["fleet-sim", *(sys.argv[1:] if argv is None else argv)]
    try:
        with warnings.catch_warnings(record=True) as caught:
            status = args.func(args)
    except InputError as exc:  # bad input: this one line, nothing else
        print(f"fleet-sim: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("fleet-sim: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # output piped into a command that stopped reading
        sys.stderr.close()
        return 0
    for line in dict.fromkeys(f"{w.category.__name__}: {w.message}" for w in caught):
        print(f"fleet-sim: warning: {line}", file=sys.stderr)
    return status


def entry() -> None:
    """The ``fleet-sim`` command: :func:`main`, then the process ends at once.

    After a run the interpreter's own teardown (freeing every module, the loaded
    kernels and the arrays) takes about half a second on the 2-core benchmark
    machine, with nothing left to save: every output file is closed and every
    worker stopped before :func:`main` returns. So the standard streams are flushed
    and the process exits without it.

    OpenBLAS (numpy's and scipy's linear algebra) runs on one thread unless
    ``OPENBLAS_NUM_THREADS`` says otherwise: fleet-sim's matrices are 2 x 2 to 4 x 4,
    and the library's idle threads spin after each call, taking CPU from the
    simulation's threads (0.3-0.8 s of CPU in a 2000-drone run on 2 cores).
    Likewise the compiled pass's OpenMP threads sleep when they wait for work
    (``OMP_WAIT_POLICY=PASSIVE`` unless set): spinning, a waiting thread takes a core
    from the Python work between two chunks, the figure workers and, on a busy machine,
    the other processes (figures in ``benchmarks/README.md``, "Engine as a user
    measures it").
    """
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy loads its BLAS
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # before numba loads OpenMP
    status = main()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (BrokenPipeError, ValueError):  # a reader that stopped, a closed stream
            pass
    os._exit(status)


if __name__ == "__main__":  # pragma: no cover
    entry()
