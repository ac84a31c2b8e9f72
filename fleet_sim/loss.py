"""Frame loss on the feedback links: the Gilbert-Elliott chain of each drone, and the
bursts of lost samples that every lossy run counts.

Two loss models (``[channel] loss`` in a scenario):

* a number ``loss``: every telemetry frame and every command answering it is lost
  independently with that probability (draws from the run's channel stream);
* a table ``[channel.loss]`` with ``p``, ``r``, ``good``, ``bad``: a Gilbert-Elliott
  chain per drone link, :class:`BurstyLoss`.

The Gilbert-Elliott chain
-------------------------
Each drone's link is in a *good* or a *bad* state. **One step of the chain is one
sample tick** (``Ts = 1 / sample_rate`` s) of the fleet-wide grid, for every drone,
whether or not its link is on and whether or not it is sampled in that tick: fading
and interference go on in time, not with the traffic, so a burst lasts as long in
seconds however often a scheduler serves the drone. At each tick the chain moves
good -> bad with probability ``p`` and bad -> good with probability ``r``; then the
tick's telemetry frame and the command answering it are each lost with the loss
probability of the state, ``good`` or ``bad`` (the two frames of a tick see the same
state; a sample counts as lost when either frame is). The chain starts in its
stationary distribution, so every tick of a run sees the same loss rate.

With ``pi_bad = p / (p + r)``:

* stationary frame loss rate ``p / (p + r) * bad + r / (p + r) * good``;
* a stay in the bad state lasts ``1 / r`` ticks on average (``1 / (r sample_rate)``
  s; geometric), a stay in the good state ``1 / p`` ticks;
* in the Gilbert case ``good = 0``, ``bad = 1`` (the defaults) the runs of lost
  samples of a drone sampled at every tick are exactly the bad stays: mean burst
  ``1 / r`` samples; with ``good > 0`` or ``bad < 1`` bad stays are broken up and
  good ticks lose now and then, so the runs of lost samples are shorter;
* successive ticks are correlated by ``1 - p - r`` (0: each tick's state is drawn
  afresh).

For a mean burst of ``T`` seconds at ``f`` Hz take ``r = 1 / (T f)``.

Per-drone links: each parameter is a number (every drone alike) or a list; with
lists (all of one length ``K``) drone ``d`` takes entry ``d mod K``, so a mix of
links keeps its proportions when ``fleet-sim size`` changes the fleet. Drone ``d``'s
chain and its frame draws come from a random stream of its own,
``SeedSequence(seed, spawn_key=(LOSS_STREAM, d))`` (the run's other streams are the
children 0-2 of ``SeedSequence(seed)``: wind, initial states, channel): the same seed
gives the same losses, the drones' chains are independent, and drone ``d`` loses the
same frames at the same ticks whatever the bitrate, the scheduler or the size of the
fleet.

Bursts against the slack
------------------------
A *burst* is a run of consecutive lost samples of one drone: it ends at the drone's
next good sample or when its link switches off (ticks at which the drone is not
sampled neither lengthen nor end it). With ``lost_frames = L`` a drone sampled at
every tick misses its deadline exactly when a burst is longer than ``L``.
:class:`BurstLog` counts them (either loss model).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["BURST_BINS", "BurstLog", "BurstyLoss", "GilbertElliott", "LOSS_STREAM", "loss_sentence",
           "parse_bursty"]

LOSS_STREAM = 3
"""First entry of the ``spawn_key`` of every drone's loss stream."""
BURST_BINS = 64
"""Burst-length histogram: lengths 1 ... BURST_BINS - 1 samples, the last bin open (>= BURST_BINS)."""
BLOCK_DRAWS = 2 ** 18
"""Uniforms drawn ahead per refill, over all drones (3 per drone and tick): 6 MB."""
KEYS = ("p", "r", "good", "bad")


@dataclass(frozen=True)
class BurstyLoss:
    """The Gilbert-Elliott loss of ``[channel.loss]``: ``K`` parameter sets, drone ``d``
    taking set ``d mod K``.

    Attributes
    ----------
    p, r : tuple of float
        Probabilities per sample tick of the moves good -> bad and bad -> good.
    good, bad : tuple of float
        Probability that a frame is lost in the good and in the bad state.
    """

    p: tuple[float, ...]
    r: tuple[float, ...]
    good: tuple[float, ...]
    bad: tuple[float, ...]

    @property
    def sets(self) -> int:
        return len(self.p)

    def per_drone(self, drones: int) -> dict[str, np.ndarray]:
        """Each parameter for drones ``0 ... drones - 1``, arrays (drones,)."""
        which = np.arange(drones) % self.sets
        return {k: np.asarray(getattr(self, k))[which] for k in KEYS}

    def pi_bad(self) -> np.ndarray:
        """Stationary probability of the bad state per set, (K,)."""
        p, r = np.asarray(self.p), np.asarray(self.r)
        return p / (p + r)

    def loss_rate(self) -> np.ndarray:
        """Stationary frame loss rate per set, (K,)."""
        b = self.pi_bad()
        return b * np.asarray(self.bad) + (1 - b) * np.asarray(self.good)

    def mean_bad_ticks(self) -> np.ndarray:
        """Mean stay in the bad state per set (sample ticks), ``1 / r``."""
        return 1.0 / np.asarray(self.r)


def parse_bursty(t) -> BurstyLoss:
    """The table ``[channel.loss]`` (a :class:`~fleet_sim.tables.Table`) checked.

    Raises
    ------
    InputError
        Naming the key: a probability outside [0, 1], lists of different lengths, a
        table that can never lose a frame, a bad state that is never left, or settings
        that have no effect (the bad state never entered; both states alike).
    """
    values = {}
    for key, default in (("p", None), ("r", None), ("good", 0.0), ("bad", 1.0)):
        values[key] = _probabilities(t, key, default)
    t.finish(known=KEYS)
    lengths = {len(v) for v in values.values() if len(v) > 1}
    if len(lengths) > 1:
        long = next(k for k in KEYS if len(values[k]) > 1 and len(values[k]) != max(lengths))
        raise t.error(long, "lists of per-drone values must all have one length (drone d takes entry d mod "
                            f"that length); got lengths {sorted(lengths)}")
    K = max(lengths, default=1)
    p, r, good, bad = (np.resize(np.asarray(values[k], float), K) for k in KEYS)
    if np.all((good == 0) & ((bad == 0) | (p == 0))):
        raise t.error(None, "can never lose a frame (good = 0, and bad = 0 or p = 0); remove it for a "
                            "lossless channel")
    if np.any(bad < good):
        raise t.error("bad", "must be at least good: the bad state is the one that loses more frames")
    if np.any((p == 0) & (r == 0)):
        raise t.error("r", "p = r = 0: the chain never changes state; for independent losses set "
                           "channel.loss to a number")
    if np.any((p > 0) & (r == 0)):
        raise t.error("r", "must be > 0 where p > 0: the bad state would never be left")
    if np.all(p == 0):
        raise t.error("p", "is 0 for every drone: the bad state is never entered, so r and bad have no "
                           f"effect; for independent losses set channel.loss = {good[0]:g}")
    if np.all(good == bad):
        raise t.error("bad", "equals good for every drone: both states lose alike, so p and r have no "
                             "effect; for independent losses set channel.loss to that number")
    return BurstyLoss(*(tuple(float(v) for v in a) for a in (p, r, good, bad)))


def _probabilities(t, key: str, default) -> list[float]:
    """``key`` of ``t``: a probability or a non-empty list of them."""
    if key not in t:
        if default is None:
            raise t.error(key, "is required (a probability per sample tick, or a list of them per drone)")
        t.raw(key, default)
        return [default]
    value = t.raw(key)
    items = value if isinstance(value, list) else [value]
    if not items:
        raise t.error(key, "must be a probability or a non-empty list of probabilities")
    for v in items:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not 0 <= v <= 1:
            raise t.error(key, f"must be a probability in [0, 1] or a list of them, got {value!r}")
    return [float(v) for v in items]


class GilbertElliott:
    """The Gilbert-Elliott chains of a run's drones (see the module docstring).

    Parameters
    ----------
    spec : BurstyLoss
    drones : int
    seed : int
        The run's seed; drone ``d`` draws from ``SeedSequence(seed, spawn_key=(LOSS_STREAM, d))``.

    Attributes
    ----------
    bad : bool array (drones,)
        Each drone's state at the last tick drawn.
    """

    def __init__(self, spec: BurstyLoss, drones: int, seed: int):
        self.spec = spec
        self.D = drones
        par = spec.per_drone(drones)
        self.p, self.r, self.good, self.loss_bad = par["p"], par["r"], par["good"], par["bad"]
        self._pi = self.p / (self.p + self.r)
        self._rngs = [np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(LOSS_STREAM, d)))
                      for d in range(drones)]
        self.block = max(1, BLOCK_DRAWS // (3 * drones))
        """Ticks drawn ahead per refill."""
        self._u = np.empty((self.block, drones, 3))  # per tick and drone: state, telemetry, command
        self._start = None  # first tick of the block in _u
        self.bad = np.zeros(drones, dtype=bool)
        self._tick = -1

    def _refill(self, tick: int) -> None:
        for d, rng in enumerate(self._rngs):
            self._u[:, d, :] = rng.random((self.block, 3))  # tick by tick: the same whatever the block
        self._start = tick

    def advance(self, tick: int) -> np.ndarray:
        """Move every chain to ``tick`` (the next tick, counted from 0); returns each
        drone's frame loss probability there, (drones,)."""
        if tick != self._tick + 1:
            raise ValueError(f"the chains step one tick at a time: at {self._tick}, asked for {tick}")
        if self._start is None or tick - self._start >= self.block:
            self._refill(tick)
        u = self._u[tick - self._start, :, 0]
        if tick == 0:  # the stationary distribution
            self.bad[:] = u < self._pi
        else:
            self.bad[:] = np.where(self.bad, u >= self.r, u < self.p)
        self._tick = tick
        return np.where(self.bad, self.loss_bad, self.good)

    def frames_ok(self, tick: int, granted: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Advance to ``tick`` and draw the granted drones' frames: ``(tel_ok, cmd_ok)``,
        bool arrays over ``granted`` (telemetry, and the command answering it, arrived)."""
        lose = self.advance(tick)[granted]
        i = tick - self._start
        return self._u[i, granted, 1] >= lose, self._u[i, granted, 2] >= lose


class BurstLog:
    """Bursts of consecutive lost samples per drone (see the module docstring).

    Parameters
    ----------
    drones : int
    slack : int
        The design's ``lost_frames``: bursts longer than it are counted apart.

    Attributes
    ----------
    count, longest, beyond : int64 arrays (drones,)
        Bursts per drone, the longest one (samples), and those longer than ``slack``.
    hist : int64 array (BURST_BINS,)
        Bursts of length 1, 2, ... (index ``length - 1``), the last bin open.
    """

    def __init__(self, drones: int, slack: int):
        self.slack = slack
        self.run = np.zeros(drones, dtype=np.int64)
        self.count = np.zeros(drones, dtype=np.int64)
        self.longest = np.zeros(drones, dtype=np.int64)
        self.beyond = np.zeros(drones, dtype=np.int64)
        self.hist = np.zeros(BURST_BINS, dtype=np.int64)
        self.lost = 0  # samples in all the bursts

    def samples(self, lost: np.ndarray, good: np.ndarray) -> None:
        """Samples of one tick: drones whose sample was ``lost``, drones with a ``good`` one."""
        self.run[lost] += 1
        self.end(good)

    def end(self, drones: np.ndarray) -> None:
        """The bursts of ``drones`` end (a good sample, the link off, the end of the run)."""
        length = self.run[drones]
        ended = length > 0
        if not ended.any():
            return
        who, length = drones[ended], length[ended]
        self.count[who] += 1
        np.maximum.at(self.longest, who, length)
        self.beyond[who] += length > self.slack
        self.hist += np.bincount(np.minimum(length, BURST_BINS) - 1, minlength=BURST_BINS)
        self.lost += int(length.sum())
        self.run[who] = 0

    def summary(self) -> dict:
        """The bursts in all: count, longest and mean length (samples), the bursts longer
        than the slack and their share, the histogram (length -> bursts, ``">=64"``: the
        open bin)."""
        total = int(self.count.sum())
        lengths = np.arange(1, BURST_BINS + 1)
        hist = {(str(n) if n < BURST_BINS else f">={BURST_BINS}"): int(c)
                for n, c in zip(lengths.tolist(), self.hist.tolist()) if c}
        beyond = int(self.beyond.sum())
        return {"count": total, "longest": int(self.longest.max(initial=0)),
                "mean": self.lost / total if total else None,
                "slack": self.slack, "longer_than_slack": beyond,
                "share_longer_than_slack": beyond / total if total else None, "histogram": hist}


def loss_sentence(channel) -> str:
    """The channel's loss model in words (``channel``: a :class:`~fleet_sim.scenario.ChannelSpec`)."""
    b = channel.bursty
    if b is None:
        return f"frame loss {channel.loss:g} (independent)" if channel.loss else "no frame loss"
    rate, ticks = b.loss_rate(), b.mean_bad_ticks()
    span = (lambda a, f: f.format(a[0]) if np.ptp(a) == 0 else  # noqa: E731
            f"{f.format(a.min())} to {f.format(a.max())}")
    secs = ticks / channel.sample_rate
    return (f"Gilbert-Elliott frame loss per drone link ({b.sets} parameter set(s)): stationary loss rate "
            f"{span(100 * rate, '{:.3g}')} %, bad stays of {span(ticks, '{:.3g}')} ticks "
            f"({span(secs, '{:.3g}')} s) on average")
