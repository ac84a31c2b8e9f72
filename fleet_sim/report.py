"""Markdown reports written next to the data."""

from __future__ import annotations

__all__ = ["run_report", "markdown_table"]


def markdown_table(header: list[str], rows: list[list]) -> str:
    """A GitHub-flavoured Markdown table."""
    def cell(v):
        if v is None:
            return "-"
        if isinstance(v, float):
            return f"{v:.4g}"
        return str(v).replace("|", "\\|")

    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(cell(v) for v in r) + " |" for r in rows]
    return "\n".join(lines)


def run_report(result, s: dict) -> str:
    """``report.md`` of one run."""
    sc = result.scenario
    verdict = ("**No safety violation**: every axis stayed inside its safe region W after it first "
               "entered S*." if s["safety_violations"] == 0 else
               f"**{s['safety_violations']} safety violation(s)**: axes left W after entering S* "
               f"for {s['violation_time_s']:.4g} s in all (worst excess {s['worst_excess']:.3g} of W).")
    parts = [
        f"# {sc.name}: {sc.fleet.drones} drone(s), {sc.policy.kind} feedback",
        "",
        f"{sc.duration:g} s simulated at dt = {sc.dt:g} s, seed {s['seed']}; wind `{s['wind']}`; "
        f"channel {s['channel']}, feedback at {sc.channel.sample_rate:g} Hz while a link is on.",
        "",
        verdict,
        "",
        "## Summary",
        "",
        markdown_table(["quantity", "value"], [
            ["link-on time, all drones (s)", s["comm_time_s"]],
            ["link duty (fraction of time on)", s["link_duty"]],
            ["mean on-phase (s)", s["mean_on_time_s"]],
            ["mean off-phase (s)", s["mean_off_time_s"]],
            ["MAVLink frames", s["messages"]],
            ["bytes on air", s["bytes"]],
            ["offered load (bit/s)", s["offered_load_bps"]],
            ["airtime (s)", s["airtime_s"]],
            ["radio energy (J)", s["energy_j"]],
            ["control effort, integral of |u| dt", s["control_effort"]],
            ["deadline misses", s["deadline_misses"]],
            ["max ||x||/alpha after entering S*", s["max_gauge"]],
            ["share of steps where wind exceeded dmax (clipped)", s["wind_clipped_fraction"]],
        ]),
        "",
        "## Axis designs and measured phases",
        "",
        markdown_table(
            ["axis", "t_max (s)", "t_off* (s)", "t_max used", "t_off used", "mean on (s)", "mean off (s)",
             "min off (s)", "violations", "max gauge", "wind clipped"],
            [[n, a["t_max"], a["t_off_ideal"], a["t_max_used"], a["t_off_used"], a["mean_on_time_s"],
              a["mean_off_time_s"], a["min_off_time_s"], a["violations"], a["max_gauge"],
              a["wind_clipped_fraction"]] for n, a in s["axes"].items()]),
        "",
        "`t_max`, `t_off*` are the paper's ideal values (eqs. 12, 14); the used values carry the margins "
        "for sampled feedback (sample period, latency, arrival tolerance).",
        "",
        "## Figures",
        "",
        "State trajectory of the first drone with W and S* (the paper's Fig. 2):",
        "",
        "![trajectory](trajectory.png)",
        "",
        "Feedback link on/off per drone:",
        "",
        "![timeline](timeline.png)",
        "",
        "Distribution of ||x||/alpha (W-gauge) over all axes after they entered S*:",
        "",
        "![gauge](gauge.png)",
        "",
        "Energy: radio power while the link is on (tx power "
        f"{sc.energy.tx_power:g} W for the whole link-on time on an unconstrained channel).",
        "",
    ]
    if s["axes_outside_X0"]:
        parts.insert(6, f"**{s['axes_outside_X0']} axis state(s) were outside the null-controllable region "
                        "X_0**: no admissible feedback can bring them back (Lemma 12).\n")
    return "\n".join(parts)
