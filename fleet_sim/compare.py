"""``fleet-sim compare``: one scenario under every link policy, side by side.

Writes ``compare.csv`` (one row per policy with the summary keys), ``compare.png``
(bar charts) and ``compare.md`` (a report page) into the output folder.
"""

from __future__ import annotations

import time
from pathlib import Path

import pandas as pd

from .errors import InputError
from .memory import check_memory
from .metrics import summary
from .scenario import POLICIES, load_scenario

__all__ = ["compare", "policy_overrides", "run_compare"]

COLUMNS = ["policy", "safety_violations", "deadline_misses", "max_miss_delay_s", "comm_time_s", "link_duty",
           "messages", "bytes", "offered_load_bps", "air_load_bps", "airtime_s", "utilisation_mean", "lost_frames", "energy_j",
           "control_effort", "mean_on_time_s", "mean_off_time_s", "max_gauge"]


def policy_overrides(base, kind: str) -> dict:
    """Scenario overrides that run the scenario ``base`` (loaded) under the link policy ``kind``.

    The baselines get parameters from the scenario's own design when it does not
    set them: ``periodic`` is on for the longest ``t_max`` (used) of its axes and
    off for the shortest ``t_off`` (used), a schedule that the theory keeps safe;
    ``event-triggered`` triggers at half of ``W`` (``threshold = 0.5``).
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
    return {"policy": table}


def compare(path, policies=POLICIES, seed=None) -> pd.DataFrame:
    """Run the scenario at ``path`` under each policy; one row per policy."""
    from .runner import simulate

    rows = []
    base = load_scenario(path)
    variants = {}
    for kind in policies:  # every variant is checked before the first run
        if kind not in POLICIES:
            raise InputError(f"unknown policy {kind!r}; choose from {', '.join(POLICIES)}", key="--policies")
        variants[kind] = load_scenario(path, policy_overrides(base, kind))
        check_memory(variants[kind])
    for kind, scenario in variants.items():
        started = time.perf_counter()
        s = summary(simulate(scenario, seed=seed))
        s["wall_time_s"] = time.perf_counter() - started
        rows.append({"policy": kind, **{k: s[k] for k in COLUMNS[1:]}, "wall_time_s": s["wall_time_s"]})
    return pd.DataFrame(rows)


def run_compare(path, out=None, seed=None) -> int:
    """The ``compare`` command."""
    from .plots import plot_compare, save_figure
    from .report import markdown_table

    name = load_scenario(path).name
    out = Path(out) if out is not None else Path("out") / f"{name}-compare"
    out.mkdir(parents=True, exist_ok=True)
    table = compare(path, seed=seed)
    table.to_csv(out / "compare.csv", index=False)
    save_figure(plot_compare(table), out / "compare.png")
    shown = ["policy", "safety_violations", "deadline_misses", "comm_time_s", "link_duty", "messages",
             "offered_load_bps", "air_load_bps", "energy_j", "control_effort", "max_gauge"]
    rows = table[shown].values.tolist()
    ref = table.set_index("policy")
    lines = [f"# {name}: link policies compared", "",
             f"The scenario `{Path(path).name}` run once per policy (same wind, same seed).", "",
             markdown_table(shown, rows), ""]
    if "intermittent" in ref.index and "continuous" in ref.index:
        ratio = ref.loc["intermittent", "comm_time_s"] / ref.loc["continuous", "comm_time_s"]
        load = "air_load_bps" if ref["air_load_bps"].notna().all() else "offered_load_bps"
        air = ref.loc["intermittent", load] / ref.loc["continuous", load]
        lines += [f"Intermittent feedback keeps the link on {100 * ratio:.0f} % of the time continuous "
                  f"feedback does and puts {100 * air:.0f} % of its bits on air, with "
                  f"{int(ref.loc['intermittent', 'safety_violations'])} safety violation(s) and "
                  f"{int(ref.loc['intermittent', 'deadline_misses'])} deadline miss(es) against "
                  f"{int(ref.loc['continuous', 'safety_violations'])} and "
                  f"{int(ref.loc['continuous', 'deadline_misses'])}.", ""]
    lines += ["![comparison](compare.png)", ""]
    (out / "compare.md").write_text("\n".join(lines))
    print(markdown_table(shown, rows))
    print(f"\noutputs: {out}/ (compare.csv, compare.md, compare.png)")
    return 0
