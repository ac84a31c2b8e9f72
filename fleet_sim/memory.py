"""How much memory a simulation needs, checked before anything is allocated.

The engine keeps every axis of every drone in arrays, so its memory grows with
the fleet and, through its records, with the length of the run. The estimate of
one run (bytes) is

    M = D (DRONE_BYTES + 24 m)  +  N AXIS_BYTES  +  P PHASE_BYTES  +  T TICK_BYTES  +  16 R  +  CHUNK_BYTES

with ``D`` drones, ``N = D S`` axes (``S`` axes per drone), ``m`` steps per sample
tick and ``T = ceil(steps / m)`` ticks:

* ``D (DRONE_BYTES + 24 m)``: per-drone state (links, deadlines, channel and radio
  counters, the wind model's state) and the wind block of one tick, ``m x D x 3``
  velocities of 8 bytes;
* ``N AXIS_BYTES``: per-axis state (eigen-coordinates, plans, the ground station's
  samples, region and design constants) and accumulators;
* ``P PHASE_BYTES``: the interval records, ``P = N (1 + 2 duration / cycle)``
  on/off phases, with ``cycle`` the shortest off-time of the design (intermittent
  and event-triggered feedback), ``on_time + off_time`` (periodic), or no cycle
  (continuous feedback, or no axis needs feedback again: ``P = N``); each phase is
  recorded as it ends and then sorted into the interval table;
* ``T TICK_BYTES``: the channel's utilisation record and per-tick chunks;
* ``16 R``: the recorded time series, ``R = (steps / every + 3) x (n + 2) x`` the
  recorded axes (by default those of the first three drones with a row every
  ``max(1, steps // 20000)`` steps: :class:`fleet_sim.records.Record`), ``n`` the
  largest axis order (state components, control, disturbance);
* ``CHUNK_BYTES``: the compiled pass that runs independent drones through many ticks
  at once, its wind (at most 16 MB) and its per-tick records;
* with Gilbert-Elliott loss (``[channel.loss]`` a table) ``D LOSS_DRONE_BYTES +
  LOSS_BLOCK_BYTES`` more: each drone's random stream and the uniforms drawn ahead.

The constants lie above the peaks measured with ``tracemalloc`` (numpy buffers of the
engine and the summary; the compiled kernels' scratch is not traced), by 1.3 to 3
times, so the estimate errs on the safe side. A run is refused when it, times the number
of runs at once (each in a worker process of its own, :data:`WORKER_BYTES` more),
exceeds the memory the machine has available now.
"""

from __future__ import annotations

import math
import os

from .errors import InputError

__all__ = ["available_bytes", "check_memory", "engine_bytes", "format_bytes"]

DRONE_BYTES = 1200
"""Bytes per drone besides its axes and the wind block."""
AXIS_BYTES = 1000
"""Bytes per axis (state and accumulators)."""
PHASE_BYTES = 600
"""Bytes per recorded on/off phase (record, interval table, its sort)."""
TICK_BYTES = 16
"""Bytes per sample tick."""
CHUNK_BYTES = 64e6
"""Bytes of the compiled multi-tick pass (about 50 MB measured at most)."""
WORKER_BYTES = 300e6
"""Bytes of one more worker process before it simulates anything (Python, numpy, numba
and the compiled kernels: about 260 MB measured)."""
LOSS_DRONE_BYTES = 1500
"""Bytes per drone of a Gilbert-Elliott run: its random stream (about 1 kB measured)."""
LOSS_BLOCK_BYTES = 4e6
"""Bytes of the uniforms a Gilbert-Elliott run draws ahead, and of drawing them (3 MB measured)."""


def _phases(scenario) -> float:
    """Expected on/off phases of the run (see the module docstring)."""
    axes = len(scenario.fleet.axes) * scenario.fleet.drones
    policy = scenario.policy
    if policy.kind in ("continuous", "continuous-linear"):
        return float(axes)
    if policy.kind == "periodic":
        cycle = max(policy.on_time + policy.off_time, scenario.dt)
    else:
        offs = [scenario.axes[a].design.t_off for a in scenario.fleet.axes]
        offs = [t for t in offs if t is not None]
        if not offs:
            return float(axes)
        cycle = max(min(offs), scenario.timing.Ts)
    return axes * (1.0 + 2.0 * scenario.duration / cycle)


def _recorded(scenario, record=None) -> float:
    """Numbers (8 bytes, each also counted once more for its assembly into tables) the
    recorded time series of ``record`` (a :class:`fleet_sim.records.Record`; default
    ``Record()``, the first three drones) hold."""
    from .records import Record

    record = Record() if record is None else record
    steps = scenario.steps
    n = max(scenario.axes[a].model.n for a in scenario.fleet.axes)
    rows = steps // record.every_for(steps) + 3
    drones = record.rows_of(scenario.fleet.drones).size
    return float(rows) * (n + 2) * drones * len(scenario.fleet.axes)


def _parts(scenario, record=None) -> tuple[float, float]:
    """The estimate of one run split into what grows with the fleet and what grows with
    the duration (bytes); ``record``: the recorded time series (see :func:`_recorded`)."""
    D = scenario.fleet.drones
    S = len(scenario.fleet.axes)
    m = scenario.timing.tick_steps
    steps = scenario.steps
    ticks = math.ceil(steps / m)
    fleet = D * (DRONE_BYTES + 24.0 * m) + D * S * (AXIS_BYTES + PHASE_BYTES)
    if scenario.channel.bursty is not None:
        fleet += D * LOSS_DRONE_BYTES + LOSS_BLOCK_BYTES
    recorded = _recorded(scenario, record)
    length = (_phases(scenario) - D * S) * PHASE_BYTES + ticks * TICK_BYTES + 16.0 * recorded + CHUNK_BYTES
    return fleet, length


def engine_bytes(scenario, record=None) -> float:
    """Estimated peak memory of one run of ``scenario`` (bytes), recording ``record`` (a
    :class:`fleet_sim.records.Record`; default the first three drones); the formula is in
    the module docstring."""
    return sum(_parts(scenario, record))


def available_bytes() -> float | None:
    """Memory available to new allocations now (bytes): ``MemAvailable`` of
    ``/proc/meminfo``, else free physical pages; ``None`` when neither is known."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return float(line.split()[1]) * 1024.0
    except OSError:
        pass
    try:
        return float(os.sysconf("SC_AVPHYS_PAGES")) * float(os.sysconf("SC_PAGE_SIZE"))
    except (AttributeError, OSError, ValueError):
        return None


def format_bytes(n: float) -> str:
    """``3.9 TB``, ``512 MB``, ``800 B`` (decimal prefixes, 2-3 significant digits)."""
    for scale, prefix in ((1e15, "P"), (1e12, "T"), (1e9, "G"), (1e6, "M"), (1e3, "k")):
        if n >= scale:
            return f"{n / scale:.3g} {prefix}B"
    return f"{n:.0f} B"


def check_memory(scenario, parallel: int = 1, available: float | None = None, record=None) -> float:
    """Refuse ``scenario`` when ``parallel`` runs of it at once need more memory than
    is available; returns the estimate of one run (bytes).

    Parameters
    ----------
    scenario : Scenario
    parallel : int
        Runs at the same time on this machine (worker processes).
    available : float, optional
        Available memory (bytes); default :func:`available_bytes`.
    record : Record, optional
        The time series the run records (default: the first three drones).

    Raises
    ------
    InputError
        Naming ``fleet.drones`` when the fleet alone does not fit, else ``duration``,
        and saying how much memory the runs would need.
    """
    fleet, length = _parts(scenario, record)
    if parallel > 1:  # each run in a worker process of its own
        fleet += WORKER_BYTES
    need = fleet + length
    available = available_bytes() if available is None else available
    if available is None or need * parallel <= available:
        return need
    key = "fleet.drones" if fleet * parallel > available else "duration"  # too many drones for any duration
    runs = f" each, {parallel} runs at once in worker processes" if parallel > 1 else ""
    raise InputError(f"{scenario.fleet.drones} drones x {len(scenario.fleet.axes)} axes for {scenario.duration:g} s "
                     f"need about {format_bytes(need)} of memory{runs}, more than the {format_bytes(available)} "
                     f"available; {'use fewer drones' if key == 'fleet.drones' else 'shorten the run'}",
                     file=scenario.file, key=key)
