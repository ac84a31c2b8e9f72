"""Feedback-slot schedulers: which drones get a sample at a tick of a shared channel.

One small protocol, :class:`Scheduler`, with one method. At every sample tick the
engine describes the demand (:class:`Requests`, arrays over the ``D`` drones) and
hands over ``fit``: ``fit(order)`` is how many drones of ``order``, taken from the
front, the channel can still carry in this tick. A scheduler puts the drones in
its order and returns the prefix that fits, so no drone is granted twice and a
grant never exceeds the channel's capacity.

* ``edf`` - earliest deadline first. A drone's deadline is the last tick at which
  a sample keeps the design's guarantee (its last good sample, or the moment its
  link switched on, plus ``1 + lost_frames`` sample periods). With *early
  wake-up*, when capacity is left after every waiting drone and the forecast says
  the channel will be short (the drones on now plus those whose off-phase ends
  within the look-ahead exceed what a tick carries), drones still in their
  off-phase are switched on early, those whose off-phase ends first first. That is
  always safe: during its off-phase an axis stays inside ``S*``, from where the
  min-max feedback brings it home within ``t_max``.
* ``stagger`` (the default) - earliest deadline first, and early wake-ups *planned* so
  that the drones on at once stay under what a tick carries. Without slack every drone
  that is on needs a sample at every tick, so the peak of the drones on sets the
  bitrate, not their average; drones whose off-phases end together (a fleet that
  started together, or phases that drifted into step) come on together. The ground
  station knows when every off-phase ends (it set the timers) and when every running
  plan arrives, so it forecasts, tick by tick over about two cycles, how many drones
  will be on: those on now for as long as drones stayed on with their plans that far
  from arriving (learnt from the on-phases seen: a plan is made again at every sample,
  and a drone's other axes can come on before it arrives, so drones stay on longer
  than their plans say), the others from the end of their off-phase for the mean
  on-phase, then round their cycles (mean on-phase, mean off-phase, both learnt from
  the phases seen). It also learns what a tick carries: the samples that fit, which
  fall with the drones on at the tick before (their plan commands) and with the links
  switched on and off (COMMAND_LONG and its ACK), by least squares over the ticks
  seen, and the spread around that fit. Where the forecast load exceeds what a tick
  carries (less three standard deviations), a drone on in an overloaded tick is woken
  now if that lowers the excess summed over the forecast by more than the on-time it
  adds (its off-phase cut short brings its later on-phases sooner), unless a later
  tick does nearly as well and has room left for it (at most a tenth of a tick's
  samples are woken in one tick): as late as possible, since a tick earlier is a tick
  more on. After an early on-phase the off-time starts again, so the drone's next
  on-phase moves away from the crowd too. The drones that ask are always served first,
  in deadline order, and early wake-ups take only what is left; on a channel with room
  for every drone nobody is woken early.
* ``tdma`` - a fixed slot per drone: ``slots`` drones per tick, drone ``d`` owns
  tick ``d // slots`` of every frame of ``ceil(D / slots)`` ticks; an unused slot
  stays empty. ``slots`` is sized so that a tick holds them with the commands their
  samples bring, but frames that answer no sample (link switching, the plan
  commands of drones waiting for their slot) go first and can crowd a slot out.
* ``round-robin`` - waiting drones in cyclic order, starting after the last one served.
* ``fifo`` - waiting drones in the order their requests became due.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Protocol, runtime_checkable

import numpy as np

__all__ = ["Requests", "Scheduler", "EDF", "Stagger", "TDMA", "RoundRobin", "FIFO", "make_scheduler"]

Fit = Callable[[np.ndarray], int]


@dataclass(frozen=True)
class Requests:
    """The demand at one tick, arrays over the ``D`` drones.

    Attributes
    ----------
    t : float
        Tick time, s.
    tick : int
        Tick index (``t = tick * Ts``).
    want : bool array
        Drones whose link is on: they ask for a sample.
    deadline : float array
        Last tick time (s) at which a sample keeps the guarantee (``inf`` where
        the drone does not ask).
    since : float array
        Tick time (s) at which the pending request became due.
    wake_at : float array
        For drones whose link is off: the end of their off-phase (s; ``inf`` when
        none is scheduled).
    busy_until : float array or None
        For drones whose link is on: the latest arrival time (s) of the plans their
        on-axes run (``-inf`` elsewhere); ``None`` when not known.
    """

    t: float
    tick: int
    want: np.ndarray
    deadline: np.ndarray
    since: np.ndarray
    wake_at: np.ndarray
    busy_until: np.ndarray | None = None


@runtime_checkable
class Scheduler(Protocol):
    """Grants feedback samples on a shared channel."""

    name: str

    def grant(self, req: Requests, fit: Fit) -> np.ndarray:
        """Drones granted a sample at this tick, in transmission order (int array);
        a prefix of the scheduler's order that ``fit`` accepts."""


def _prefix(order: np.ndarray, fit: Fit) -> np.ndarray:
    order = np.asarray(order, dtype=np.int64)
    return order[: fit(order)] if order.size else order


class EDF:
    """Earliest deadline first, with optional early wake-up (see module docstring).

    Parameters
    ----------
    early_wake : bool
    lookahead : float
        Forecast horizon for early wake-up, s.
    """

    name = "edf"

    def __init__(self, early_wake: bool = True, lookahead: float = 0.0):
        self.early_wake = early_wake
        self.lookahead = lookahead

    def grant(self, req: Requests, fit: Fit) -> np.ndarray:
        waiting = np.flatnonzero(req.want)
        order = waiting[np.lexsort((waiting, req.deadline[waiting]))]
        granted = _prefix(order, fit)
        if not self.early_wake or granted.size < order.size:
            return granted
        soon = np.flatnonzero(~req.want & (req.wake_at <= req.t + self.lookahead))
        if not soon.size:
            return granted
        capacity = fit(np.arange(req.want.size))  # samples a tick carries, about
        if waiting.size + soon.size <= capacity:  # no shortage ahead: wake nobody early
            return granted
        early = soon[np.lexsort((soon, req.wake_at[soon]))]
        return _prefix(np.concatenate([order, early]), fit)


class Stagger:
    """Earliest deadline first, and early wake-ups planned so that the load of the coming
    ticks stays under what a tick carries (see the module docstring).

    Parameters
    ----------
    drones : int
    Ts : float
        Sample period, s.
    slack : int
        Ticks within which a drone that is on needs a sample (``1 + lost_frames``).
    on_time : float
        Prior guess of how long a drone stays on once woken, s (until on-phases have
        been seen).
    spread : float
        Airtime kept free in the forecast, in standard deviations of the samples a tick
        carries around the learnt load model.
    """

    name = "stagger"

    PRIOR_WEIGHT = 2.0
    """On-phases the prior ``on_time`` counts as."""
    COSTS = ("drone on", "start", "early start", "stop", "stop, next tick")
    PRIOR_COSTS = np.array([0.5, 0.7, 2.0, 0.5, 0.7])
    """Samples of airtime that each of :data:`COSTS` takes from a tick until learnt: a
    drone on at the tick before (its plan commands), a link switched on by its timer or
    early at the tick before, a link switched off (in its tick and the next)."""
    EARLY_SHARE = 0.1
    """Most early wake-ups in one tick, as a share of the samples an empty tick carries
    (their link switches and first plans land together in the next tick)."""
    SHIFT_COST = 1.0
    """Samples a tick of off-phase cut short costs, per sample a tick on takes: the drone
    comes round sooner, ``L / (L + T)`` of a tick more on over its future (``L``, ``T``
    the mean on- and off-phase), weighed against the excess the wake-up lowers."""
    SLACK = 0.05
    """A wake-up waits for a later tick that lowers the excess at least ``1 - SLACK`` as
    much as waking now."""
    PROBE = 8
    """Samples per drone the capacity probe asks for at most."""
    PRIOR_TICKS = 10.0
    """Weight of the priors of the load model, in ticks."""
    PRIOR_VARIANCE = np.array([0.5, 0.25])
    """Prior variance of the samples a tick carries around the model: ``v0 + v1 n``
    with ``n`` drones on (samples squared)."""

    def __init__(self, drones: int, Ts: float, slack: int = 1, on_time: float = 0.0, spread: float = 3.0):
        self.D = drones
        self.Ts = Ts
        self.slack = max(1, int(slack))
        self.spread = float(spread)
        self._prior = max(1.0, on_time / Ts)
        self._sum = np.zeros(2)  # ticks on, after a wake by the timer (0) and an early one (1)
        self._count = np.zeros(2)
        self._on = np.zeros(drones, dtype=bool)  # link on after the last grant
        self._start = np.full(drones, -1, dtype=np.int64)  # tick its on-phase began (-1: not seen)
        self._early = np.zeros(drones, dtype=bool)  # the on-phase began with an early wake-up
        self._off_sum, self._off_count = 0.0, 0  # ticks off between two on-phases, seen
        self._tick = None
        self._last = np.zeros(4)  # at the last tick: drones on, timer starts, early starts, stops
        k = len(self.COSTS) + 1
        self._xtx = np.zeros((k, k))  # load model: samples that fit ~ [1, costs]
        self._xty = np.zeros(k)
        self._ztz = np.zeros((2, 2))  # spread around the fit: squared residuals ~ [1, drones on]
        self._ztr = np.zeros(2)
        self._reps = 1
        # ticks a drone stays on ~ [1, ticks until its plans arrive, ticks on so far]: per drone
        # the sums over its on-phase's ticks (f f^T, f tick), pooled when it goes off
        self._rec_ff = np.zeros((drones, 3, 3))
        self._rec_fk = np.zeros((drones, 3))
        self._stay = self.PRIOR_TICKS * np.diag([1.0, 100.0, 100.0])  # prior: x + 1
        self._stay_y = self._stay @ np.array([1.0, 1.0, 0.0])
        # priors as PRIOR_TICKS ticks of typical counts: half the fleet on, a tenth switching
        typical = np.array([1.0, drones / 2, *[max(1.0, drones / 10)] * (len(self.COSTS) - 1)])
        self._ridge = self.PRIOR_TICKS * np.diag(typical) ** 2
        self._ridge[0, 0] = 1e-9
        self._ridge_target = -self._ridge @ np.r_[0.0, self.PRIOR_COSTS]
        self._var_ridge = self.PRIOR_TICKS * np.diag(typical[:2]) ** 2
        self._var_target = self._var_ridge @ self.PRIOR_VARIANCE

    # ------------------------------------------------------------------ learning
    def on_ticks(self, early: bool = False) -> float:
        """Expected ticks a drone stays on once woken, by its timer or (``early``) by
        the scheduler: the mean of the on-phases seen, with the prior ``on_time`` (the
        mean after a timer's wake for the early ones, until some were seen)."""
        natural = (self._prior * self.PRIOR_WEIGHT + self._sum[0]) / (self.PRIOR_WEIGHT + self._count[0])
        if not early:
            return float(natural)
        return float((natural * self.PRIOR_WEIGHT + self._sum[1]) / (self.PRIOR_WEIGHT + self._count[1]))

    def stay_ticks(self, x: np.ndarray, age: np.ndarray) -> np.ndarray:
        """Expected ticks on, this one included, of drones whose plans arrive in ``x``
        ticks and that have been on ``age`` ticks: linear in both, fitted by least
        squares to the on-phases seen (each tick of an on-phase with a plan is a point),
        from the prior ``x + 1``. The plans' arrival alone says too little: a plan is made
        again at every sample, and the drone's other axes can come on before it arrives."""
        c = np.linalg.solve(self._stay, self._stay_y)
        return np.maximum(1, np.round(c[0] + c[1] * x + c[2] * age)).astype(np.int64)

    def off_ticks(self) -> float:
        """Mean ticks a drone stays off between two on-phases (NaN before any was seen)."""
        return self._off_sum / self._off_count if self._off_count else math.nan

    def _observe(self, req: Requests) -> tuple[int, int]:
        """Learn on-phase lengths from the links that went off since the last tick;
        returns the links switched on (by their timers) and off since then."""
        want = req.want
        if self._tick is None or req.tick != self._tick + 1 or want.size != self.D:  # not the next tick
            self._on = want.copy()
            self._start[:] = -1
            self._rec_ff[:] = 0.0
            self._rec_fk[:] = 0.0
            self._last[:] = 0
            self._tick = req.tick
            return 0, 0
        ended = self._on & ~want
        seen = ended & (self._start >= 0)
        if seen.any():
            length = req.tick - self._start[seen]
            early = self._early[seen]
            self._sum += (length[~early].sum(), length[early].sum())
            self._count += (np.count_nonzero(~early), np.count_nonzero(early))
        self._start[ended] = -1
        if ended.any():  # every tick k of their on-phases: they stayed on (this tick - k) ticks
            ff = self._rec_ff[ended].sum(axis=0)
            self._stay += ff
            self._stay_y += req.tick * ff[:, 0] - self._rec_fk[ended].sum(axis=0)
            self._rec_ff[ended] = 0.0
            self._rec_fk[ended] = 0.0
        began = want & ~self._on
        self._start[began] = req.tick
        self._early[began] = False
        timed = ended & np.isfinite(req.wake_at) & (req.wake_at > req.t)
        if timed.any():  # the off-phase just begun: ticks until its first tick on
            self._off_sum += float(np.ceil((req.wake_at[timed] - req.t) / self.Ts - 1e-9).sum())
            self._off_count += int(np.count_nonzero(timed))
        self._tick = req.tick
        return int(np.count_nonzero(began)), int(np.count_nonzero(ended))

    def _load_model(self, req: Requests, fit: Fit, stops: int) -> "_LoadModel | None":
        """Learn what a tick carries from the samples that fit now (a probe with every
        drone as often as it takes, up to :data:`PROBE` times), next to the counts of
        :data:`COSTS` (from the last tick, and the stops of this one); see
        :class:`_LoadModel`. None when the whole probe fits: no crowd of drones can
        fill such a tick."""
        D = req.want.size
        probe = np.tile(np.arange(D), self._reps)
        now = fit(probe)
        while now == probe.size:  # all fit: probe further
            if self._reps >= self.PROBE:
                return None
            self._reps = min(2 * self._reps, self.PROBE)
            probe = np.tile(np.arange(D), self._reps)
            now = fit(probe)
        x = np.array([1.0, self._last[0], self._last[1], self._last[2], stops, self._last[3]])
        self._xtx += np.outer(x, x)
        self._xty += x * now
        beta = np.linalg.solve(self._xtx + self._ridge, self._xty + self._ridge_target)
        # the spread around the fit grows with the drones on (each brings its own plan commands)
        z = np.array([1.0, x[1]])
        r2 = float(now - beta @ x) ** 2
        self._ztz += np.outer(z, z)
        self._ztr += z * r2
        var = np.linalg.solve(self._ztz + self._var_ridge, self._ztr + self._var_target)
        return _LoadModel(float(beta[0]), np.clip(-beta[1:], 0.0, 4.0), np.maximum(var, (1e-3, 0.0)),
                          1.0 / self.slack, self.spread)

    # ------------------------------------------------------------------ granting
    def grant(self, req: Requests, fit: Fit) -> np.ndarray:
        starts, stops = self._observe(req)
        model = self._load_model(req, fit, stops)
        self._record(req)
        granted, early = self._grant(req, fit, model)
        self._last = np.array([np.count_nonzero(self._on), starts, early, stops], dtype=float)
        return granted

    def _until_plans(self, req: Requests, on: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Of the drones ``on``: which run plans (on since a tick before, their arrival
        ahead), and the ticks until those arrive."""
        if req.busy_until is None:
            return np.zeros(on.size, dtype=bool), np.zeros(on.size, dtype=np.int64)
        bu = np.where(self._start[on] >= 0, req.busy_until[on], -np.inf)
        planned = (self._start[on] < req.tick) & (bu > req.t)
        x = np.where(planned, np.ceil((np.where(planned, bu, req.t) - req.t) / self.Ts - 1e-9), 0)
        return planned, x.astype(np.int64)

    def _record(self, req: Requests) -> None:
        """Add this tick to the on-phases' records (:meth:`stay_ticks`)."""
        on = np.flatnonzero(req.want & (self._start >= 0))
        planned, x = self._until_plans(req, on)
        d = on[planned]
        f = np.stack([np.ones(d.size), x[planned], req.tick - self._start[d]], axis=1).astype(float)
        self._rec_ff[d] += f[:, :, None] * f[:, None, :]
        self._rec_fk[d] += f * req.tick

    def _grant(self, req: Requests, fit: Fit, model) -> tuple[np.ndarray, int]:
        waiting = np.flatnonzero(req.want)
        order = waiting[np.lexsort((waiting, req.deadline[waiting]))]
        granted = _prefix(order, fit)
        self._on = req.want.copy()
        if granted.size < order.size:
            return granted, 0
        off = np.flatnonzero(~req.want & np.isfinite(req.wake_at) & (req.wake_at > req.t))  # off-phase running
        if not off.size or model is None:
            return granted, 0
        early = self._plan(req, waiting, off, model)
        if not early.size:
            return granted, 0
        granted = _prefix(np.concatenate([order, early]), fit)
        woke = granted[order.size:]
        self._on[woke] = True
        self._start[woke] = req.tick
        self._early[woke] = True
        return granted, woke.size

    def _plan(self, req: Requests, on: np.ndarray, off: np.ndarray, model: "_LoadModel") -> np.ndarray:
        """Drones of ``off`` to wake now, in order.

        The forecast, tick by tick over about two cycles: the drones on now stay on
        for :meth:`stay_ticks` (the mean on-phase where no plan says), the others come
        on at the end of their off-phase; then each drone goes
        round its cycle, the mean on-phase and the mean off-phase; each link switched on
        or off adds its cost to the tick after it (a stop to its own tick too). Where
        the load of the forecast (:class:`_LoadModel`) exceeds what a tick carries, the
        drones on in an overloaded tick are candidates. Waking one at tick ``s`` moves
        its whole cycle: an early on-phase (of the mean length after early wakes), then
        the off-time starts again. Each candidate has the latest tick that lowers the
        excess summed over the forecast, less the cost of the off-time it cuts short
        (:data:`SHIFT_COST`), nearly as much as its best one (:data:`SLACK`): as late
        as possible, since a tick earlier is a tick more on. A candidate is
        woken now when that tick is now, or when the ticks up to it have no room left
        for it (:data:`EARLY_SHARE` wake-ups a tick, those due earlier first). One at a
        time, the forecast updated after each.
        """
        Ts, t = self.Ts, req.t
        costs = model.costs
        L = max(1, int(round(self.on_ticks())))  # ticks on after a wake by the timer
        E = max(1, int(round(self.on_ticks(early=True))))  # after an early one
        age = np.where(self._start[on] >= 0, req.tick - self._start[on], 0)
        rest = np.maximum(1, L - age)
        planned, x = self._until_plans(req, on)
        rest[planned] = self.stay_ticks(x[planned], age[planned])
        wake = np.maximum(1, np.ceil((req.wake_at[off] - t) / Ts - 1e-9).astype(np.int64))  # first tick on
        T = max(1, int(round(self.off_ticks()))) if self._off_count else int(wake.max())
        H = int(max(rest.max(initial=0), wake.max())) + 2 * (L + T) + 2
        cycle = (L, T, H, costs)
        n, pts = _cycles_total(-age, age + rest, 0.0, *cycle)
        n_off, pts_off = _cycles_total(wake, np.full(wake.size, L), costs[1], *cycle)
        n, pts = n + n_off, pts + pts_off
        excess = model.excess(n, pts)
        if not excess.any():
            return np.zeros(0, dtype=np.int64)
        n_off, pts_off = _cycles(wake, L, costs[1], *cycle)  # drone by drone
        n_e, pts_e = _cycles(np.arange(int(wake.max())), E, costs[2], *cycle)  # woken at each tick s
        shifts = np.arange(n_e.shape[0])
        picked = []
        left = np.ones(off.size, dtype=bool)
        most = max(1, int(self.EARLY_SHARE * model.empty))  # early wake-ups in a tick
        while len(picked) < most:
            cand = np.flatnonzero(left & (n_off * (excess > 0)).any(axis=1))  # on in an overloaded tick
            if not cand.size:
                break
            now = model.objective(n, pts)
            moved_n = n + n_e[None] - n_off[cand][:, None]  # (candidate, tick woken, tick)
            moved_pts = pts + pts_e[None] - pts_off[cand][:, None]
            ahead = wake[cand][:, None] - shifts[None, :]  # ticks of off-phase cut short
            net = now - model.objective(moved_n, moved_pts) - self.SHIFT_COST * model.a * ahead * L / (L + T)
            net = np.where(ahead > 0, net, -np.inf)
            best = net.max(axis=1)
            good = best > 1e-9
            cand, net, best = cand[good], net[good], best[good]
            if not cand.size:
                break
            # the latest tick that does (nearly) as well; a wake-up goes there unless the ticks
            # up to it have no room for it (most a tick, the ones due earlier first)
            latest = shifts.size - 1 - np.argmax((net >= best[:, None] * (1 - self.SLACK))[:, ::-1], axis=1)
            order = np.lexsort((off[cand], -best, latest))
            due = np.flatnonzero(np.arange(order.size) >= most * latest[order])
            if not due.size:
                break
            k = cand[order[due[0]]]
            picked.append(off[k])
            left[k] = False
            n, pts = n + n_e[0] - n_off[k], pts + pts_e[0] - pts_off[k]
            n_off[k], pts_off[k] = 0.0, 0.0
            excess = model.excess(n, pts)
        return np.asarray(picked, dtype=np.int64)


def _cycles_total(start: np.ndarray, first: np.ndarray, start_cost: float, L: int, T: int, H: int,
                  costs) -> tuple[np.ndarray, np.ndarray]:
    """The sums over the drones of :func:`_cycles` (``start``, ``first``: (k,) int
    arrays), from the ends of the on-phases: O(k + H) instead of O(k H)."""
    start = np.asarray(start, dtype=np.int64)
    end = start + np.asarray(first, dtype=np.int64)
    cyc = L + T
    m = max(0, -(-(H - int(end.min(initial=H)) - T) // cyc)) + 1  # later on-phases that can begin before H
    later = (end[:, None] + T + cyc * np.arange(m)[None, :]).ravel()
    begins = np.concatenate([start, later])
    ends = np.concatenate([end, later + L])
    n = (np.bincount(np.clip(begins, 0, H), minlength=H + 1)
         - np.bincount(np.clip(ends, 0, H), minlength=H + 1)).cumsum()[:H].astype(float)
    at = np.concatenate([start + 1, later + 1, ends, ends + 1])
    cost = np.concatenate([np.full(start.size, start_cost), np.full(later.size, costs[1]),
                           np.full(ends.size, costs[3]), np.full(ends.size, costs[4])])
    inside = (at >= 0) & (at < H)
    return n, np.bincount(at[inside], cost[inside], minlength=H)[:H]


def _cycles(start, first, start_cost: float, L: int, T: int, H: int, costs) -> tuple[np.ndarray, np.ndarray]:
    """Forecast of drones going round their cycles over ticks ``0 .. H-1``.

    A drone comes on at tick ``start`` for ``first`` ticks (arrays of one shape; a
    start in the past for a drone on now), then is off ``T`` ticks and on ``L`` ticks,
    over and over. Returns ``(on, pts)``, shape ``start.shape + (H,)``: whether it is
    on, and the samples its link switches take from each tick (``start_cost`` after
    its first start, ``costs[1]`` after the later ones, ``costs[3]`` and ``costs[4]``
    at the first tick off and the next).
    """
    k = np.arange(H)
    rel = k - np.asarray(start)[..., None]
    f = np.asarray(first)[..., None]
    later = rel - f - T  # ticks into the periodic part
    cyc = L + T
    phase = np.where(later >= 0, later % cyc, -1)
    on = ((rel >= 0) & (rel < f)) | ((phase >= 0) & (phase < L))
    pts = (start_cost * (rel == 1) + costs[1] * (later >= 1) * ((later - 1) % cyc == 0)
           + costs[3] * ((rel == f) | ((later >= L) & (phase == L)))
           + costs[4] * ((rel == f + 1) | ((later >= L + 1) & (phase == (L + 1) % cyc))))
    return on.astype(float), pts


class _LoadModel:
    """What a tick carries, learnt by :class:`Stagger`, in samples of airtime.

    A tick carries ``empty - costs . x`` samples next to the frames that answer no
    sample, ``x`` the counts of :data:`Stagger.COSTS`, give or take a standard
    deviation ``sqrt(var[0] + var[1] n)`` with ``n`` drones on. A forecast tick with
    ``n`` drones on and switching costs ``pts`` has the load
    ``(1 / slack + rho) n + pts + spread sd(n)``: it fits when at most ``empty``.
    """

    def __init__(self, empty: float, costs: np.ndarray, var: np.ndarray, per_sample: float, spread: float):
        self.empty = empty
        self.costs = costs
        self.var = var
        self.a = per_sample + costs[0]
        self.spread = spread

    def load(self, n: np.ndarray, pts: np.ndarray) -> np.ndarray:
        """Load (samples) of ticks with ``n`` drones on and switching costs ``pts``."""
        n = np.maximum(n, 0.0)
        return self.a * n + pts + self.spread * np.sqrt(self.var[0] + self.var[1] * n)

    def excess(self, n: np.ndarray, pts: np.ndarray) -> np.ndarray:
        """Load (samples) beyond what a tick carries, per tick."""
        return np.maximum(self.load(n, pts) - self.empty, 0.0)

    def objective(self, n: np.ndarray, pts: np.ndarray) -> np.ndarray:
        """What the planner lowers: the excess summed over the ticks (last axis)."""
        return self.excess(n, pts).sum(-1)


class TDMA:
    """A fixed slot per drone: ``slots`` drones per tick (see module docstring)."""

    name = "tdma"

    def __init__(self, drones: int, slots: int):
        self.slots = max(1, int(slots))
        self.frame = math.ceil(drones / self.slots)
        self.owner_tick = np.arange(drones) // self.slots

    def grant(self, req: Requests, fit: Fit) -> np.ndarray:
        mine = req.want & (self.owner_tick == req.tick % self.frame)
        return _prefix(np.flatnonzero(mine), fit)


class RoundRobin:
    """Waiting drones in cyclic order from the one after the last served."""

    name = "round-robin"

    def __init__(self, drones: int):
        self.drones = drones
        self.next = 0

    def grant(self, req: Requests, fit: Fit) -> np.ndarray:
        waiting = np.flatnonzero(req.want)
        order = waiting[np.argsort((waiting - self.next) % self.drones, kind="stable")]
        granted = _prefix(order, fit)
        if granted.size:
            self.next = (int(granted[-1]) + 1) % self.drones
        return granted


class FIFO:
    """Waiting drones in the order their requests became due (ties: drone index)."""

    name = "fifo"

    def grant(self, req: Requests, fit: Fit) -> np.ndarray:
        waiting = np.flatnonzero(req.want)
        return _prefix(waiting[np.lexsort((waiting, req.since[waiting]))], fit)


def make_scheduler(spec, drones: int, slots: int, lookahead: float, Ts: float = 1.0, slack: int = 1,
                   on_time: float = 0.0) -> Scheduler:
    """The scheduler of a :class:`~fleet_sim.scenario.SchedulerSpec`.

    ``slots``: samples one tick carries (for ``tdma``); ``lookahead``: the default
    forecast horizon of ``edf`` (s); ``Ts`` (s), ``slack`` (ticks) and ``on_time`` (s):
    the sample period, deadline slack and prior on-phase length of ``stagger``.
    """
    if spec.kind == "stagger":
        return Stagger(drones, Ts, slack, on_time)
    if spec.kind == "edf":
        return EDF(spec.early_wake, lookahead if spec.lookahead is None else spec.lookahead)
    if spec.kind == "tdma":
        return TDMA(drones, slots)
    if spec.kind == "round-robin":
        return RoundRobin(drones)
    if spec.kind == "fifo":
        return FIFO()
    raise ValueError(f"unknown scheduler {spec.kind!r}")
