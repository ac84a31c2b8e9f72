"""What a run records as it goes: phase intervals, link intervals, deadline misses,
the gauge histogram and the time series of chosen drones.

Each record grows in compact arrays (no Python object per entry), so memory stays
proportional to what is recorded, and the tables are built once at the end.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from .kernels import count_gauges
from .state import Recording

__all__ = ["Growing", "IntervalLog", "LinkLog", "MissLog", "GaugeHistogram", "Record", "Recorder"]


class Growing:
    """A column store that grows by appending arrays (amortised doubling).

    Parameters
    ----------
    dtypes : dict
        Column name -> numpy dtype.
    """

    def __init__(self, dtypes: dict, capacity: int = 1024):
        self._cols = {k: np.empty(capacity, dtype=v) for k, v in dtypes.items()}
        self.size = 0

    def append(self, **values) -> None:
        n = max(np.size(v) for v in values.values())
        if n == 0:
            return
        need = self.size + n
        if need > next(iter(self._cols.values())).size:
            cap = max(need, 2 * next(iter(self._cols.values())).size)
            for k, col in self._cols.items():
                grown = np.empty(cap, dtype=col.dtype)
                grown[:self.size] = col[:self.size]
                self._cols[k] = grown
        for k, v in values.items():
            self._cols[k][self.size:need] = v
        self.size = need

    def column(self, name: str) -> np.ndarray:
        return self._cols[name][:self.size]


class IntervalLog:
    """On and off phases of every axis as they end: (axis row, phase, start, end), s.

    The table has the axis names and phases as categorical columns (each string
    stored once)."""

    def __init__(self):
        self._log = Growing({"row": np.int32, "on": np.bool_, "start": np.float64, "end": np.float64})

    def add(self, rows: np.ndarray, on: bool, start, end) -> None:
        """Phases of the axes ``rows`` that ended (``on``: feedback phases)."""
        if np.size(rows):
            self._log.append(row=rows, on=on, start=start, end=end)

    def add_records(self, rows, on, start, end) -> None:
        """Phases given record by record (arrays of equal length)."""
        self._log.append(row=rows, on=on, start=start, end=end)

    def table(self, drone_of: np.ndarray, slot_of: np.ndarray, names) -> pd.DataFrame:
        """``drone, axis, phase, start, end``: phases of positive length, by drone, axis
        name and start time."""
        rows, on, start, end = (self._log.column(k) for k in ("row", "on", "start", "end"))
        keep = np.flatnonzero(end > start)
        # Each axis's phases were recorded as they ended, so in time order: a stable
        # sort by drone and axis name keeps it.
        S = len(names)
        name_rank = np.argsort(np.argsort(np.asarray(names)))
        key = drone_of[rows[keep]] * S + name_rank[slot_of[rows[keep]]]
        keep = keep[np.argsort(key.astype(np.uint16) if S * (drone_of.max() + 1) <= 1 << 16 else key, kind="stable")]
        return pd.DataFrame({
            "drone": drone_of[rows[keep]],
            "axis": pd.Categorical.from_codes(slot_of[rows[keep]], list(names)),
            "phase": pd.Categorical.from_codes(on[keep].astype(np.int8), ["off", "on"]),
            "start": start[keep],
            "end": end[keep],
        })


class LinkLog:
    """Link-on intervals of the drones: (drone, start, end), s."""

    def __init__(self):
        self._log = Growing({"drone": np.int64, "start": np.float64, "end": np.float64})

    def add(self, drones: np.ndarray, start, end) -> None:
        self._log.append(drone=drones, start=start, end=end)

    def arrays(self):
        return tuple(self._log.column(k) for k in ("drone", "start", "end"))


class MissLog:
    """Deadline misses: episodes per drone, their delays (s)."""

    def __init__(self, drones: int):
        self.count = np.zeros(drones, dtype=np.int64)
        self.delay = np.zeros(drones)
        self.longest = np.zeros(drones)
        self._delays = Growing({"delay": np.float64})

    def end(self, drones: np.ndarray, t, miss_from: np.ndarray) -> None:
        """Close the deadline misses of ``drones`` at ``t`` (s, one time or one per drone);
        ``miss_from`` holds their deadlines (set to ``nan``)."""
        delay = np.maximum(t - miss_from[drones], 0.0)
        self.delay[drones] += delay
        np.maximum.at(self.longest, drones, delay)
        self._delays.append(delay=delay)
        miss_from[drones] = np.nan

    def delays(self) -> np.ndarray:
        return self._delays.column("delay").copy()


class GaugeHistogram:
    """``W``-gauges of the axes that entered ``S*``, once per sample tick, in bins of 0.01
    up to 1.5 (the last bin holds everything beyond)."""

    WIDTH = 0.01

    def __init__(self):
        self.edges = np.linspace(0.0, 1.5, 151)
        self.counts = np.zeros(self.edges.size, dtype=np.int64)

    def add(self, gauge: np.ndarray, entered: np.ndarray) -> None:
        count_gauges(gauge, entered, self.WIDTH, self.counts)


@dataclass(frozen=True)
class Record:
    """Which drones' time series a run keeps, and how densely.

    Attributes
    ----------
    drones : int or sequence of int
        The first ``drones`` drones, or these drone indices.
    every : int or None
        Keep every ``every``-th step; ``None``: as many as keep at most ``samples``
        rows over the run.
    samples : int
        Rows kept over the run when ``every`` is ``None``.
    """

    drones: int | tuple[int, ...] = 3
    every: int | None = None
    samples: int = 20000

    def rows_of(self, drones: int) -> np.ndarray:
        """The recorded drone indices of a fleet of ``drones``."""
        if isinstance(self.drones, (int, np.integer)):
            return np.arange(min(int(self.drones), drones))
        chosen = np.unique(np.asarray(self.drones, dtype=np.int64))
        if chosen.size and (chosen.min() < 0 or chosen.max() >= drones):
            raise ValueError(f"recorded drones must be in 0 .. {drones - 1}, got {list(self.drones)}")
        return chosen

    def every_for(self, steps: int) -> int:
        """Steps between recorded rows in a run of ``steps`` steps."""
        return self.every or max(1, steps // self.samples)


class Recorder:
    """Time series of the axes of the recorded drones, filled by the dynamics kernel.

    Rows: the initial state at ``t = 0``, then the state after every ``every``-th step
    and after the last one. Per row and recorded axis: the state ``x`` (state units,
    ``M`` components, the largest order in the fleet: ``nan`` beyond the axis's own
    order ``order``), the control ``u`` and disturbance ``d`` applied over the step
    that ends there (input units; at its start), and whether feedback was on.
    """

    def __init__(self, record: Record, drone_of: np.ndarray, steps: int, dt: float, order: np.ndarray):
        drones = record.rows_of(int(drone_of.max()) + 1 if drone_of.size else 0)
        self.drones = drones
        self.rows = np.flatnonzero(np.isin(drone_of, drones))
        slot = np.full(drone_of.size, -1, dtype=np.int64)
        slot[self.rows] = np.arange(self.rows.size)
        self.every = record.every_for(steps)
        self.steps, self.dt = steps, dt
        capacity = (steps // self.every + 3) if self.rows.size else 0
        cols = self.rows.size
        self.order = np.asarray(order, dtype=np.int64)[self.rows]
        M = int(np.max(order)) if np.size(order) else 2
        self.t = np.zeros(capacity)
        x = np.zeros((capacity, cols, M))
        x[:, np.arange(M)[None, :] >= self.order[:, None]] = np.nan  # beyond each axis's order
        self.arrays = Recording(slot, np.full(1, -1, dtype=np.int64), x,
                                np.full((capacity, cols), np.nan), np.full((capacity, cols), np.nan),
                                np.zeros((capacity, cols), dtype=bool))
        self.count = 0

    def start(self, x0: np.ndarray, on: np.ndarray) -> None:
        """The initial states (all axes, (N, M)) at ``t = 0``."""
        if self.rows.size:
            self.arrays.x[0] = np.where(np.isnan(self.arrays.x[0]), np.nan, x0[self.rows])
            self.arrays.on[0] = on[self.rows]
            self.count = 1

    def block(self, k0: int, n_steps: int) -> Recording:
        """The recording for the steps ``k0 .. k0 + n_steps - 1`` (rows for the kept ones)."""
        index = np.full(n_steps, -1, dtype=np.int64)
        if self.rows.size:
            k = np.arange(k0, k0 + n_steps)
            keep = np.flatnonzero((k % self.every == 0) | (k == self.steps - 1))
            index[keep] = self.count + np.arange(keep.size)
            self.t[self.count:self.count + keep.size] = (k[keep] + 1) * self.dt
            self.count += keep.size
        return self.arrays._replace(index=index)

    def trajectories(self) -> dict[int, np.ndarray]:
        """Axis row -> states (rows, M), ``nan`` beyond the axis's order."""
        return {int(r): self.arrays.x[:self.count, i] for i, r in enumerate(self.rows)}

    def times(self) -> np.ndarray:
        return self.t[:self.count].copy()
