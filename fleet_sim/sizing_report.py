"""The report of ``fleet-sim size``: sentences, the table, the method, ``sizing.png``."""

from __future__ import annotations

import math
from pathlib import Path

import pandas as pd

from .sizing import (BASELINES, CONFIDENCE, MAX_ROUNDS, MAX_STEPS, REFERENCE_BITRATE, WIDEN, SizeRequest,
                     fail_share_bound, format_bitrate)
from .scenario import source_of
from .store import Tally

__all__ = ["fleet_sentence", "bitrate_sentence", "terminal_summary", "write_report"]


def _held_out(r) -> str:
    """What the held-out seeds said of one row's answer, in a few words ('' without validation)."""
    if not r["found"] or not r["holdout"] or not isinstance(r["holdout_seeds"], str) or not r["holdout_seeds"]:
        return ""
    passed = f"{int(r['holdout_passed'])}/{int(r['holdout'])} held-out runs passed (seeds {r['holdout_seeds']})"
    bound = r.get("holdout_fail_share_hi", math.nan)
    if r["confirmed"] and isinstance(bound, float) and math.isfinite(bound):
        passed += f"; a run fails with probability below {100 * bound:.2g} %, 95 % confidence"
    return f" ({passed})" if r["confirmed"] else f" (not confirmed: {passed})"


def _ratios(part: pd.DataFrame, what) -> list[str]:
    """Each policy's answer against each continuous baseline in the table (``what(value, baseline)``)."""
    baselines = [b for b, _ in BASELINES]
    return [f"{r['policy']}: {what(r[column], baseline)}" for _, r in part.iterrows() for baseline, column in BASELINES
            if r["policy"] not in baselines and column in r and math.isfinite(r[column])]


def _sentence(part: pd.DataFrame, head: str, answer, missing, ratio) -> str:
    """``head`` and each row's ``answer(r)`` (``missing(r)`` where none was found), in policy
    order, with the ratios to the continuous baselines (``ratio(value, baseline)``)."""
    said = []
    for i, (_, r) in enumerate(part.iterrows()):
        feedback = " feedback" if i == 0 else ""
        said.append(f"{answer(r)} with {r['policy']}{feedback}{_held_out(r)}" if r["found"] else
                    f"{missing(r)} with {r['policy']}{feedback}")
    ratios = _ratios(part, ratio)
    return head + ", ".join(said) + (f" ({'; '.join(ratios)})" if ratios else "") + "."


def fleet_sentence(part: pd.DataFrame) -> str:
    """One sentence for one fleet size (rows of the sizing table of that size, in policy order)."""
    n = int(part["drones"].iloc[0])
    return _sentence(part, f"{n} drone{'s' if n != 1 else ''} need{'s' if n == 1 else ''} ",
                     lambda r: format_bitrate(r["min_bitrate"]), lambda r: "no bitrate found",
                     lambda v, b: f"{100 * v:.0f} % of {b}")


def bitrate_sentence(part: pd.DataFrame) -> str:
    """One sentence for one bitrate (rows of the fleet table of that bitrate, in policy order)."""
    def fleet(r) -> str:
        n = int(r["max_drones"])
        return f"{n} drone{'s' if n != 1 else ''}"

    return _sentence(part, f"{format_bitrate(part['bitrate'].iloc[0])} carries ", fleet,
                     lambda r: "no fleet (not even 1 drone)", lambda v, b: f"{v:.2f}x the fleet of {b}")


def _sentences(sizing: pd.DataFrame) -> list[str]:
    if "max_drones" in sizing:
        return [bitrate_sentence(part) for _, part in sizing.groupby("bitrate", sort=True)]
    return [fleet_sentence(part) for _, part in sizing.groupby("drones", sort=True)]


def _rate(r) -> str:
    if not isinstance(r["holdout_seeds"], str) or not r["holdout_seeds"]:
        return "-"
    return f"{r['holdout_miss_rate']:.3g} [{r['holdout_rate_lo']:.3g}, {r['holdout_rate_hi']:.3g}]"


def _table_rows(sizing: pd.DataFrame) -> tuple[list[str], list[list]]:
    """Header and rows of the report's table (bitrates with k/M prefixes)."""
    inverse = "max_drones" in sizing
    if inverse:
        header = ["bitrate", "policy", "max drones", "necessary fleet", "worst-case fleet"]
    else:
        header = ["drones", "policy", "min bitrate", "necessary", "of necessary", "worst case"]
    header += ["duty", "design duty", "bits/sample", "cmd frames/sample", "drones on mean / p99 / peak",
               "early wakes", "fleets run" if inverse else "bitrates run", "per-seed range", "held-out passed",
               f"held-out misses/drone-h [{100 * CONFIDENCE:g} %]"]
    ratios = [(b, c) for b, c in BASELINES if c in sizing]
    header += [f"of {b}" for b, _ in ratios]
    rows = []
    for _, r in sizing.iterrows():
        if inverse:
            row = [format_bitrate(r["bitrate"]), r["policy"], int(r["max_drones"]) if r["found"] else "none",
                   f"{r['necessary_drones']:.1f}", f"{r['worst_case_drones']:.1f}"]
            band = f"{r['seed_band_lo']:.0f}-{r['seed_band_hi']:.0f}" if math.isfinite(r["seed_band_lo"]) else "-"
        else:
            row = [int(r["drones"]), r["policy"], format_bitrate(r["min_bitrate"]) if r["found"] else "not found",
                   format_bitrate(r["necessary_bps"]), _times(r["ratio_to_necessary"]),
                   format_bitrate(r["worst_case_bps"])]
            band = (f"{format_bitrate(r['seed_band_lo'])} - {format_bitrate(r['seed_band_hi'])}"
                    if math.isfinite(r["seed_band_lo"]) else "-")
        held = (f"{int(r['holdout_passed'])}/{int(r['holdout'])} (failing share < "
                f"{100 * r['holdout_fail_share_hi']:.2g} %)" if isinstance(r["holdout_seeds"], str)
                and r["holdout_seeds"] else "-")
        row += [float(r["duty"]), float(r["worst_case_duty"]), float(r["bits_per_sample"]),
                float(r["command_frames_per_sample"]), _occupancy(r),
                f"{r['early_wakes']:.4g}" if math.isfinite(r["early_wakes"]) else "-", int(r["evaluations"]),
                band, held, _rate(r)]
        for _, column in ratios:
            ratio = r[column]
            row.append(("-" if not math.isfinite(ratio) else f"{ratio:.2f}x" if inverse else f"{100 * ratio:.0f} %"))
        rows.append(row)
    return header, rows


def _times(ratio: float) -> str:
    """``1.35x``; ``-`` for NaN."""
    return f"{ratio:.3g}x" if math.isfinite(ratio) else "-"


def _occupancy(r) -> str:
    """Drones on per tick over the runs of the answer: ``mean / p99 / peak``."""
    if not math.isfinite(r["drones_on_mean"]):
        return "-"
    return f"{r['drones_on_mean']:.3g} / {r['drones_on_p99']:.0f} / {r['drones_on_peak']:.0f}"


def _criterion(request: SizeRequest) -> str:
    if request.target is None:
        return "**no deadline miss and no safety violation** in every run"
    return (f"**at most {request.target:g} deadline misses per drone-hour** (over the runs of a bitrate and "
            "fleet, pooled) and no safety violation")


def _method_lines(request: SizeRequest) -> list[str]:
    if request.inverse:
        search = (f"* **Search** on the fleet size (an integer, bracketing): the lower end starts at "
                  f"`min(worst-case fleet, necessary fleet / {WIDEN})` (at least 1) and halves while it fails "
                  "(when 1 drone fails, the bitrate carries no fleet), the upper end starts at "
                  f"`{WIDEN} x necessary fleet` and doubles while it passes (at most {MAX_STEPS} times); then "
                  "integer bisection until the upper end is one drone above the lower. The answer is the "
                  "largest fleet seen to pass.")
        bounds = ("* **Necessary fleet**: the fleet whose necessary average bitrate, `drones x duty x "
                  "sample_rate x bits_per_sample / (1 - 2 latency sample_rate)`, is the bitrate (from reference "
                  "runs of the scenario's own fleet); **worst-case fleet**: the same with the design's "
                  "worst-case duty. Averages both: with `lost_frames` slack more drones can fit than the "
                  "necessary fleet, with bursts of links on at once fewer than the worst-case fleet.")
    else:
        search = (f"* **Search** (bracketing, not a grid): the upper end starts at `max(worst case, {WIDEN} x "
                  f"necessary)` and doubles while it fails (at most {MAX_STEPS} times), the lower end starts at "
                  f"`necessary / {WIDEN}` (or at the last failing upper end) and halves while it passes; then "
                  f"geometric bisection until `hi / lo <= 1 + {request.tolerance:g}`. The minimum is the "
                  "smallest bitrate seen to pass.")
        bounds = ("* **Necessary** bitrate: `drones x duty x sample_rate x bits_per_sample / (1 - 2 latency "
                  "sample_rate)`, the reference traffic squeezed into the airtime of the ticks. It assumes a "
                  "sample at every tick of a link-on phase; when the margins allow lost frames, the deadline of "
                  "a sample is `1 + lost_frames` periods and a scheduler may serve a drone less often, so the "
                  "minimum can lie below it. **Worst case**: the same with the design's worst-case duty, "
                  "`max over the axes of t_max_used / (t_max_used + t_off)` (1 for continuous feedback). Both "
                  "bounds are averages over time; when many links are on at once a tick needs more.")
    lines = [
        "## Method", "",
        (f"* **Reference runs** at {REFERENCE_BITRATE:g} bit/s (plenty of capacity, the timing of a "
         "constrained channel) measure the link duty (fraction of time a drone's link is on) and the air bits "
         "per delivered telemetry sample (all traffic: telemetry, commands, heartbeats, radio packet "
         "overhead)."),
        bounds, search,
        ("  The search assumes that feasibility is monotone; it is not strictly (another bitrate or fleet "
         "shifts the scheduler's choices, and with them the times at which the links switch on): "
         "`sizing_runs.csv` lists every run, with the runs and passes of each point."),
    ]
    if request.holdout:
        lines.append(
            f"* **Held-out validation**: the answer is run on {request.holdout} seeds the search never saw (the "
            "next ones after the search seeds). If they pass, it is confirmed; if not, that block joins the "
            "search seeds, the search goes on from the answer, and the new answer is run on the next "
            f"{request.holdout} fresh seeds (at most {MAX_ROUNDS} blocks). A block that passes bounds the "
            f"share of runs that fail at the answer (one-sided {100 * CONFIDENCE:g} %, Clopper-Pearson: "
            f"{100 * fail_share_bound(0, request.holdout):.2g} % for {request.holdout} runs). "
            "The held-out miss rate is the "
            f"block's deadline misses per drone-hour with a two-sided {100 * CONFIDENCE:g} % interval "
            "(Garwood's exact Poisson interval, widened by the over-dispersion of the misses across the runs).")
    lines += [
        ("* **Occupancy** over the runs of the answer (search and held-out seeds): the drones whose link is "
         "on per tick (mean, the 99th percentile and the peak, the largest over the runs), samples granted "
         "per tick likewise (in `sizing.csv`), and the drones the scheduler switched on early (mean per "
         "run)."),
        ("* **Per-seed range**: each search seed's own answer among the points run (its smallest passing "
         "bitrate, or its largest passing fleet), from the lowest to the highest seed: the spread the seeds "
         "leave (the band in `sizing.png`)."),
        "",
        "Data: `sizing.csv` (this table), `sizing_runs.csv` (every run), `runs/` (one file per run).", "",
    ]
    return lines


def write_report(sizing: pd.DataFrame, request: SizeRequest, base, out: Path, tally: Tally | None = None) -> None:
    """``report.md`` and ``sizing.png`` next to the tables."""
    from .loss import loss_sentence
    from .plots import plot_sizing, save_figure
    from .report import markdown_table

    save_figure(plot_sizing(sizing), out / "sizing.png")
    ch = base.channel
    duration = request.duration if request.duration is not None else base.duration
    seeds = ", ".join(str(base.seed + i) for i in range(request.seeds))
    if request.inverse:
        question = (f"The largest fleet that each air bitrate ({', '.join(map(format_bitrate, request.bitrates))}) "
                    f"carries with {_criterion(request)}")
        picture = "largest fleet against bitrate (solid), with the necessary (dashed) and worst-case (dotted) fleets"
    else:
        question = (f"The smallest air bitrate that carries {', '.join(map(str, request.drones))} drones with "
                    f"{_criterion(request)}")
        picture = "minimum bitrate against fleet size (solid), with the necessary (dashed) and worst-case (dotted) bounds"
    lines = [
        f"# {base.name}: bandwidth sizing", "",
        (f"{question}, scenario `{source_of(request.scenario).label}`, under {', '.join(request.policies)} feedback. "
         f"Every point is run for {duration:g} s with the search seed(s) {seeds}"
         f"{' and the held-out blocks that failed and joined them (column `seeds`)' if request.holdout else ''}; "
         "feedback at "
         f"{ch.sample_rate:g} Hz, latency {ch.latency:g} s, scheduler `{base.scheduler.kind}`, margins for "
         f"{base.policy.lost_frames} lost frame(s), {loss_sentence(ch)}."), "",
        "## Results", "",
        *[f"* {s}" for s in _sentences(sizing)], "",
        markdown_table(*_table_rows(sizing)), "",
        f"![{picture}; the shaded band is the per-seed range](sizing.png)", "",
    ]
    first = "bitrate" if request.inverse else "drones"
    label = (lambda r: format_bitrate(r["bitrate"])) if request.inverse else (lambda r: f"{int(r['drones'])} drones")
    notes = [f"* {label(r)}, {r['policy']}: {r['note']}" for _, r in sizing.sort_values(first).iterrows()
             if isinstance(r["note"], str) and r["note"]]
    if notes:
        lines += ["Notes:", "", *notes, ""]
    if tally is not None:
        lines += [f"Runs: {tally.sentence()}.", ""]
    lines += _method_lines(request)
    (out / "report.md").write_text("\n".join(lines))


def terminal_summary(sizing: pd.DataFrame, out: Path) -> str:
    """One line per fleet size or bitrate, and the outputs."""
    lines = _sentences(sizing)
    lines.append(f"outputs: {out}/ (sizing.csv, sizing_runs.csv, sizing.png, report.md)")
    return "\n".join(lines)
