"""``fleet-sim compare``: one scenario under every link policy, side by side.

Writes ``compare.csv`` (one row per policy with the summary keys), ``compare.png``
(bar charts), ``compare.md`` (a report page), ``scenario.toml`` and ``metadata.json``
into the output folder, and each policy's run into ``runs/`` (a restart reuses the
runs whose scenario, seed and fleet-sim version are unchanged; see
:mod:`fleet_sim.store`).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import pandas as pd

from .errors import InputError
from .files import check_out_dir, default_out
from .memory import check_memory
from .metrics import summary
from .provenance import Clock
from .scenario import POLICIES, Source, load_scenario, source_of
from .store import Job, RunStore, fingerprint

__all__ = ["applicable", "compare", "compare_jobs", "policy_overrides", "run_compare"]

COLUMNS = ["policy", "safety_violations", "deadline_misses", "max_miss_delay_s", "comm_time_s", "link_duty",
           "messages", "bytes", "offered_load_bps", "air_load_bps", "airtime_s", "utilisation_mean", "lost_frames", "energy_j",
           "control_effort", "mean_on_time_s", "mean_off_time_s", "max_gauge", "commands",
           "command_frames_per_sample", "bits_per_sample"]


def policy_overrides(base, kind: str) -> dict:
    """Scenario overrides that run the scenario ``base`` (loaded) under the link policy ``kind``.

    The baselines get parameters from the scenario's own design when it does not
    set them: ``periodic`` is on for the longest ``t_max`` (used) of its axes and
    off for the shortest ``t_off`` (used), a schedule that the theory keeps safe;
    ``event-triggered`` triggers at half of ``W`` (``threshold = 0.5``).
    ``continuous`` sends one command per sample: on a scenario with ``[channel]
    commands = "exact"`` it runs with ``"plan"`` (the same control, in one frame) where
    every axis is of order 2, and otherwise with ``"at-samples"`` (a plan frame cannot
    carry plans of two or three switches; ``"exact"`` would add a frame at each switch
    and arrival between the samples, up to six a sample near the origin) and final plans
    of one period on the axes of order 3 and 4 that set ``arrival_samples``. A fleet
    that starts ``"staggered"`` (the intermittent policy's first off-phases spread)
    starts ``"together"`` under the other policies, which have no such off-phases.
    """
    own = dict(base.source.get("policy", {}))
    table = {"kind": kind}
    for key in ("arrival_tolerance", "lost_frames"):
        if key in own:
            table[key] = own[key]
    designs = [a.design for a in base.axes.values()]
    if kind == "periodic":
        offs = [d.t_off for d in designs if d.t_off is not None]
        table["on_time"] = own.get("on_time", max(d.t_max_used for d in designs))
        table["off_time"] = own.get("off_time", min(offs) if offs else base.duration)
    elif kind == "event-triggered":
        table["threshold"] = own.get("threshold", 0.5)
    elif kind == "intermittent" and "wake_together" in own:
        table["wake_together"] = own["wake_together"]
    out = {"policy": table}
    if base.fleet.start == "staggered" and kind != "intermittent":  # only its off-phases start staggered
        out["fleet.start"] = "together"
    if kind == "continuous" and base.channel.commands == "exact":
        deep = _deep_axes(base)
        out["channel.commands"] = "at-samples" if deep else "plan"
        for a in deep:  # final plans of one period: the margins of "at-samples" may not allow longer ones
            if "arrival_samples" in base.source.get("axes", {}).get(a, {}):
                out[f"axes.{a}.arrival_samples"] = 1
    return out


def _deep_axes(base) -> list[str]:
    """The axis models of the fleet of ``base`` (loaded) of order 3 or 4."""
    return [a for a in base.fleet.axes if base.axes[a].model.n > 2]


def applicable(base) -> tuple[list[str], dict[str, str]]:
    """The link policies that apply to the scenario ``base`` (loaded), and why each other
    one does not: the saturated linear baseline is designed for axes of order 2 only."""
    deep = _deep_axes(base)
    if not deep:
        return list(POLICIES), {}
    why = f"designed for axes of order 2; axis model {deep[0]!r} has n = {base.axes[deep[0]].model.n}"
    return [k for k in POLICIES if k != "continuous-linear"], {"continuous-linear": why}


def _execute(source: Source, kind: str, overrides: dict, seed: int | None) -> dict:
    """Run the scenario ``source`` under the policy ``kind``; its row of ``compare.csv``."""
    from .runner import simulate

    scenario = load_scenario(source, overrides)
    started = time.perf_counter()
    s = summary(simulate(scenario, seed=seed))
    return {"policy": kind, **{k: s[k] for k in COLUMNS[1:]}, "wall_time_s": time.perf_counter() - started}


def compare_jobs(scenario, policies=None, seed=None, *, base=None) -> list[Job]:
    """One run per policy of ``scenario`` (a file, a Scenario, data or a Source; ``None``:
    every policy that applies, :func:`applicable`), every variant checked (also for
    memory) before the first run; ``base``: the scenario loaded, when the caller has it."""
    source = source_of(scenario)
    base = source.load() if base is None else base
    if policies is None:
        policies = applicable(base)[0]
    jobs = []
    for kind in policies:
        if kind not in POLICIES:
            raise InputError(f"unknown policy {kind!r}; choose from {', '.join(POLICIES)}", key="--policies")
        overrides = policy_overrides(base, kind)
        variant = source.load(overrides)
        check_memory(variant)
        run_seed = variant.seed if seed is None else seed
        jobs.append(Job(kind, {"policy": kind, "seed": run_seed}, fingerprint(variant.source, run_seed),
                        (source, kind, overrides, seed)))
    return jobs


def compare(scenario, policies=None, seed: int | None = None, out=None, *, store: RunStore | None = None,
            command=None) -> pd.DataFrame:
    """Run a scenario under each link policy (same wind, same seed); one row per policy.

    Parameters
    ----------
    scenario : Scenario, str, Path or mapping
        The scenario (:func:`fleet_sim.load`), a scenario file or its data.
    policies : sequence of str, optional
        Link policies (default every one of :data:`~fleet_sim.scenario.POLICIES` that
        applies to the scenario, :func:`applicable`: the others are named with their
        reason in ``attrs["not_run"]``, ``compare.md`` and on the terminal); the
        baselines take their parameters from the scenario's design
        (:func:`policy_overrides`).
    seed : int, optional
        Overrides the scenario's seed.
    out : str or Path, optional
        Keep each policy's run in ``out/runs/`` (the run store: a run whose scenario,
        seed and fleet-sim version are unchanged is reused) and write ``compare.csv``,
        ``compare.png``, ``compare.md``, ``scenario.toml`` and ``metadata.json`` there,
        as ``fleet-sim compare`` does.
    store : RunStore, optional
        Without ``out``: keep and reuse the runs in this store.
    command : sequence of str, optional
        The command line, for ``metadata.json``.

    Returns
    -------
    pandas.DataFrame
        One row per policy: ``policy``, the summary figures (``safety_violations``,
        ``deadline_misses``, ``comm_time_s`` (s), ``link_duty``, ``messages``,
        ``offered_load_bps`` and ``air_load_bps`` (bit/s), ``energy_j`` (J), ...) and
        the run's ``wall_time_s``. With ``out``, ``attrs["tally"]`` says how many runs
        were reused and computed.
    """
    clock = Clock()
    source = source_of(scenario)
    base = source.load()
    policies, not_run = applicable(base) if policies is None else (policies, {})
    # every variant valid and in memory before the folder is made
    jobs = compare_jobs(source, policies, seed, base=base)
    if out is None:
        table = _table(jobs, store)
    else:
        out = check_out_dir(out)
        with RunStore(out / "runs", _execute, workers=0) as kept:
            table = _table(jobs, kept)
        table.attrs["tally"] = kept.tally
    table.attrs["not_run"] = not_run
    if out is not None:
        _write_folder(table, source, base, out, clock, command, seed)
    return table


def _table(jobs: list[Job], store: RunStore | None) -> pd.DataFrame:
    """The rows of ``jobs``, from ``store`` (or computed here without one), in job order."""
    rows = store.run(jobs) if store is not None else {job.name: _execute(*job.args) for job in jobs}
    return pd.DataFrame([rows[job.name] for job in jobs])


SHOWN = ["policy", "safety_violations", "deadline_misses", "comm_time_s", "link_duty", "messages",
         "command_frames_per_sample", "offered_load_bps", "air_load_bps", "energy_j", "control_effort",
         "max_gauge"]
"""The columns of the comparison's report table."""


def _write_folder(table: pd.DataFrame, source: Source, scenario, out: Path, clock: Clock, command, seed) -> None:
    """``compare.csv``, ``compare.png``, ``compare.md``, ``scenario.toml`` and ``metadata.json``
    (``scenario``: ``source`` loaded)."""
    from .plots import plot_compare, save_figure
    from .report import markdown_table
    from .runner import write_record

    table.to_csv(out / "compare.csv", index=False)
    save_figure(plot_compare(table), out / "compare.png")
    rows = table[SHOWN].values.tolist()
    ref = table.set_index("policy")
    lines = [f"# {scenario.name}: link policies compared", "",
             f"The scenario `{source.label}` run once per policy (same wind, same seed).", "",
             markdown_table(SHOWN, rows), ""]
    load = "air_load_bps" if ref["air_load_bps"].notna().all() else "offered_load_bps"
    for other, what in (("continuous", "continuous (min-max) feedback"),
                        ("continuous-linear", "the saturated linear controller")):
        if "intermittent" not in ref.index or other not in ref.index:
            continue
        ratio = ref.loc["intermittent", "comm_time_s"] / ref.loc[other, "comm_time_s"]
        air = ref.loc["intermittent", load] / ref.loc[other, load]
        lines += [f"Against {what}: intermittent feedback keeps the link on {100 * ratio:.0f} % of the time and "
                  f"puts {100 * air:.0f} % of its bits on air "
                  f"({ref.loc['intermittent', 'command_frames_per_sample']:.3g} against "
                  f"{ref.loc[other, 'command_frames_per_sample']:.3g} command frames per sample), with "
                  f"{int(ref.loc['intermittent', 'safety_violations'])} safety violation(s) and "
                  f"{int(ref.loc['intermittent', 'deadline_misses'])} deadline miss(es) against "
                  f"{int(ref.loc[other, 'safety_violations'])} and "
                  f"{int(ref.loc[other, 'deadline_misses'])}.", ""]
    lines += [f"Not run: `{kind}` ({why})." for kind, why in table.attrs["not_run"].items()]
    lines += [""] if table.attrs["not_run"] else []
    lines += ["![comparison](compare.png)", "", f"Runs: {table.attrs['tally'].sentence()}.", ""]
    (out / "compare.md").write_text("\n".join(lines))
    write_record(out, scenario, clock, command, scenario.seed if seed is None else seed)


def run_compare(path, out=None, seed=None, command=None) -> int:
    """The ``compare`` command (:func:`compare` into a folder, then the table on the
    terminal); ``command`` is the command line, for ``metadata.json``."""
    from .report import markdown_table

    name = load_scenario(path).name
    out = out if out is not None else default_out(name, "-compare")
    table = compare(path, seed=seed, out=out, command=command)
    tally = table.attrs["tally"]
    print(markdown_table(SHOWN, table[SHOWN].values.tolist()))
    for kind, why in table.attrs["not_run"].items():
        print(f"not run: {kind} ({why})")
    print(f"\n{tally.sentence()}")
    for warning in tally.warnings:
        print(f"fleet-sim: warning: {warning}", file=sys.stderr)
    print(f"outputs: {out}/ (compare.csv, compare.md, compare.png, scenario.toml, metadata.json, runs/)")
    return 0
