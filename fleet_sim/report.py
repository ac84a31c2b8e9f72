"""Markdown reports written next to the data."""

from __future__ import annotations

__all__ = ["run_report", "markdown_table", "beyond_dmax_notes", "loss_paragraph", "percent", "timeseries_view",
           "TIMESERIES_PHASES"]

from .loss import loss_sentence

TIMESERIES_PHASES = 12
"""On/off phases of its first axis that ``timeseries.png`` shows of the first recorded drone."""


def timeseries_view(result) -> tuple[int, float] | None:
    """What ``timeseries.png`` shows: the first recorded drone and the end (s) of the
    window from ``t = 0`` that holds the first :data:`TIMESERIES_PHASES` on/off phases of
    its first axis (the whole run if it has fewer); ``None`` when nothing was recorded."""
    from .metrics import recorded_drones

    drones = recorded_drones(result)
    if not drones:
        return None
    iv = result.intervals
    ends = iv["end"].to_numpy()[((iv["drone"] == drones[0]) & (iv["axis"] == result.axis_names[0])).to_numpy()]
    end = float(ends[TIMESERIES_PHASES - 1]) if ends.size >= TIMESERIES_PHASES else float(result.totals["duration"])
    return drones[0], end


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
        *_beyond_dmax_paragraph(s),
        *loss_paragraph(sc, s),
        "## Summary",
        "",
        markdown_table(["quantity", "value"], [
            ["link-on time, all drones (s)", s["comm_time_s"]],
            ["link duty (fraction of time on)", s["link_duty"]],
            ["mean on-phase (s)", s["mean_on_time_s"]],
            ["mean off-phase (s)", s["mean_off_time_s"]],
            ["MAVLink frames", s["messages"]],
            ["MAVLink bytes", s["bytes"]],
            ["air load with radio packet overhead (bit/s)", s["air_load_bps"]],
            ["airtime (s)", s["airtime_s"]],
            ["radio energy (J)", s["energy_j"]],
            ["control effort, integral of |u| dt", s["control_effort"]],
            ["deadline misses", s["deadline_misses"]],
            ["max ||x||/alpha after entering S*", s["max_gauge"]],
            [f"axis-steps where the wind's |d| exceeded dmax (beyond_dmax = {s['beyond_dmax'] or '-'})",
             percent(s["beyond_dmax_share"])],
        ]),
        "",
        "## Axis designs and measured phases",
        "",
        markdown_table(
            ["axis", "t_max (s)", "t_off* (s)", "t_max used", "t_off used", "mean on (s)", "mean off (s)",
             "min off (s)", "violations", "max gauge", "beyond dmax"],
            [[n, a["t_max"], a["t_off_ideal"], a["t_max_used"], a["t_off_used"], a["mean_on_time_s"],
              a["mean_off_time_s"], a["min_off_time_s"], a["violations"], a["max_gauge"],
              percent(a["beyond_dmax_share"])] for n, a in s["axes"].items()]),
        "",
        "`t_max`, `t_off*` are the paper's ideal values (eqs. 12, 14); the used values carry the margins "
        "for sampled feedback (sample period, latency, arrival tolerance).",
        "",
        *_commands_section(sc, s),
        "## Figures",
        "",
        "State trajectory of the first drone with W and S* (the paper's Fig. 2):",
        "",
        "![trajectory](trajectory.png)",
        "",
        *_timeseries_lines(result),
        "Feedback link on/off per drone:",
        "",
        "![timeline](timeline.png)",
        "",
        "Distribution of ||x||/alpha (W-gauge) over all axes after they entered S*:",
        "",
        "![gauge](gauge.png)",
        "",
        _energy_note(sc, s),
        "",
        _tables_note(result, s),
        "",
    ]
    if s["scheduler"] is not None:  # the channel section goes before the axis table
        at = parts.index("## Axis designs and measured phases")
        parts[at:at] = _channel_section(result, s)
    return _finish(parts, s)


_SWITCHED = {"commanded": "by the ground station (a COMMAND_LONG and its COMMAND_ACK each time)",
             "onboard": "on board (only the scheduler's early wake-ups commanded)"}


def _commands_section(sc, s: dict) -> list[str]:
    """What each ``[channel] commands`` mode costs (the design's bounds) next to what this run
    measured with its own mode."""
    from .commands import mode_costs

    costs = mode_costs(sc)
    rows = []
    for mode, c in costs.items():
        used = mode == s["commands"]
        measured = (f"{s['command_frames_per_sample']:.3g} / {s['bits_per_sample']:.4g}"
                    if used and s["bits_per_sample"] is not None else "")
        rows.append([f"**{mode}**" if used else mode, c["command_frames_per_sample"], c["bits_per_sample"],
                     "refused" if c["refused"] else ("-" if c["t_off_used"] is None else c["t_off_used"]),
                     "-" if c["duty"] is None else c["duty"], measured])
    lines = ["## Commands: frames, bits and off-time per mode", "",
             markdown_table(["commands", "command frames / sample (at most)", "bits / sample (at most)",
                             "t_off used (s)", "design duty", "this run: frames / bits per sample"], rows), "",
             (f"This run used `{s['commands']}`, its links switched {_SWITCHED[s['switching']]}. "
              "Bits per sample at most: the longest telemetry frame and the "
              "command frames" + (", one radio packet each" if sc.channel.constrained else "") +
              "; measured: all air bits (heartbeats and link switches included) per delivered sample. "
              "`plan` carries the whole plan in the one command (the control of `exact`); `at-samples` "
              "defers switches and arrivals to the next tick, which the margins pay for in off-time."), ""]
    for mode, c in costs.items():
        if c["refused"]:
            lines += [f"* `{mode}` is refused for this scenario: {c['refused']}"]
    return lines + [""] if any(c["refused"] for c in costs.values()) else lines


def _timeseries_lines(result) -> list[str]:
    """The report's lines on ``timeseries.png`` (none when no drone was recorded)."""
    view = timeseries_view(result)
    if view is None:
        return []
    drone, end = view
    whole = end >= result.totals["duration"]
    window = "over the whole run" if whole else f"over its first {end:.3g} s ({TIMESERIES_PHASES} phases of its " \
                                                 f"axis {result.axis_names[0]})"
    return [f"State and input of drone {drone} against time {window}, feedback phases shaded, each off-phase "
            "bracketed by the t_off used and each on-phase after one by the t_max used (the paper's figures of "
            "the state over time; the whole run of the recorded drones: `fleet_sim.run(...).timeseries()`):",
            "", "![timeseries](timeseries.png)", ""]


def _tables_note(result, s: dict) -> str:
    name = s.get("intervals_file", "intervals.csv")
    how = (" (Parquet: a large run; read it with `pandas.read_parquet`)" if name.endswith(".parquet") else "")
    return (f"Tables: `{name}` holds every on/off phase ({len(result.intervals)} in all){how}; `axes.csv` and "
            "`drones.csv` the per-axis and per-drone figures; `summary.json` the summary.")


def percent(share: float) -> str:
    """A share (0..1) as a percentage for people: "23.6 %", "0.21 %", "0 %"."""
    value = 100.0 * share
    if value == 0:
        return "0 %"
    return f"{value:.1f} %" if value >= 10 else f"{value:.2g} %"


def beyond_dmax_notes(s: dict) -> list[str]:
    """Plain sentences on the theory's assumption ``|d| <= dmax`` in the run summarised by
    ``s`` (the ``summary.json`` dict): per axis whose wind exceeded ``dmax``, how often and
    what it means (applied: the guarantee does not cover those steps; clipped: the run
    checks the theory, not this wind). Empty when the wind cannot exceed ``dmax``
    (none, worst-case)."""
    mode = s["beyond_dmax"]
    if mode is None:
        return []
    notes = []
    for name, a in s["axes"].items():
        share = a["beyond_dmax_share"]
        if a["beyond_dmax_steps"] == 0:
            continue
        head = f"wind exceeded dmax on {percent(share)} of the steps of axis {name}"
        if mode == "clip":
            notes.append(f"{head} and was clipped to dmax there (beyond_dmax = clip): the run checks "
                         "the theory, not this wind")
        else:
            v = a["violations"]
            after = (f"{v} safety violation{'s' if v != 1 else ''} followed" if v
                     else "no safety violation followed in this run")
            notes.append(f"{head}: the guarantee does not cover those steps; {after}")
    if not notes:
        notes.append("the wind's |d| stayed within dmax on every step of every axis: the theory's "
                     "assumption held")
    return notes


def _beyond_dmax_paragraph(s: dict) -> list[str]:
    """The notes of :func:`beyond_dmax_notes` as a paragraph, led by a plain verdict."""
    notes = beyond_dmax_notes(s)
    if not notes:
        return []
    if s["beyond_dmax_steps"] == 0:
        lead = "**Wind within dmax**:"
    elif s["beyond_dmax"] == "clip":
        lead = "**Wind clipped to dmax**:"
    else:
        lead = "**The theory's assumption |d| <= dmax failed**:"
    return [f"{lead} " + "; ".join(notes) + ".", ""]


def loss_paragraph(sc, s: dict) -> list[str]:
    """Frame loss of a lossy run: the model, and the bursts of lost samples against the
    ``lost_frames`` slack of the design (empty without loss)."""
    if not sc.channel.lossy:
        return []
    b = s["loss_bursts"]
    L = b["slack"]
    if b["count"]:
        hist = ", ".join(f"{n}: {c}" for n, c in b["histogram"].items())
        bursts = (f"{b['count']} burst(s) of consecutive lost samples, mean {b['mean']:.3g} and longest "
                  f"{b['longest']} sample(s); **{b['longer_than_slack']} ({percent(b['share_longer_than_slack'])}) "
                  f"longer than the {L} lost frame(s) the margins allow for**, each a deadline miss for a drone "
                  f"sampled at every tick (bursts by length: {hist}).")
    else:
        bursts = "no sample was lost."
    return [f"**Frame loss**: {loss_sentence(sc.channel)}; {s['lost_frames']} frame(s) lost, {bursts} "
            "Per drone: `loss_bursts`, `longest_loss_burst`, `loss_bursts_beyond_slack` in `drones.csv`.", ""]


def _energy_note(sc, s: dict) -> str:
    if s["scheduler"] is None:
        return ("Energy: radio power while the link is on (tx power "
                f"{sc.energy.tx_power:g} W for the whole link-on time on an unconstrained channel).")
    return (f"Energy: each drone's radio at {sc.energy.tx_power:g} W for the airtime of the frames it sends "
            f"({s['radio_tx_energy_j']:.4g} J in all) and {sc.energy.rx_power:g} W for the airtime of the frames "
            f"sent to it ({s['radio_rx_energy_j']:.4g} J).")


def _channel_section(result, s: dict) -> list[str]:
    """The shared channel: capacity, utilisation, delays, misses, airtime by message type."""
    sc = result.scenario
    q = s["queue_delay_s"]
    if s["deadline_misses"]:
        verdict = (f"**{s['deadline_misses']} deadline miss(es)** on {s['drones_with_misses']} drone(s): "
                   f"{s['miss_delay_s']:.4g} s late in all, the longest {s['max_miss_delay_s']:.4g} s. A drone "
                   "without its sample keeps its last plan (u = 0 once it has arrived) and keeps asking; "
                   "the guarantee no longer holds while it waits"
                   + (f", and {s['safety_violations']} safety violation(s) followed." if s["safety_violations"]
                      else "; no safety violation followed in this run."))
    else:
        verdict = "**No deadline miss**: every drone got each sample by its deadline."
    if s["samples_per_tick"] == 0:
        verdict = ("**The channel cannot carry one sample in a tick** (a tick holds "
                   f"{result.channel['budget_bytes']:.0f} bytes of airtime): no drone can be served. " + verdict)
    air = s["airtime_by_type_s"] or {}
    return [
        "## Shared channel",
        "",
        f"{sc.channel.bitrate:g} bit/s half-duplex, `{s['scheduler']}` scheduler, "
        f"{sc.channel.packet_overhead} bytes of overhead per radio packet"
        + (f" (frames packed into packets of up to {sc.channel.max_packet} bytes)" if sc.channel.packing else "")
        + f"; {loss_sentence(sc.channel)}.",
        "",
        verdict,
        "",
        markdown_table(["quantity", "value"], [
            ["capacity: samples per tick (longest telemetry, empty tick)", s["samples_per_tick"]],
            ["airtime used (s)", s["airtime_s"]],
            ["utilisation, mean / peak tick", f"{100 * s['utilisation_mean']:.1f} % / "
                                               f"{100 * s['utilisation_peak']:.1f} %"],
            ["ticks with a backlog", s["backlog_ticks"]],
            ["queueing delay mean / p95 / max (s)", f"{_g(q['mean'])} / {_g(q['p95'])} / {_g(q['max'])}"],
            ["drones on per tick, mean / p99 / peak", _occupancy(s, "drones_on")],
            ["samples granted per tick, mean / p99 / peak", _occupancy(s, "samples_granted")],
            ["drones switched on early", s["early_wakes"]],
            ["lost frames", s["lost_frames"]],
        ]),
        "",
        markdown_table(["airtime by message type", "s", "share"],
                       [[k, v, f"{100 * v / s['airtime_s']:.1f} %" if s["airtime_s"] else "-"]
                        for k, v in air.items()]),
        "",
        "![channel](channel.png)",
        "",
    ]


def _occupancy(s: dict, name: str) -> str:
    """``mean / p99 / peak`` of a per-tick count of the summary ``s``."""
    return f"{s[name + '_mean']:.3g} / {s[name + '_p99']} / {s[name + '_peak']}"


def _g(v) -> str:
    return "-" if v is None else f"{v:.3g}"


def _finish(parts: list[str], s: dict) -> str:
    if s["axes_outside_X0"]:
        parts.insert(6, f"**{s['axes_outside_X0']} axis state(s) were outside the null-controllable region "
                        "X_0**: no admissible feedback can bring them back (Lemma 12).\n")
    return "\n".join(parts)
