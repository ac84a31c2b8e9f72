"""Turning a :class:`~fleet_sim.engine.RunResult` into tables and the summary.

Plain data only (dicts and pandas frames); drawing lives in :mod:`fleet_sim.plots`.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from .wind import beyond_dmax

__all__ = ["intervals_frame", "axes_frame", "drones_frame", "loss_model", "recorded_drones", "summary",
           "timeseries_frame"]


def intervals_frame(result) -> pd.DataFrame:
    """``drone, axis, phase, start, end`` (s), one row per on/off phase, in time order
    (the engine's table, built once; ``axis`` and ``phase`` are categorical)."""
    return result.intervals


def _complete(intervals: pd.DataFrame, duration: float):
    """Which phases ended before the run did, and every phase's length (s), as arrays."""
    end = intervals["end"].to_numpy()
    return end < duration - 1e-12, end - intervals["start"].to_numpy()


def _phase_stats(intervals: pd.DataFrame, duration: float) -> pd.DataFrame:
    """Mean on/off lengths per (drone, axis), counting only complete phases.

    A phase that runs into the end of the simulation is left out of the means.
    """
    keep, length = _complete(intervals, duration)
    parts = pd.DataFrame({k: intervals[k].to_numpy()[keep] if k == "drone" else intervals[k].array[keep]
                          for k in ("drone", "axis", "phase")})
    parts["length"] = length[keep]
    stats = parts.groupby(["drone", "axis", "phase"], observed=True)["length"].agg(
        ["mean", "count", "min", "max"]).unstack("phase")
    stats.columns = [f"{a}_{b}" for a, b in stats.columns]
    return stats


def axes_frame(result) -> pd.DataFrame:
    """One row per (drone, axis): phases, safety and effort figures."""
    pa = result.per_axis
    df = pd.DataFrame({
        "drone": result.drone_of,
        "axis": [result.axis_names[s] for s in result.slot_of],
        "entered_S_star": pa["entered_S_star"],
        "violations": pa["excursions"],
        "violation_time_s": pa["time_outside"],
        "worst_excess": pa["worst_excess"],
        "max_gauge": pa["max_gauge"],
        "control_effort": pa["control_effort"],
        "beyond_dmax_share": pa["beyond_dmax_steps"] / max(result.scenario.steps, 1),
    })
    iv = intervals_frame(result)
    on = (iv["phase"] == "on").to_numpy()
    on_time = pd.DataFrame({"drone": iv["drone"].to_numpy()[on], "axis": iv["axis"].array[on],
                            "L": (iv["end"].to_numpy() - iv["start"].to_numpy())[on]}).groupby(
        ["drone", "axis"], observed=True)["L"].sum()
    stats = _phase_stats(iv, result.totals["duration"])
    df = df.join(on_time.rename("on_time_s"), on=["drone", "axis"]).join(stats, on=["drone", "axis"])
    df["on_time_s"] = df["on_time_s"].fillna(0.0)
    return df


def drones_frame(result, axes: pd.DataFrame | None = None) -> pd.DataFrame:
    """One row per drone: link time, frames, bytes, energy, violations (from ``axes``,
    the :func:`axes_frame`, when the caller has it already)."""
    pd_ = result.per_drone
    axes = axes_frame(result) if axes is None else axes
    per = axes.groupby("drone").agg(violations=("violations", "sum"),
                                    violation_time_s=("violation_time_s", "sum"),
                                    control_effort=("control_effort", "sum"))
    df = pd.DataFrame({
        "drone": np.arange(result.scenario.fleet.drones),
        "comm_time_s": pd_["comm_time"],
        "link_duty": pd_["comm_time"] / result.totals["duration"],
        "samples": pd_["samples"],
        "messages": pd_["messages"],
        "bytes": pd_["bytes"],
        "radio_energy_j": pd_["energy"],
        "tx_airtime_s": pd_["tx_airtime"],
        "rx_airtime_s": pd_["rx_airtime"],
        "deadline_misses": pd_["deadline_misses"],
        "miss_delay_s": pd_["miss_delay"],
        "max_miss_delay_s": pd_["max_miss_delay"],
        "early_wakes": pd_["early_wakes"],
        "lost_frames": pd_["lost_frames"],
        "loss_bursts": pd_["loss_bursts"],
        "longest_loss_burst": pd_["longest_loss_burst"],
        "loss_bursts_beyond_slack": pd_["loss_bursts_beyond_slack"],
    })
    return df.join(per, on="drone")


def recorded_drones(result) -> list[int]:
    """The drones whose time series ``result`` holds, ascending."""
    rows = np.asarray(result.inputs.get("rows", []), dtype=np.int64)
    return sorted(set(result.drone_of[rows].tolist()))


def timeseries_frame(result, drones=None) -> pd.DataFrame:
    """The recorded time series as one table: a row per recorded time, drone and axis.

    Columns: ``t`` (s); ``drone``; ``axis`` (categorical, the scenario's axis names);
    ``x0, x1, ...`` the state components in the axis's own units (for a translational
    axis position m, velocity m/s), as many as the largest axis order of the fleet and
    NaN beyond an axis's own order; ``u`` and ``d``, the control and the disturbance
    (input units, m/s^2 for a translational axis) applied over the step that ends at
    ``t`` (NaN at ``t = 0``, where no step ends); ``phase`` (categorical ``"on"`` /
    ``"off"``), the axis's feedback phase over that step as the interval table has it
    (at the step's middle; at ``t = 0`` the phase the axis starts in). Rows are ordered
    by drone, axis (in the fleet's order) and time.

    Parameters
    ----------
    result : RunResult
    drones : int or sequence of int, optional
        Recorded drones to include (default: every recorded drone).

    Raises
    ------
    ValueError
        For a drone whose time series was not recorded (which are recorded is chosen
        by the run's ``record``).
    """
    recorded = recorded_drones(result)
    if drones is None:
        chosen = recorded
    else:
        chosen = [int(d) for d in np.atleast_1d(drones)]
        missing = sorted(set(chosen) - set(recorded))
        if missing:
            raise ValueError(f"drone(s) {missing} were not recorded (recorded: {recorded}); choose the recorded "
                             "drones with run(..., record=...)")
    rows = np.asarray(result.inputs["rows"], dtype=np.int64)  # axis rows, drone by drone, in slot order
    columns = np.flatnonzero(np.isin(result.drone_of[rows], chosen))
    t = np.asarray(result.trajectory_time, dtype=float)
    names = list(result.axis_names)
    width = max((result.trajectories[int(rows[c])].shape[1] for c in columns), default=2)
    width = max(width, max(result.scenario.axes[a].model.n for a in names))
    R, C = t.size, columns.size
    x = np.full((C, R, width), np.nan)
    for i, c in enumerate(columns.tolist()):
        r = int(rows[c])
        n = result.scenario.axes[names[result.slot_of[r]]].model.n
        x[i, :, :n] = result.trajectories[r][:R, :n]
    table = {
        "t": np.tile(t, C),
        "drone": np.repeat(result.drone_of[rows[columns]], R),
        "axis": pd.Categorical.from_codes(np.repeat(result.slot_of[rows[columns]], R), names),
    }
    for k in range(width):
        table[f"x{k}"] = x[:, :, k].ravel()
    for key in ("u", "d"):
        table[key] = np.asarray(result.inputs[key], dtype=float)[:R, columns].T.ravel()
    on = np.concatenate([_phase_at(result.intervals, int(result.drone_of[rows[c]]),
                                   names[result.slot_of[rows[c]]], _step_middles(t, result.scenario.dt))
                         for c in columns.tolist()]) if C else np.zeros(0, dtype=bool)
    table["phase"] = pd.Categorical.from_codes(on.astype(np.int8), ["off", "on"])
    return pd.DataFrame(table)


def _step_middles(t: np.ndarray, dt: float) -> np.ndarray:
    """The middle of the step that ends at each time of ``t`` (s); ``0`` for ``t = 0``."""
    return np.maximum(t - dt / 2, 0.0)


def _phase_at(intervals: pd.DataFrame, drone: int, axis: str, times: np.ndarray) -> np.ndarray:
    """Whether the feedback phase of ``(drone, axis)`` was on at each of ``times`` (s), from
    the interval table (its phases of the axis follow each other from 0 to the end)."""
    mine = ((intervals["drone"] == drone) & (intervals["axis"] == axis)).to_numpy()
    start = intervals["start"].to_numpy()[mine]
    on = (intervals["phase"] == "on").to_numpy()[mine]
    if not start.size:
        return np.zeros(times.shape, dtype=bool)
    return on[np.clip(np.searchsorted(start, times, side="right") - 1, 0, start.size - 1)]


def summary(result) -> dict:
    """The ``summary.json`` contract (README.md, "Outputs of fleet-sim run") plus context."""
    sc = result.scenario
    iv = intervals_frame(result)
    dur = result.totals["duration"]
    keep, length = _complete(iv, dur)
    is_on = (iv["phase"] == "on").to_numpy()
    axis_code = iv["axis"].cat.codes.to_numpy()
    on_l, off_l = length[keep & is_on], length[keep & ~is_on]
    pa = result.per_axis
    steps = max(sc.steps, 1)
    axis_entries = {}
    for slot, name in enumerate(result.axis_names):
        spec = sc.axes[name]
        rows = result.slot_of == slot
        d = spec.design
        mine = keep & (axis_code == list(iv["axis"].cat.categories).index(name))
        axis_entries[name] = {
            "t_max": d.t_max, "t_off_ideal": d.t_off_ideal, "t_max_used": d.t_max_used, "t_off_used": d.t_off,
            "mean_on_time_s": _mean(length[mine & is_on]),
            "mean_off_time_s": _mean(length[mine & ~is_on]),
            "min_off_time_s": _min(length[mine & ~is_on]),
            "violations": int(pa["excursions"][rows].sum()),
            "max_gauge": float(pa["max_gauge"][rows].max()),
            "beyond_dmax_steps": int(pa["beyond_dmax_steps"][rows].sum()),
            "beyond_dmax_share": float(pa["beyond_dmax_steps"][rows].sum() / (steps * rows.sum())),
        }
    comm = float(result.per_drone["comm_time"].sum())
    bitrate = sc.channel.bitrate
    total_bytes = int(sum(result.frame_bytes.values()))
    pdr, ch = result.per_drone, result.channel
    constrained = ch["constrained"]
    bt = ch["byte_time"]
    airtime_by_type = None
    if constrained:
        airtime_by_type = {k: v * bt for k, v in result.frame_bytes.items()}
        airtime_by_type["lost frames"] = ch["lost_bytes"] * bt
        airtime_by_type["radio packet overhead"] = ch["overhead_bytes"] * bt
    util = ch["utilisation"]
    q = ch["delay_quantiles"]
    out = {
        "scenario": sc.name,
        "seed": result.seed,
        "drones": sc.fleet.drones,
        "axes_per_drone": len(result.axis_names),
        "duration_s": dur,
        "policy": sc.policy.kind,
        "wind": sc.wind.get("model", "none"),
        "beyond_dmax": beyond_dmax(sc.wind),
        "channel": "unconstrained" if bitrate is None else f"{bitrate:g} bit/s",
        "scheduler": sc.scheduler.kind if constrained else None,
        "bitrate_bps": bitrate,
        "sample_rate_hz": sc.channel.sample_rate,
        "safety_violations": int(pa["excursions"].sum()),
        "violation_time_s": float(pa["time_outside"].sum()),
        "worst_excess": float(pa["worst_excess"].max(initial=0.0)),
        "max_gauge": float(pa["max_gauge"].max(initial=0.0)),
        "axes_never_in_S_star": int((~pa["entered_S_star"]).sum()),
        "axes_outside_X0": len(result.totals.get("outside_X0", [])),
        "deadline_misses": int(pdr["deadline_misses"].sum()),
        "drones_with_misses": int((pdr["deadline_misses"] > 0).sum()),
        "miss_delay_s": float(pdr["miss_delay"].sum()),
        "max_miss_delay_s": float(pdr["max_miss_delay"].max(initial=0.0)),
        "early_wakes": int(pdr["early_wakes"].sum()),
        "comm_time_s": comm,
        "link_duty": comm / (dur * sc.fleet.drones),
        "airtime_s": ch["air_bytes"] * bt if constrained else None,
        "utilisation_mean": float(util.mean()) if constrained and util.size else None,
        "utilisation_peak": float(util.max()) if constrained and util.size else None,
        "backlog_ticks": int(ch["backlog_ticks"]),
        "samples_per_tick": ch["samples_per_tick"],
        **_occupancy("drones_on", ch.get("drones_on") if constrained else None),
        **_occupancy("samples_granted", ch.get("granted") if constrained else None),
        "queue_delay_s": {"mean": ch["delay_mean"], "p50": q[0.5], "p95": q[0.95], "p99": q[0.99],
                          "max": ch["delay_max"]},
        "bytes": total_bytes,
        "messages": int(sum(result.frames.values())),
        "messages_by_type": dict(result.frames),
        "bytes_by_type": dict(result.frame_bytes),
        "airtime_by_type_s": airtime_by_type,
        "lost_frames": int(sum(result.lost.values())),
        "lost_by_type": dict(result.lost),
        "loss_model": loss_model(sc.channel),
        "loss_bursts": ch["loss_bursts"],
        "offered_load_bps": total_bytes * 8.0 / dur,
        "air_bytes": float(ch["air_bytes"]) if constrained else None,
        "air_load_bps": float(ch["air_bytes"]) * 8.0 / dur if constrained else None,
        "energy_j": float(pdr["energy"].sum()),
        "radio_tx_energy_j": float(sc.energy.tx_power * pdr["tx_airtime"].sum()) if constrained else None,
        "radio_rx_energy_j": float(sc.energy.rx_power * pdr["rx_airtime"].sum()) if constrained else None,
        "control_effort": float(pa["control_effort"].sum()),
        "mean_on_time_s": _mean(on_l),
        "mean_off_time_s": _mean(off_l),
        "beyond_dmax_steps": int(pa["beyond_dmax_steps"].sum()),
        "beyond_dmax_share": float(pa["beyond_dmax_steps"].sum() / (steps * pa["beyond_dmax_steps"].size)),
        "axes": axis_entries,
        "commands": sc.channel.commands,
        "switching": sc.channel.switching,
    }
    from .commands import sample_costs

    out.update(sample_costs(out))
    return out


def loss_model(channel) -> dict:
    """The loss model of ``channel`` as plain data: ``kind`` (``none``, ``independent``,
    ``gilbert-elliott``) and, for Gilbert-Elliott, per parameter set its ``p``, ``r``,
    ``good``, ``bad``, stationary frame loss rate and mean stay in the bad state (ticks
    and s)."""
    b = channel.bursty
    if b is None:
        return {"kind": "independent" if channel.loss else "none", "loss": channel.loss}
    ticks = b.mean_bad_ticks()
    return {"kind": "gilbert-elliott", "sets": [
        {"p": b.p[k], "r": b.r[k], "good": b.good[k], "bad": b.bad[k], "loss_rate": float(b.loss_rate()[k]),
         "mean_bad_ticks": float(ticks[k]), "mean_bad_s": float(ticks[k] / channel.sample_rate)}
        for k in range(b.sets)]}


def _occupancy(name: str, counts) -> dict:
    """``NAME_mean``, ``NAME_p99`` and ``NAME_peak`` of per-tick counts (the p99 a count:
    99 % of the ticks have at most that many); None without counts."""
    if counts is None or not len(counts):
        return {f"{name}_mean": None, f"{name}_p99": None, f"{name}_peak": None}
    return {f"{name}_mean": float(np.mean(counts)),
            f"{name}_p99": int(np.quantile(counts, 0.99, method="inverted_cdf")),
            f"{name}_peak": int(np.max(counts))}


def _mean(s) -> float | None:
    return float(np.mean(s)) if len(s) else None


def _min(s) -> float | None:
    return float(np.min(s)) if len(s) else None
