"""What each ``[channel] commands`` mode costs a scenario: frames and bits per sample, off-time.

Three ways for plans to reach the drones (:data:`fleet_sim.scenario.COMMANDS`):

``plan``        one SET_POSITION_TARGET_LOCAL_NED per sample carries the whole plan (first-arc
                acceleration, switch and arrival instants of every axis), executed on board;
                the control is that of ``exact``, so are the margins.
``at-samples``  one command per sample; a plan's switch and arrival take effect at the next
                sample tick; the design adds the deviation this causes (docs/theory.md
                section 5.12), which costs off-time.
``exact``       the command answering each sample and one more at every plan switch and
                arrival between samples: up to ``1 + n_1 + ... + n_S`` command frames per
                sample for a drone of ``S`` axes of orders ``n_i`` (``1 + 2 S`` for 2-state axes).

:func:`mode_costs` gives, per mode, the design's bound on the command frames and the
bits of one sample (telemetry at its longest, the command frames, one radio packet per
frame on a constrained channel) and the off-time and duty the margins leave (or why
the mode is refused for the scenario). :func:`sample_costs` measures the same from a
run's summary.
"""

from __future__ import annotations

from . import mavlink
from .errors import InputError

__all__ = ["mode_costs", "sample_costs"]


def mode_costs(scenario) -> dict:
    """Per commands mode, what a sample costs and what off-time the design leaves.

    Returns
    -------
    dict
        ``mode -> {"command_frames_per_sample": int (at most), "bits_per_sample": float
        (bit, at most), "t_off_used": float or None (s, the shortest over the axes),
        "duty": float or None (the design's worst case, the largest over the axes),
        "refused": str or None (why the scenario cannot use the mode)}``.
    """
    from .scenario import COMMANDS, override, parse_scenario

    arcs = sum(scenario.axes[a].model.n for a in scenario.fleet.axes)  # n - 1 switches and an arrival per axis
    ch = scenario.channel
    sig = mavlink.SIGNATURE_LEN if ch.signing else 0
    linear = scenario.policy.kind == "continuous-linear"
    out = {}
    for mode in COMMANDS:
        frames = 1 + arcs if mode == "exact" and not linear else 1
        nbytes = mavlink.TELEMETRY_MAX_LEN + sig + frames * (mavlink.COMMAND_LEN + sig)
        if ch.constrained:
            nbytes += (1 + frames) * ch.packet_overhead
        entry = {"command_frames_per_sample": frames, "bits_per_sample": 8.0 * nbytes, "t_off_used": None,
                 "duty": None, "refused": None}
        try:
            variant = scenario if mode == ch.commands else parse_scenario(
                override(scenario.source, {"channel.commands": mode}, file=scenario.file), file=scenario.file)
        except InputError as exc:
            entry["refused"] = exc.message
        else:
            designs = [variant.axes[a].design for a in variant.fleet.axes]
            offs = [d.t_off for d in designs if d.t_off is not None]
            entry["t_off_used"] = min(offs) if offs and not linear else None
            entry["duty"] = max(d.duty for d in designs) if not linear else None
        out[mode] = entry
    return out


def sample_costs(s: dict) -> dict:
    """What a run's samples cost, from its summary ``s``: command frames per telemetry frame,
    and bits per delivered sample (air bits, radio overhead included, on a constrained
    channel; frame bits otherwise); ``None`` without samples."""
    frames = s["messages_by_type"]
    samples = frames.get("LOCAL_POSITION_NED", 0)
    if not samples:
        return {"command_frames_per_sample": None, "bits_per_sample": None}
    bits = 8.0 * (s["air_bytes"] if s["air_bytes"] is not None else s["bytes"])
    return {"command_frames_per_sample": frames.get("SET_POSITION_TARGET_LOCAL_NED", 0) / samples,
            "bits_per_sample": bits / samples}
