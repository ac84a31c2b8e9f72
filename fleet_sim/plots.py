"""Report figures of the offline design, of simulation runs and of studies.

Matplotlib is used here and nowhere else; the simulation core never imports this
module. No pyplot state is involved: every figure is a :class:`ReportFigure`
(a :class:`matplotlib.figure.Figure` with its own Agg canvas), so any process (a
test run, a Dask worker) can draw safely, and a figure shows itself inline in
Jupyter or IPython (it renders to PNG through ``_repr_png_``).

Every figure function draws either into a new figure or into the Axes given as
``ax=`` (one Axes, or a sequence or 2-D array of them for several panels) or into
a given ``fig=``, and returns the :class:`~matplotlib.figure.Figure`. Writing a
file is a separate step, :func:`save_figure`.

The module has two layers:

* **geometry** (plain arrays, no drawing): boundaries of ``W``, ``R(t)`` and
  ``A_D(t)`` (for axes with more than 2 states their projection on the first two,
  position and velocity), the switching curve ``M_1`` clipped to a window, and the
  worst-case off-phase trajectory;
* **drawing**: :func:`draw_safe_sets` (``W``, ``S*``, ``S*_used``), reused by every
  phase-plane figure, and the figures: :func:`plot_design`, :func:`plot_trajectory`,
  :func:`plot_timeseries`, :func:`plot_timeline`, :func:`plot_gauge`,
  :func:`plot_channel`, :func:`plot_compare`, :func:`plot_sweep`, :func:`plot_sizing`.

Labels say what a state is where the axis's component does (:func:`state_label`):
a translational axis (component north, east or down) has the state [position (m),
velocity (m/s)] (a third state is the actuator, m/s^2) and the input acceleration
(m/s^2). States are in the axis's own units, shape (..., n); times in s.
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from scipy.special import exprel

from policies.model import AxisModel, SafeRegion, box, weighted_ball
from policies.sets import Design, boundary_point_AD, boundary_point_R
from policies.time_optimal import MinMaxFeedback

__all__ = [
    "ReportFigure",
    "new_figure",
    "save_figure",
    "note",
    "state_label",
    "Window",
    "region_boundary",
    "reachable_boundary",
    "attainable_boundary",
    "settling_time",
    "switching_branches",
    "worst_off_trajectory",
    "SafeSets",
    "design_title",
    "draw_safe_sets",
    "plot_design",
    "plot_trajectory",
    "plot_timeseries",
    "plot_timeline",
    "plot_gauge",
    "plot_channel",
    "plot_compare",
    "plot_sweep",
    "plot_sizing",
]

DPI = 150
VISIBLE = 1e-2
"""Relative difference of two times below which their sets are drawn as one line."""
ZOOM = 0.125
"""Half-size of the inset's magnified region, as a fraction of the panel's."""
STYLE = {
    "font.size": 9.5,
    "axes.titlesize": 10,
    "axes.labelsize": 10,
    "legend.fontsize": 8,
    "xtick.labelsize": 8.5,
    "ytick.labelsize": 8.5,
    "axes.linewidth": 0.8,
    "axes.formatter.limits": (-3, 4),
    "font.family": "DejaVu Sans",
    "mathtext.fontset": "dejavusans",
}
"""Matplotlib settings for report figures, applied inside ``rc_context`` only."""

COLORS = {
    "W": "#222222",
    "S": "#1f5fa8",
    "curve": "#c0392b",
    "AD": "#2e8b57",
    "traj": "#7d3c98",
    "touch": "#000000",
}


# ----------------------------------------------------------------------------
# Geometry (no matplotlib)
# ----------------------------------------------------------------------------
@dataclass(frozen=True)
class Window:
    """A plot window ``|x_i| <= half[i]`` centred at the origin (state units)."""

    half: np.ndarray

    @classmethod
    def around(cls, points: np.ndarray, margin: float = 1.12) -> "Window":
        """The symmetric window holding ``points`` (shape (m, 2)) with a relative margin."""
        half = np.max(np.abs(points), axis=0) * margin
        return cls(np.where(half > 0, half, 1.0))

    def contains(self, x: np.ndarray) -> np.ndarray:
        """Membership of states ``x`` (shape (..., n), n >= 2: of their first two
        components); bool (...)."""
        return np.all(np.abs(x[..., :2]) <= self.half, axis=-1)


def _projected_region(region: SafeRegion) -> SafeRegion:
    """The projection of a safe region of n > 2 states on its first two (a region of 2 states).

    A weighted ball ``||x / s|| <= 1`` projects to the ellipse of ``s[:2]``, a box to the
    rectangle of its first two limits.
    """
    info = region.describe()
    if info.get("kind") == "box":
        return box(np.asarray(info["limits"][:2]), 2)
    if info.get("kind") in ("ball", "weighted-ball"):
        return weighted_ball(np.asarray(region.scales[:2]), 2)
    raise ValueError(f"cannot project a safe region of kind {info.get('kind')!r} on two states")


def _in_plane(eta: np.ndarray, n: int) -> np.ndarray:
    """Normals of the (x1, x2) plane (shape (k, 2)) as normals of the n-state space (k, n)."""
    return np.concatenate([eta, np.zeros(eta.shape[:-1] + (n - 2,))], axis=-1) if n > 2 else eta


def region_boundary(region: SafeRegion, num: int = 721) -> np.ndarray:
    """Closed polygon of ``∂W`` for a 2-state safe region, shape (m, 2); for more
    states, of its projection on the first two.

    A box is drawn as its rectangle (corners exact); any other region radially
    from its gauge, ``x = u / gauge(u)`` for ``num`` unit directions ``u`` (for a
    weighted ball this is the ellipse ``x = scales * (cos, sin)``). Every vertex
    has gauge 1.
    """
    if region.n > 2:
        return region_boundary(_projected_region(region), num)
    if region.n != 2:
        raise ValueError(f"region_boundary draws regions of 2 or more states, this one has n = {region.n}")
    info = region.describe()
    if info.get("kind") == "box":
        l1, l2 = info["limits"]
        corners = np.array([[l1, l2], [-l1, l2], [-l1, -l2], [l1, -l2]], dtype=float)
        return np.vstack([corners, corners[:1]])
    theta = np.linspace(0.0, 2.0 * np.pi, num)
    u = np.stack([np.cos(theta), np.sin(theta)], axis=-1)
    return u / np.asarray(region.gauge(u))[:, None]


def _trace(point_of: Callable[[np.ndarray], np.ndarray], num: int, rel_tol: float = 4e-3,
           rounds: int = 8) -> np.ndarray:
    """Closed boundary of a convex 2-D set from its boundary point per outward normal.

    Normals ``eta(theta)`` cover the full circle; wherever two neighbouring points
    lie farther apart than ``rel_tol`` times the set's size the angle between them
    is bisected (up to ``rounds`` times), so tightly curved stretches (near the
    corners of a reachable set) are drawn as finely as the rest. Shape (m, 2).
    """
    theta = np.linspace(0.0, 2.0 * np.pi, num, endpoint=False)

    def points(th):
        return np.asarray(point_of(np.stack([np.cos(th), np.sin(th)], axis=-1)), dtype=float)

    pts = points(theta)
    size = max(float(np.max(np.linalg.norm(pts, axis=-1))), 1e-300)
    for _ in range(rounds):
        gap = np.linalg.norm(np.roll(pts, -1, axis=0) - pts, axis=-1)
        wide = np.flatnonzero(gap > rel_tol * size)
        if wide.size == 0:
            break
        nxt = np.where(wide + 1 < theta.size, theta[(wide + 1) % theta.size], 2.0 * np.pi)
        mid = 0.5 * (theta[wide] + nxt)
        theta = np.concatenate([theta, mid])
        pts = np.concatenate([pts, points(mid)])
        order = np.argsort(theta)
        theta, pts = theta[order], pts[order]
    return np.vstack([pts, pts[:1]])


def reachable_boundary(model: AxisModel, t: float, num: int = 720) -> np.ndarray:
    """Closed boundary of ``R(t)`` (e.g. ``S* = R(t_max)``), shape (m, 2).

    Points are :func:`policies.sets.boundary_point_R` over normals around the full
    circle, so every point has min-max time ``t`` (s) to the origin. For more than
    2 states it is the boundary of the projection on the first two (the support
    points of normals in that plane, projected).
    """
    n = model.n
    return _trace(lambda eta: boundary_point_R(model, _in_plane(eta, n), t)[..., :2], num)


def attainable_boundary(model: AxisModel, t: float, num: int = 720) -> np.ndarray:
    """Closed boundary of ``A_D(t)`` (disturbance alone, ``u = 0``), shape (m, 2);
    projected on the first two states as :func:`reachable_boundary` is.

    ``t`` in s, finite (for ``A_D(inf)`` of a Hurwitz axis use :func:`settling_time`).
    """
    n = model.n
    return _trace(lambda eta: boundary_point_AD(model, _in_plane(eta, n), t)[..., :2], num)


def settling_time(model: AxisModel) -> float:
    """A finite stand-in for ``t = inf`` for a Hurwitz axis: ``50 / min |lam|`` (s).

    Every mode has decayed by ``e^-50`` by then, so ``A_D`` of this time is
    ``A_D(inf)`` to plotting (and double) precision. (``support_AD`` and
    ``boundary_point_AD`` with ``t = inf`` are avoided: they drop the infinite
    last piece when the switching function has no zero.)
    """
    if not model.hurwitz:
        raise ValueError("A_D(inf) is bounded only for a Hurwitz axis (all eigenvalues < 0)")
    return 50.0 / float(np.min(np.abs(model.lam)))


def switching_branches(feedback: MinMaxFeedback, window: Window,
                       num: int = 600) -> tuple[np.ndarray, np.ndarray]:
    """The switching curve ``M_1`` inside ``window``, as ``(M1_plus, M1_minus)``.

    Each branch starts at the origin and runs outward (shape (m, 2)); it ends
    where it first leaves the window (its last point on the window's edge), or, for a curve that stays
    inside (an unstable axis whose ``X_0`` is smaller than the window), where it
    has converged to a corner of ``X_0``.
    """
    lam = np.abs(feedback.model.lam)
    s_cap = 40.0 / np.min(lam[lam > 0])  # the curve has converged long before (s)
    s_hi = 1.0 / np.max(lam)
    while s_hi < s_cap and window.contains(feedback.switching_curve(s_hi, 2)[-1]):
        s_hi *= 2.0
    s_hi = min(s_hi, s_cap)
    fine = feedback.switching_curve(s_hi, 4001)[4000:]  # M1- from the origin outward
    outside = np.flatnonzero(~window.contains(fine))
    if outside.size:  # bisect the first exit between two grid points
        lo, hi = s_hi * (outside[0] - 1) / 4000.0, s_hi * outside[0] / 4000.0
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            if window.contains(feedback.switching_curve(mid, 2)[-1]):
                lo = mid
            else:
                hi = mid
        s_hi = hi
    curve = feedback.switching_curve(s_hi, num)
    plus = curve[: num][::-1]
    minus = curve[num - 1:]
    return plus, minus


def worst_off_trajectory(design: Design, num: int = 2000) -> tuple[np.ndarray, np.ndarray]:
    """The worst-case off phase: from the origin, ``u = 0``, ``d = worst_off_disturbance``.

    Runs for ``t_contact`` (s) and ends on ``∂R(t_reach)`` (``∂S*`` for ideal
    feedback) at the contact point. The
    disturbance is bang-bang; its switch instants are located (bisection on
    :meth:`Design.worst_off_disturbance`) and inserted into a grid of ``num``
    steps, and each mode ``xi_i' = lam_i xi_i + d`` (``P^-1 B = 1``) is integrated
    exactly over every piece of constant ``d``.

    Returns
    -------
    times : ndarray, shape (m,)
        s, from 0 to ``t_contact``.
    states : ndarray, shape (m, n)
        State units. Empty (``m = 0``) when feedback is never needed.
    """
    model = design.model
    if design.t_contact is None:
        return np.empty(0), np.empty((0, model.n))
    t_c = float(design.t_contact)
    grid = np.linspace(0.0, t_c, num + 1)
    d = design.worst_off_disturbance(grid)
    cells = np.flatnonzero(d[:-1] != d[1:])
    lo, hi = grid[cells], grid[cells + 1]
    d_lo = d[cells]
    for _ in range(64):
        mid = 0.5 * (lo + hi)
        same = design.worst_off_disturbance(mid) == d_lo
        lo, hi = np.where(same, mid, lo), np.where(same, hi, mid)
    times = np.union1d(grid, 0.5 * (lo + hi))
    h = np.diff(times)
    d_piece = design.worst_off_disturbance(0.5 * (times[:-1] + times[1:]))
    xi = np.zeros((times.size, model.n))
    for k in range(h.size):
        lh = model.lam * h[k]
        xi[k + 1] = np.exp(lh) * xi[k] + d_piece[k] * h[k] * exprel(lh)
    return times, model.from_eigen(xi)


# ----------------------------------------------------------------------------
# Drawing
# ----------------------------------------------------------------------------
class ReportFigure(Figure):
    """A :class:`~matplotlib.figure.Figure` with its own Agg canvas that shows itself
    inline in Jupyter and IPython.

    A figure made without pyplot has no inline display of its own (IPython prints
    ``<Figure size ... with N Axes>``); this one gives IPython a PNG through
    ``_repr_png_``, drawn as :func:`save_figure` writes it. Where a notebook has
    matplotlib's inline backend active, its own Figure printer is used instead,
    with the same result.
    """

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        FigureCanvasAgg(self)

    def _repr_png_(self) -> bytes:
        buf = io.BytesIO()
        save_figure(self, buf, format="png")
        return buf.getvalue()


def new_figure(width: float = 6.4, height: float = 4.2) -> ReportFigure:
    """An empty :class:`ReportFigure`, ``width`` x ``height`` inches at :data:`DPI`,
    constrained layout."""
    return ReportFigure(figsize=(width, height), dpi=DPI, layout="constrained")


def save_figure(fig, path, **kwargs):
    """Write a figure to ``path`` (a file name, ``Path`` or binary file object).

    The format follows the suffix (PNG for ``.png``); the report style, :data:`DPI`
    and, for a figure without a constrained layout (one made by the caller), a tight
    bounding box are applied unless ``kwargs`` (passed on to
    :meth:`~matplotlib.figure.Figure.savefig`) say otherwise.

    Returns
    -------
    path
        The ``path`` given (a ``str`` becomes a :class:`~pathlib.Path`).
    """
    from matplotlib import rc_context

    if isinstance(path, str):
        path = Path(path)
    from matplotlib.layout_engine import ConstrainedLayoutEngine

    # A constrained layout already keeps every label inside the figure; a tight
    # bounding box would draw the figure a second time to find the same edges.
    laid_out = isinstance(fig.get_layout_engine(), ConstrainedLayoutEngine)
    options = {"dpi": DPI, "bbox_inches": None if laid_out else "tight", "pad_inches": 0.1, **kwargs}
    with rc_context(STYLE):
        fig.savefig(path, **options)
    return path


def _panels(count: int, ax=None, fig=None, *, widths: Sequence[float] | None = None,
            width: float = 4.6, height: float = 5.8, rows: int = 1, **subplots):
    """The figure and the ``rows`` x ``count`` Axes to draw in: ``ax`` if given (one
    Axes, or a sequence or 2-D array of ``rows * count``), else new ones in ``fig``
    or in a new :class:`ReportFigure`.

    ``widths`` are the columns' relative widths (1 = ``width`` inches); ``height`` is
    the figure's height (inches). Returns ``(fig, axes)`` with ``axes`` a list (one
    row) or a list of rows.
    """
    if ax is not None:
        given = np.asarray(ax, dtype=object).reshape(-1)
        if given.size != rows * count:
            raise ValueError(f"this figure draws {rows * count} panel(s); 'ax' holds {given.size} Axes")
        grid = given.reshape(rows, count)
        fig = grid[0, 0].figure
    else:
        widths = list(widths) if widths is not None else [1.0] * count
        if fig is None:
            fig = new_figure(width * sum(widths), height)
        grid = fig.subplots(rows, count, squeeze=False, width_ratios=widths, **subplots)
    grid = [list(r) for r in grid]
    return fig, (grid[0] if rows == 1 else grid)


def _style():
    """``rc_context`` with the report style (drawing happens inside it)."""
    from matplotlib import rc_context

    return rc_context(STYLE)


def _grid(ax, axis: str = "both") -> None:
    ax.grid(True, axis=axis, color="#b0b0b0", lw=0.5, alpha=0.5)


def _integer_ticks(ax, axis: str = "y") -> None:
    """Integer tick values on a count axis (deadline misses, frames, episodes)."""
    from matplotlib.ticker import MaxNLocator

    (ax.yaxis if axis == "y" else ax.xaxis).set_major_locator(MaxNLocator(integer=True))


def note(ax, text: str) -> None:
    """Mark a panel that has nothing to show: ``text`` centred, no ticks."""
    ax.text(0.5, 0.5, text, transform=ax.transAxes, ha="center", va="center", color="#555555",
            fontsize="medium", wrap=True)
    ax.set_xticks([])
    ax.set_yticks([])


TRANSLATIONAL = ("north", "east", "down")
"""Components whose axis is a translation: state [position (m), velocity (m/s), ...]."""

_STATE_NAMES = ("position", "velocity", "actuator")
_STATE_UNITS = ("m", "m/s", "m/s²")


def state_label(component: str, n: int, index) -> str:
    """Axis label of state ``index`` of an axis with ``n`` states, or of its input.

    Parameters
    ----------
    component : str
        The axis's component (``north``, ``east``, ``down`` or ``none``).
    n : int
        Number of states.
    index : int or {"u", "d", "input"}
        0-based state index, or the input ``u``, the disturbance ``d`` or both
        (``"input"``, they share units).

    Returns
    -------
    str
        For a translational axis: ``position $x_1$ (m)``, ``velocity $x_2$ (m/s)``,
        for ``n = 3`` also ``actuator $x_3$ (m/s²)`` (further states plain ``$x_i$``);
        ``acceleration $u$ (m/s²)``, ``disturbance $d$ (m/s²)``. For ``none``
        (units unknown): ``$x_1$``, ``$x_2$``, ..., ``$u$``, ``$d$``.
    """
    moving = component in TRANSLATIONAL
    if index in ("u", "d", "input"):
        symbol = {"u": "$u$", "d": "$d$", "input": "$u$, $d$"}[index]
        if not moving:
            return symbol
        word = {"u": "acceleration ", "d": "disturbance ", "input": "input "}[index]
        return f"{word}{symbol} (m/s²)"
    index = int(index)
    if not 0 <= index < n:
        raise ValueError(f"state index {index} out of range for n = {n}")
    symbol = f"$x_{index + 1}$" if index < 9 else f"$x_{{{index + 1}}}$"
    if moving and index < len(_STATE_NAMES) and (index < 2 or n == 3):
        return f"{_STATE_NAMES[index]} {symbol} ({_STATE_UNITS[index]})"
    return symbol


def _panel_width(window: Window) -> float:
    """Relative width of an equal-aspect panel showing ``window`` (clamped to 0.8..1.5)."""
    return float(np.clip(window.half[0] / window.half[1], 0.8, 1.5))


def _resample(pts: np.ndarray, num: int = 400) -> np.ndarray:
    """``num`` points evenly spaced along a polyline (shape (m, 2))."""
    pts = pts[np.all(np.isfinite(pts), axis=-1)]
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=-1))])
    if pts.shape[0] < 2 or arc[-1] == 0:
        return pts
    at = np.linspace(0.0, arc[-1], num)
    return np.stack([np.interp(at, arc, pts[:, 0]), np.interp(at, arc, pts[:, 1])], axis=-1)


def _rel_diff(a: float, b: float) -> float:
    return abs(a - b) / max(abs(a), abs(b), 1e-300)


def _visibly_different(a: float, b: float) -> bool:
    """Whether sets grown for times ``a`` and ``b`` (s) differ by more than a line width."""
    return _rel_diff(a, b) > VISIBLE


@dataclass(frozen=True)
class SafeSets:
    """Boundaries of ``W``, ``S* = R(t_max)`` and ``S*_used`` (shapes (m, 2)).

    ``S_used`` is ``None`` when it is indistinguishable from ``S_star`` at plot
    resolution (relative difference of the times below :data:`VISIBLE`).
    """

    W: np.ndarray
    S_star: np.ndarray
    S_used: np.ndarray | None
    window: Window

    @classmethod
    def of(cls, design: Design) -> "SafeSets":
        model = design.model
        W = region_boundary(model.region)
        S = reachable_boundary(model, design.t_max)
        S_used = None
        if _visibly_different(design.t_max_used, design.t_max):
            S_used = reachable_boundary(model, design.t_max_used)
        return cls(W, S, S_used, Window.around(W))


def _line(ax, pts, labels: bool, label: str, **kw):
    ax.plot(pts[:, 0], pts[:, 1], label=label if labels else None, **kw)


def draw_safe_sets(ax, design: Design, sets: SafeSets | None = None, *,
                   frame: bool = True, component: str = "none") -> SafeSets:
    """Draw ``∂W``, ``∂S*`` and (if visibly different) ``∂S*_used`` on ``ax``.

    The common background of every phase-plane figure (for more than 2 states, the
    projection on the first two: position and velocity). With ``frame`` (default)
    it also sets the limits to a window around ``W``, equal aspect (unless ``W``
    is more than 4 times longer along one state than the other), tick locators,
    state labels (:func:`state_label` of ``component``), a light grid and legend
    labels; without, it only draws the lines (for a zoomed inset).

    Returns the :class:`SafeSets` drawn (computed from ``design`` unless given).
    """
    sets = sets or SafeSets.of(design)
    _line(ax, sets.W, frame, r"$\partial W$ (safe region)", color=COLORS["W"], lw=1.8, zorder=3)
    _line(ax, sets.S_star, frame, r"$\partial S^*$ = $\partial R(t_{max})$", color=COLORS["S"],
          lw=1.6, zorder=4)
    if sets.S_used is not None:
        _line(ax, sets.S_used, frame, rf"$\partial S^*_{{used}} = \partial R({design.t_max_used:.4f})$",
              color=COLORS["S"], lw=1.2, ls=(0, (4, 2.5)), zorder=4)
    ax.axhline(0.0, color="#808080", lw=0.5, zorder=1)
    ax.axvline(0.0, color="#808080", lw=0.5, zorder=1)
    if frame:
        from matplotlib.ticker import MaxNLocator

        half = sets.window.half
        ax.set_xlim(-half[0], half[0])
        ax.set_ylim(-half[1], half[1])
        if 0.25 <= half[0] / half[1] <= 4.0:
            ax.set_aspect("equal", adjustable="box")
        wide = half[0] / half[1] >= 0.9  # room for six tick labels along x
        ax.xaxis.set_major_locator(MaxNLocator(nbins=6 if wide else 4, symmetric=True))
        ax.yaxis.set_major_locator(MaxNLocator(nbins=6, symmetric=True))
        n = design.model.n
        ax.set_xlabel(state_label(component, n, 0))
        ax.set_ylabel(state_label(component, n, 1))
        _grid(ax)
    return sets


@dataclass(frozen=True)
class _DesignPicture:
    """Everything :func:`plot_design` draws for one axis, as arrays (state units)."""

    sets: SafeSets
    M1_plus: np.ndarray
    M1_minus: np.ndarray
    A_D: np.ndarray | None  # A_D(t_off), or A_D(inf) when feedback is never needed
    A_contact: np.ndarray | None  # A_D(t_contact) if visibly larger than A_D(t_off)
    trajectory: np.ndarray | None
    contact: np.ndarray | None

    @classmethod
    def of(cls, design: Design) -> "_DesignPicture":
        """The picture of ``design``; for more than 2 states every curve and point is
        projected on the first two (the sets as projections, :func:`reachable_boundary`)."""
        model = design.model
        sets = SafeSets.of(design)
        plus, minus = switching_branches(MinMaxFeedback(model), sets.window)
        plus, minus = plus[:, :2], minus[:, :2]
        if design.t_off is None:
            A_D = None
            if model.hurwitz:
                A_D = attainable_boundary(model, settling_time(model))
            return cls(sets, plus, minus, A_D, None, None, None)
        A_D = attainable_boundary(model, design.t_off)
        A_contact = None
        if _visibly_different(design.t_contact, design.t_off):
            A_contact = attainable_boundary(model, design.t_contact)
        _, traj = worst_off_trajectory(design)
        contact = boundary_point_AD(model, design.eta_contact, design.t_contact)
        return cls(sets, plus, minus, A_D, A_contact, traj[:, :2], contact[:2])


def _draw_picture(ax, design: Design, pic: _DesignPicture, *, frame: bool, component: str = "none") -> None:
    draw_safe_sets(ax, design, pic.sets, frame=frame, component=component)
    _line(ax, pic.M1_plus, frame, r"$M_1^+$", color=COLORS["curve"], lw=1.2, zorder=2)
    _line(ax, pic.M1_minus, frame, r"$M_1^-$", color=COLORS["curve"], lw=1.2,
          ls=(0, (1.5, 1.5)), zorder=2)
    ax.plot([0.0], [0.0], "o", color="k", ms=3.5 if frame else 4.5, zorder=6)
    if pic.A_D is not None:
        label = r"$A_D(\infty)$" if design.t_off is None else r"$A_D(t_{off})$ (used $t_{off}$)"
        ax.fill(pic.A_D[:, 0], pic.A_D[:, 1], color=COLORS["AD"], alpha=0.18, lw=0, zorder=1)
        _line(ax, pic.A_D, frame, label, color=COLORS["AD"], lw=1.0, zorder=4)
    if pic.A_contact is not None:
        _line(ax, pic.A_contact, frame,
              r"$A_D(t_{off} + t_{react})$",
              color=COLORS["AD"], lw=0.9, ls=(0, (4, 2)), zorder=4)
    if pic.trajectory is not None:
        _line(ax, pic.trajectory, frame, r"worst-case off phase, $u = 0$",
              color=COLORS["traj"], lw=1.4 if frame else 1.8, zorder=5)
        where = r"$\partial S^*_{used}$" if pic.sets.S_used is not None else r"$\partial S^*$"
        ax.plot([pic.contact[0]], [pic.contact[1]], marker="*", color=COLORS["touch"],
                ms=9 if frame else 12, ls="none", label=f"contact with {where}" if frame else None,
                zorder=7)


def _zoom_on_contact(ax, design: Design, pic: _DesignPicture) -> None:
    """Inset magnifying the contact of ``A_D`` with ``∂S*``, if ``A_D`` is small.

    Placed in the corner of the panel that the drawn lines cross least; left out
    on a far from square panel or when every corner would hide the picture.
    """
    half = pic.sets.window.half
    extent = np.max(np.abs(pic.A_D), axis=0)
    if pic.contact is None or np.any(extent > 0.4 * half) or not 2 / 3 <= half[0] / half[1] <= 1.5:
        return
    zoom = ZOOM * half  # half-size of the magnified region (state units)
    size = 0.34  # inset size, fraction of the panel
    lines = [pic.sets.S_star, pic.M1_plus, pic.M1_minus, pic.A_D, pic.trajectory]
    if pic.sets.S_used is not None:
        lines.append(pic.sets.S_used)
    drawn = np.vstack([_resample(p) for p in lines] + [_resample(pic.sets.W)])
    weight = np.concatenate([np.ones(drawn.shape[0] - 400), np.full(400, 0.2)])  # W may be hidden a bit
    frac = 0.5 + 0.5 * drawn / half  # panel fractions of the drawn points
    corners = [(1 - size - 0.02, 0.02), (0.02, 1 - size - 0.02), (1 - size - 0.02, 1 - size - 0.02),
               (0.02, 0.02)]
    # The magnified region itself must stay visible, so keep the inset off it.
    box_frac = 0.5 + 0.5 * (pic.contact + np.array([[-1, -1], [1, 1]]) * zoom) / half

    def cost(c):
        x0, y0 = c
        inside = ((frac[:, 0] > x0) & (frac[:, 0] < x0 + size) &
                  (frac[:, 1] > y0) & (frac[:, 1] < y0 + size))
        hits_box = not (box_frac[1, 0] < x0 or box_frac[0, 0] > x0 + size or
                        box_frac[1, 1] < y0 or box_frac[0, 1] > y0 + size)
        return float(np.sum(weight[inside])) + (1e9 if hits_box else 0.0)

    x0, y0 = min(corners, key=cost)
    if cost((x0, y0)) > 0.02 * (drawn.shape[0] - 400):
        return
    inset = ax.inset_axes([x0, y0, size, size])
    _draw_picture(inset, design, pic, frame=False)
    c = pic.contact
    inset.set_xlim(c[0] - zoom[0], c[0] + zoom[0])
    inset.set_ylim(c[1] - zoom[1], c[1] + zoom[1])
    inset.set_xticks([])
    inset.set_yticks([])
    inset.set_facecolor("white")
    for spine in inset.spines.values():
        spine.set_edgecolor("#555555")
        spine.set_linewidth(0.8)
    inset.text(0.04, 0.96, f"×{1 / ZOOM:.0f}", transform=inset.transAxes, fontsize=7,
               va="top", ha="left", color="#555555")
    ax.indicate_inset_zoom(inset, edgecolor="#555555", alpha=0.9, lw=0.7)


def design_title(name: str, design: Design) -> str:
    """Panel title: axis name, ``t_max`` and ``t_off*(0)`` (s, 4 decimals), and the
    values a sampled implementation uses, or that feedback is never needed."""
    if design.t_off is None:
        return (f"axis {name}:  $t_{{max}}$ = {design.t_max:.4f} s\n"
                "feedback never needed again once in $S^*$")
    used = ""
    if (_rel_diff(design.t_max_used, design.t_max) > 1e-9
            or _rel_diff(design.t_off, design.t_off_ideal) > 1e-9):
        used = (f"\nused (sampled): $t_{{max}}$ = {design.t_max_used:.4f} s, "
                f"$t_{{off}}$ = {design.t_off:.4f} s")
    return (f"axis {name}:  $t_{{max}}$ = {design.t_max:.4f} s,  "
            f"$t^*_{{off}}(0)$ = {design.t_off_ideal:.4f} s{used}")


def _draw_design_panel(ax, spec, pic: _DesignPicture, ncol: int) -> None:
    design: Design = spec.design
    _draw_picture(ax, design, pic, frame=True, component=getattr(spec, "component", "none"))
    ax.set_title(design_title(spec.name, design))
    if design.t_off is not None:
        _zoom_on_contact(ax, design, pic)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=ncol, frameon=False,
              handlelength=2.2, columnspacing=1.2)


def plot_design(axes: Sequence, *, ax=None, fig=None) -> Figure:
    """The offline design of each axis, one panel per axis (for more than 2 states, its
    projection on the first two: position and velocity).

    Each panel shows why the policy is safe (paper Sections III-V): the safe
    region ``W``; ``S* = R(t_max)`` inside it, touching ``∂W`` (and the shrunk
    target ``S*_used`` of a sampled implementation, dashed); the switching curve
    ``M_1^±`` of the min-max feedback through the origin; the set ``A_D(t_off)``
    the disturbance can reach while the link is off, touching ``∂S*`` (magnified
    in an inset when it is small); and the worst-case off phase from the origin,
    which ends on ``∂S*_used``. For an axis that never needs feedback again,
    ``A_D(∞)`` (which should lie in ``S*``) replaces the last two.

    Parameters
    ----------
    axes : sequence of AxisSpec
        Axes with ``name``, ``design`` and ``component``
        (labels with units for a translational axis).
    ax : Axes or sequence of Axes, optional
        Where to draw, one Axes per axis model; default a new figure.
    fig : Figure, optional
        A figure to draw the panels into (ignored with ``ax``).

    Returns
    -------
    matplotlib.figure.Figure
        Write it with :func:`save_figure`.

    Raises
    ------
    ValueError
        If ``axes`` is empty.
    """
    axes = list(axes)
    if not axes:
        raise ValueError("plot_design needs at least one axis")
    with _style():
        pictures = [_DesignPicture.of(spec.design) for spec in axes]
        widths = [_panel_width(pic.sets.window) for pic in pictures]
        fig, panels = _panels(len(axes), ax, fig, widths=widths)
        for a, spec, pic, w in zip(panels, axes, pictures, widths):
            _draw_design_panel(a, spec, pic, ncol=2 if w >= 0.95 else 1)
    return fig


# ----------------------------------------------------------------------------
# Run figures
# ----------------------------------------------------------------------------
ON_COLOR = "#c0392b"
"""Feedback on (the link of an axis is on)."""
OFF_COLOR = "#2e8b57"
"""Feedback off."""


def _axis_names(available: Sequence[str], axes) -> list[str]:
    """The axis names to draw: ``axes`` (a name or names, checked) or all ``available``."""
    if axes is None:
        return list(available)
    names = [axes] if isinstance(axes, str) else list(axes)
    unknown = [a for a in names if a not in available]
    if unknown or not names:
        raise ValueError(f"unknown axis {', '.join(map(repr, unknown))}; the axes are {', '.join(available)}"
                         if unknown else "no axis to draw")
    return names


def plot_trajectory(result, drone: int = 0, *, axes=None, ax=None, fig=None) -> Figure:
    """The paper's Fig. 2 for one drone: each axis's state path in its phase plane
    (position and velocity for a translational axis; the first two states of an axis
    with more), over ``W`` and ``S*``, on-phases and off-phases in two colours.

    Parameters
    ----------
    result : RunResult
        A run; its recorded drones (``result.trajectories``) can be drawn.
    drone : int, optional
        Drone index, 0-based.
    axes : str or sequence of str, optional
        Axis models to draw (default all), one panel each.
    ax : Axes or sequence of Axes, optional
        Where to draw, one Axes per panel; default a new figure.
    fig : Figure, optional
        A figure to draw the panels into (ignored with ``ax``).

    Returns
    -------
    matplotlib.figure.Figure
    """
    if not 0 <= drone < result.scenario.fleet.drones:
        raise ValueError(f"drone must be in 0..{result.scenario.fleet.drones - 1}: {drone!r}")
    names = _axis_names(result.axis_names, axes)
    t = result.trajectory_time
    with _style():
        specs = [result.scenario.axes[name] for name in names]
        sets = [SafeSets.of(spec.design) for spec in specs]
        fig, panels = _panels(len(names), ax, fig, widths=[_panel_width(ss.window) for ss in sets])
        for a, name, spec, ss in zip(panels, names, specs, sets):
            draw_safe_sets(a, spec.design, ss, component=spec.component)
            slot = result.axis_names.index(name)
            row = int(np.flatnonzero((result.drone_of == drone) & (result.slot_of == slot))[0])
            title = f"drone {drone}, axis {name}"
            if spec.model.n > 2:
                title += f" ({_STATE_NAMES[0]}, {_STATE_NAMES[1]})" if spec.component in TRANSLATIONAL \
                    else " (first two states)"
            x = result.trajectories.get(row)
            if x is None:
                a.set_title(f"{title}\nstate not recorded")
                continue
            x = x[:, :2]
            on = _phase_mask(result, drone, name, t)
            for mask, color, label in ((on, ON_COLOR, "feedback on"), (~on, OFF_COLOR, "feedback off")):
                xs = np.where(mask[:, None], x, np.nan)
                a.plot(xs[:, 0], xs[:, 1], color=color, lw=1.1, label=label, zorder=5)
            a.plot(*x[0], "o", color="black", ms=4, label="start", zorder=6)
            reach = np.minimum(np.max(np.abs(np.where(np.isfinite(x), x, 0.0)), axis=0), 1e300)  # a diverged axis
            half = np.maximum(ss.window.half, reach * 1.08)
            a.set_xlim(-half[0], half[0])
            a.set_ylim(-half[1], half[1])
            a.set_title(title)
            a.legend(loc="upper center", bbox_to_anchor=(0.5, -0.2), ncol=2, frameon=False)
    return fig


def _phase_mask(result, drone: int, axis: str, t: np.ndarray) -> np.ndarray:
    """Whether the link of ``(drone, axis)`` was on at each time of ``t``."""
    on = np.zeros(t.shape, dtype=bool)
    iv = result.intervals
    mine = iv[(iv.drone == drone) & (iv.axis == axis) & (iv.phase == "on")]
    for start, end in zip(mine.start.to_numpy(), mine.end.to_numpy()):
        on |= (t >= start) & (t <= end)
    return on


# ----------------------------------------------------------------------------
# State and input against time
# ----------------------------------------------------------------------------
def _design_of(entry):
    """``(design, component)`` of an entry of ``designs``: an AxisSpec or a Design."""
    if hasattr(entry, "design"):
        return entry.design, getattr(entry, "component", "none")
    return entry, "none"


def _phases(t: np.ndarray, on: np.ndarray) -> list[tuple[bool, float, float]]:
    """Runs of equal phase as ``(on, start, end)`` (s); a run ends where the next begins."""
    if t.size == 0:
        return []
    cut = np.flatnonzero(on[1:] != on[:-1]) + 1
    starts = np.concatenate([[0], cut])
    ends = np.concatenate([cut, [t.size - 1]])
    return [(bool(on[a]), float(t[a]), float(t[b])) for a, b in zip(starts, ends)]


def _bracket(ax, t0: float, t1: float, t_end: float, y: float, tick: float, label: str | None, **kw) -> None:
    """A horizontal bracket from ``t0`` to ``t1`` (s) at height ``y`` (strip units), its
    end ticks pointing by ``tick``, with ``label`` beyond them; cut open at ``t_end``."""
    xs, ys = [t0, t0, min(t1, t_end)], [y + tick, y, y]
    if t1 <= t_end:
        xs.append(t1)
        ys.append(y + tick)
    ax.plot(xs, ys, lw=0.9, solid_joinstyle="miter", **kw)
    if label and 0.5 * (t0 + t1) < t_end:
        ax.text(0.5 * (t0 + min(t1, t_end)), y - 0.35 * tick, label, ha="center",
                va="bottom" if tick < 0 else "top", fontsize="small", clip_on=False, **kw)


def _draw_phase_strip(ax, phases, design: Design, marks: bool, labels: bool) -> None:
    """The link's on-phases as bars; each off-phase bracketed by ``t_off`` (used) and each
    on-phase that follows an off-phase by ``t_max`` (used), the longest it can last."""
    bars = [(a, b - a) for on, a, b in phases if on and b > a]
    ax.broken_barh(bars, (0.38, 0.24), facecolors=ON_COLOR, alpha=0.85)
    ax.set_ylim(0.0, 1.0)
    ax.set_yticks([])
    ax.set_ylabel("link", rotation=0, ha="right", va="center")
    for side in ("top", "right", "left"):
        ax.spines[side].set_visible(False)
    if not marks or design.t_off is None:
        return
    previous, t_end = None, phases[-1][2]
    for on, a, b in phases:
        if on and previous is False:
            _bracket(ax, a, a + design.t_max_used, t_end, 0.8, -0.08, r"$t_{max}$" if labels else None,
                     color="#7a1f16")
        elif not on:
            _bracket(ax, a, a + design.t_off, t_end, 0.2, 0.08, r"$t_{off}$" if labels else None, color="#1d5c3a")
        previous = on


def _shade_on(ax, phases) -> None:
    """Shade the on-phases over the panel's full height, as one collection (one artist
    for hundreds of phases: quick to draw)."""
    spans = [(a, b - a) for on, a, b in phases if on and b > a]
    if spans:
        ax.broken_barh(spans, (0, 1), transform=ax.get_xaxis_transform(), facecolors=ON_COLOR, alpha=0.12,
                       lw=0, zorder=0)


def plot_timeseries(timeseries, designs, *, drones=None, axes=None, t_range=None, marks: bool | None = None,
                    bounds: bool = True, ax=None, fig=None) -> Figure:
    """State components and input against time, with the on/off feedback phases.

    One column per (drone, axis); from the top: the feedback link (on-phases as
    bars, each off-phase bracketed by the ``t_off`` used and each on-phase after
    an off-phase by the ``t_max`` used, the longest it may take), one panel per
    state component with the on-phases shaded, and the input ``u`` with the
    disturbance ``d``. This is the paper's picture of the state over time.

    Parameters
    ----------
    timeseries : pandas.DataFrame
        Columns ``t`` (s), ``drone`` (int), ``axis`` (str), ``x0``, ``x1``, ... (state
        components in the axis's units; NaN beyond an axis's own ``n``), ``u``,
        ``d`` (input units, e.g. m/s^2; ``d`` optional) and ``phase`` (``"on"`` /
        ``"off"``, the phase from that row's time on).
    designs : Scenario or mapping of str to AxisSpec or Design
        The axis models by name (an AxisSpec's ``component`` gives the labels
        their units; a bare Design gets neutral labels).
    drones : int or sequence of int, optional
        Drones to draw; default the first drone of the table.
    axes : str or sequence of str, optional
        Axis models to draw; default every axis of ``designs`` in the table.
    t_range : (float, float), optional
        Time window, s; default the whole table.
    marks : bool, optional
        Draw the ``t_max`` / ``t_off`` brackets; default when at most 24 phases
        are in view (their labels when at most 8).
    bounds : bool, optional
        Draw the bounds of ``W`` (dashed) and ``S*_used`` (dotted) on each state
        component, ``±h(e_i)``, where they fall inside the data's range.
    ax : 2-D array of Axes, optional
        Where to draw, shape ``(2 + max n, columns)``: link strip, states, input.
    fig : Figure, optional
        A figure to draw the panels into (ignored with ``ax``).

    Returns
    -------
    matplotlib.figure.Figure
    """
    import re

    designs = getattr(designs, "axes", designs)
    missing = {"t", "drone", "axis", "u", "phase"} - set(timeseries.columns)
    if missing:
        raise ValueError(f"timeseries lacks column(s) {', '.join(sorted(missing))}")
    if len(timeseries) == 0:
        raise ValueError("timeseries has no rows")
    states = sorted((c for c in timeseries.columns if re.fullmatch(r"x\d+", str(c))), key=lambda c: int(c[1:]))
    if drones is None:
        drones = [int(timeseries["drone"].iloc[0])]
    elif np.ndim(drones) == 0:
        drones = [int(drones)]
    present = list(dict.fromkeys(timeseries["axis"].astype(str)))
    names = _axis_names([a for a in designs if a in present], axes if axes is not None else None)
    columns = [(int(d), a) for d in drones for a in names]
    parts, infos = [], []
    for d, a in columns:
        part = timeseries[(timeseries["drone"] == d) & (timeseries["axis"] == a)].sort_values("t", kind="stable")
        if t_range is not None:
            part = part[(part["t"] >= t_range[0]) & (part["t"] <= t_range[1])]
        if len(part) == 0:
            raise ValueError(f"timeseries has no rows for drone {d}, axis {a!r}"
                             + ("" if t_range is None else f" in {t_range}"))
        design, component = _design_of(designs[a])
        parts.append(part)
        infos.append((design, component, min(design.model.n, len(states))))
    n_max = max(n for _, _, n in infos)
    rows = n_max + 2
    with _style():
        fig, grid = _panels(len(columns), ax, fig, rows=rows, width=4.4, height=1.0 + 1.45 * (n_max + 1),
                            sharex="col", height_ratios=[0.55] + [1.0] * (n_max + 1))
        bounds_seen = False
        for c, ((d, a), part, (design, component, n)) in enumerate(zip(columns, parts, infos)):
            t = part["t"].to_numpy(dtype=float)
            phases = _phases(t, (part["phase"].astype(str) == "on").to_numpy())
            bracketed = len(phases) <= 24 if marks is None else bool(marks)
            strip = grid[0][c]
            _draw_phase_strip(strip, phases, design, marks=bracketed, labels=bracketed and len(phases) <= 8)
            if design.t_off is None:
                used = r"feedback never needed again once in $S^*$"
            else:
                used = rf"$t_{{max}}$ = {design.t_max_used:.4f} s, $t_{{off}}$ = {design.t_off:.4f} s (used)"
            strip.set_title(f"drone {d}, axis {a}\n{used}")
            w_bound = s_bound = None
            if bounds:
                eye = np.eye(design.model.n)
                w_bound = np.asarray(design.model.region.support(eye), dtype=float)
                s_bound = np.asarray(design.support_S_star(eye), dtype=float)
            for k in range(n_max):
                panel = grid[1 + k][c]
                if k >= n:
                    panel.set_visible(False)
                    continue
                x = part[states[k]].to_numpy(dtype=float)
                _shade_on(panel, phases)
                panel.plot(t, x, color=COLORS["traj"], lw=1.1, zorder=3)
                if bounds:
                    bounds_seen |= _draw_bounds(panel, x, w_bound[k], s_bound[k])
                panel.set_ylabel(state_label(component, design.model.n, k))
                _grid(panel)
            panel = grid[-1][c]
            _shade_on(panel, phases)
            umax = design.model.umax
            panel.plot(t, part["u"].to_numpy(dtype=float), drawstyle="steps-post", color="black", lw=1.0, zorder=4)
            if "d" in part:
                panel.plot(t, part["d"].to_numpy(dtype=float), drawstyle="steps-post", color=OFF_COLOR, lw=0.9,
                           zorder=3)
            for sign in (1, -1):
                panel.axhline(sign * umax, color="#808080", lw=0.7, ls=(0, (4, 2)), zorder=1)
            panel.set_ylim(-1.15 * umax, 1.15 * umax)
            panel.set_ylabel(state_label(component, design.model.n, "input"))
            panel.set_xlabel("time (s)")
            panel.set_xlim(t[0], t[-1])
            _grid(panel)
        handles = _timeseries_legend(bounds_seen)
        if ax is None:
            fig.legend(handles=handles, loc="outside lower center", ncol=min(len(handles), 5), frameon=False,
                       fontsize="small")
        else:
            grid[-1][0].legend(handles=handles, loc="upper right", frameon=False, fontsize="small")
    return fig


def _timeseries_legend(bounds: bool) -> list:
    """Legend entries of :func:`plot_timeseries`."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    handles = [Patch(color=ON_COLOR, alpha=0.5, lw=0, label="feedback on")]
    if bounds:
        handles += [Line2D([], [], color=COLORS["W"], lw=0.9, ls=(0, (5, 2.5)), label=r"bound of $W$"),
                    Line2D([], [], color=COLORS["S"], lw=0.9, ls=(0, (1.5, 1.5)), label=r"bound of $S^*_{used}$")]
    return handles + [Line2D([], [], color="black", lw=1.0, label="input $u$"),
                      Line2D([], [], color=OFF_COLOR, lw=0.9, label="disturbance $d$")]


def _draw_bounds(ax, x: np.ndarray, w: float, s: float) -> bool:
    """``±w`` (bound of ``W``) and ``±s`` (of ``S*_used``) on a state panel, the panel's
    range fitted to the data: bounds outside it are not in view. Whether one is."""
    finite = x[np.isfinite(x)]
    lo, hi = (float(finite.min()), float(finite.max())) if finite.size else (-w, w)
    pad = 0.08 * max(hi - lo, 1e-12 * max(abs(lo), abs(hi), 1.0))
    lo, hi = lo - pad, hi + pad
    for sign in (1, -1):
        ax.axhline(sign * w, color=COLORS["W"], lw=0.9, ls=(0, (5, 2.5)), zorder=2)
        ax.axhline(sign * s, color=COLORS["S"], lw=0.9, ls=(0, (1.5, 1.5)), zorder=2)
    ax.set_ylim(lo, hi)
    return any(lo < b < hi for b in (w, -w, s, -s))


# ----------------------------------------------------------------------------
# Fleet and channel figures
# ----------------------------------------------------------------------------
def plot_timeline(result, *, max_drones: int = 40, ax=None, fig=None) -> Figure:
    """Feedback link on/off per drone (the first ``max_drones``) over time (s).

    Parameters
    ----------
    result : RunResult
    max_drones : int, optional
        Rows drawn at most.
    ax : Axes, optional
        Where to draw; default a new figure.
    fig : Figure, optional
        A figure to draw the panel into (ignored with ``ax``).

    Returns
    -------
    matplotlib.figure.Figure
    """
    drones = result.scenario.fleet.drones
    n = min(drones, max_drones)
    by_drone: dict[int, list[tuple[float, float]]] = {}
    for d, a, b in result.link_intervals:
        if d < n and b > a:
            by_drone.setdefault(d, []).append((a, b - a))
    with _style():
        fig, (panel,) = _panels(1, ax, fig, width=9.0, height=max(2.2, 0.9 + 0.22 * n))
        shown = "" if n == drones else f" (first {n} of {drones})"
        panel.set_title(f"feedback link on{shown}")
        if not by_drone:
            note(panel, "no feedback link was on")
            return fig
        for d, bars in by_drone.items():
            panel.broken_barh(bars, (d - 0.35, 0.7), facecolors=COLORS["S"])
        panel.set_ylim(-0.7, n - 0.3)
        panel.set_xlim(0, result.totals["duration"])
        panel.invert_yaxis()
        _integer_ticks(panel)
        panel.set_xlabel("time (s)")
        panel.set_ylabel("drone")
        _grid(panel, "x")
    return fig


def plot_gauge(result, *, ax=None, fig=None) -> Figure:
    """Distribution of ``||x||/alpha`` (the ``W``-gauge) of every axis at every sample tick after
    entering ``S*``; ``1`` is the boundary of ``W``.

    Parameters
    ----------
    result : RunResult
    ax : Axes, optional
        Where to draw; default a new figure.
    fig : Figure, optional
        A figure to draw the panel into (ignored with ``ax``).

    Returns
    -------
    matplotlib.figure.Figure
    """
    counts = result.gauge_hist.astype(float)
    edges = result.gauge_edges
    with _style():
        fig, (panel,) = _panels(1, ax, fig, width=7.0, height=3.6)
        total = counts.sum()
        panel.set_title(r"$W$-gauge after entering $S^*$")
        if total == 0:
            note(panel, "no axis entered S*: no samples to show")
            return fig
        widths = np.diff(edges)
        panel.stairs(counts[:-1] / total, edges, fill=True, color=COLORS["S"], alpha=0.8,
                     label="share of axis samples")  # one artist for all bins: quick to draw
        if counts[-1] > 0:
            panel.bar(edges[-1], counts[-1] / total, width=widths[-1], align="edge", color=ON_COLOR,
                      label=f">= {edges[-1]:g}")
        panel.axvline(1.0, color="black", lw=1.2, ls="--", label=r"$\partial W$")
        panel.set_xlabel(r"$\|x\|/\alpha$  (W-gauge: 1 on the boundary of W)")
        panel.set_ylabel("share of axis samples (one per axis and tick)")
        panel.set_xlim(0, edges[-1] + widths[-1])
        panel.legend(frameon=False)
        _grid(panel)
    return fig


CHANNEL_PANELS = ("utilisation", "delay", "misses")
"""Panels of :func:`plot_channel`."""


def plot_channel(result, *, panels: Sequence[str] = CHANNEL_PANELS, ax=None, fig=None) -> Figure:
    """The shared channel: utilisation per sample tick over time, the queueing-delay
    distribution (ms) and the deadline misses per drone.

    On an unconstrained channel (no bitrate) there is no airtime: one panel (or each
    Axes given) says so.

    Parameters
    ----------
    result : RunResult
    panels : sequence of str, optional
        Which of ``"utilisation"``, ``"delay"``, ``"misses"`` to draw, in order.
    ax : Axes or sequence of Axes, optional
        Where to draw, one Axes per panel; default a new figure.
    fig : Figure, optional
        A figure to draw the panels into (ignored with ``ax``).

    Returns
    -------
    matplotlib.figure.Figure
    """
    panels = list(panels)
    unknown = [p for p in panels if p not in CHANNEL_PANELS]
    if unknown or not panels:
        raise ValueError(f"unknown channel panel(s) {unknown}; choose from {', '.join(CHANNEL_PANELS)}")
    ch = result.channel
    with _style():
        if not ch["constrained"]:
            count = np.asarray(ax, dtype=object).size if ax is not None else 1
            fig, drawn = _panels(count, ax, fig, width=4.0, height=2.4)
            for panel in drawn:
                panel.set_title("shared channel")
                note(panel, "unconstrained channel: no airtime")
            return fig
        widths = [2.0 if p == "utilisation" else 1.0 for p in panels]
        fig, drawn = _panels(len(panels), ax, fig, widths=widths, width=3.6, height=3.4)
        for panel, name in zip(drawn, panels):
            {"utilisation": _channel_utilisation, "delay": _channel_delay, "misses": _channel_misses}[name](
                panel, result)
    return fig


def _channel_utilisation(ax, result) -> None:
    util = np.asarray(result.channel["utilisation"], dtype=float)
    Ts = result.channel["Ts"]
    t = np.arange(util.size) * Ts
    ax.plot(t, 100 * util, color=COLORS["S"], lw=0.5, alpha=0.6, label="per tick")
    window = max(1, int(round(1.0 / Ts)))  # one-second running mean
    if util.size >= window:
        mean = np.convolve(util, np.ones(window) / window, mode="valid")
        ax.plot(t[window - 1:], 100 * mean, color="black", lw=1.2, label="1 s mean")
    ax.axhline(100, color=ON_COLOR, lw=1.0, ls="--", label="capacity")
    ax.set_ylim(0, 105)
    ax.set_xlim(0, result.totals["duration"])
    ax.set_xlabel("time (s)")
    ax.set_ylabel("airtime used (% of the tick)")
    ax.set_title("channel utilisation")
    ax.legend(frameon=False, fontsize="small", loc="lower right")
    _grid(ax)


def _channel_delay(ax, result) -> None:
    hist = np.asarray(result.channel["delay_hist"], dtype=float)
    ax.set_title("sample delay")
    if hist.sum() == 0:
        note(ax, "no sample was sent")
        return
    Ts = result.channel["Ts"]
    edges = np.arange(hist.size + 1) * Ts / 20.0 * 1000.0  # ms
    last = int(np.flatnonzero(hist)[-1]) + 1
    ax.bar(edges[:last], hist[:last] / hist.sum(), width=np.diff(edges)[:last], align="edge",
           color=COLORS["S"], alpha=0.85)
    ax.set_xlabel("queueing delay (ms)")
    ax.set_ylabel("share of samples")
    _grid(ax)


def _channel_misses(ax, result) -> None:
    misses = np.asarray(result.per_drone["deadline_misses"])
    total = int(misses.sum())
    ax.set_title(f"deadline misses: {total}")
    if total == 0:
        note(ax, "no deadline misses")
        return
    ax.bar(np.arange(misses.size), misses, color=ON_COLOR, width=1.0)
    ax.set_ylim(0, 1.1 * float(misses.max()))
    _integer_ticks(ax, "x")
    _integer_ticks(ax, "y")
    ax.set_xlabel("drone")
    ax.set_ylabel("episodes")
    _grid(ax)


# ----------------------------------------------------------------------------
# Study figures
# ----------------------------------------------------------------------------
COMPARE_PANELS = {
    "comm_time_s": "link-on time (s)", "offered_load_bps": "MAVLink load (bit/s)",
    "energy_j": "radio energy (J)", "control_effort": "control effort (units of u × s)",
    "deadline_misses": "deadline misses", "safety_violations": "safety violations",
}
"""Columns :func:`plot_compare` draws by default, with their titles."""
COUNTS = {"deadline_misses": "no deadline misses", "safety_violations": "no safety violations",
          "messages": "no frames", "lost_frames": "no lost frames", "early_wakes": "no early wake-ups"}
"""Count columns (integer ticks) and the note of a panel where every count is 0."""


def plot_compare(table, *, panels: Sequence[str] | None = None, ax=None, fig=None) -> Figure:
    """Bar charts of a policy comparison, one bar per policy (row of ``table``).

    Parameters
    ----------
    table : pandas.DataFrame
        ``fleet-sim compare``'s table: a ``policy`` column and summary columns.
    panels : sequence of str, optional
        Columns to draw, one panel each; default link time, MAVLink load, radio
        energy, control effort, deadline misses and safety violations.
    ax : Axes or sequence of Axes, optional
        Where to draw, one Axes per panel; default a new figure.
    fig : Figure, optional
        A figure to draw the panels into (ignored with ``ax``).

    Returns
    -------
    matplotlib.figure.Figure
    """
    panels = list(COMPARE_PANELS) if panels is None else list(panels)
    names = list(table["policy"])
    with _style():
        fig, drawn = _panels(len(panels), ax, fig, width=2.6, height=3.2)
        for panel, col in zip(drawn, panels):
            panel.set_title(COMPARE_PANELS.get(col, col))
            values = np.asarray(table[col], dtype=float)
            if col in COUNTS and np.nansum(values) == 0:
                note(panel, COUNTS[col])
                continue
            panel.bar(range(len(names)), values, color=COLORS["S"], alpha=0.85)
            panel.set_xticks(range(len(names)), names, rotation=35, ha="right")
            if col in COUNTS:
                _integer_ticks(panel)
            _grid(panel, "y")
    return fig


SWEEP_FIGURES = {"link_duty": "link duty (fraction of time on)", "messages": "MAVLink frames",
                 "deadline_misses": "deadline misses"}
"""Columns :func:`plot_sweep` draws by default, with their titles."""
_KEY_UNITS = {"channel.bitrate": "bit/s", "channel.sample_rate": "Hz", "channel.latency": "s", "duration": "s",
              "dt": "s", "energy.tx_power": "W", "energy.rx_power": "W"}
_INTEGER_KEYS = {"fleet.drones", "policy.lost_frames", "channel.packet_overhead", "channel.max_packet", "seed"}


def plot_sweep(results, keys: Sequence[str], *, figures: Sequence[str] | None = None, spread: str = "std",
               ax=None, fig=None) -> Figure:
    """Figures of a sweep against a grid key, one line per value of the other keys, with
    error bars over the replicates of each grid point.

    The x axis is the first numeric grid key that takes more than one value (else the
    first key, as categories); keys with a single value are named in the caption.

    Parameters
    ----------
    results : pandas.DataFrame
        One row per run (``fleet-sim sweep``'s ``results.csv``): the grid keys under
        their dotted names, ``seed`` and the summary figures. A table of one row per
        grid point (e.g. the grid summary) works too, without error bars.
    keys : sequence of str
        The grid keys.
    figures : sequence of str, optional
        Columns to draw, one panel each; default link duty, frames and deadline misses.
    spread : {"std", "range"}, optional
        Error bars: mean ± sample standard deviation, or mean with the min-max range.
    ax : Axes or sequence of Axes, optional
        Where to draw, one Axes per figure; default a new figure.
    fig : Figure, optional
        A figure to draw the panels into (ignored with ``ax``).

    Returns
    -------
    matplotlib.figure.Figure
    """
    if spread not in ("std", "range"):
        raise ValueError(f"spread must be 'std' or 'range': {spread!r}")
    import pandas as pd

    figures = [f for f in (SWEEP_FIGURES if figures is None else figures) if f in results.columns]
    keys = [k for k in keys if k in results.columns]
    varying = [k for k in keys if results[k].nunique(dropna=False) > 1]
    fixed = [k for k in keys if k not in varying]
    numeric = [k for k in varying if pd.api.types.is_numeric_dtype(results[k])]
    x = (numeric or varying or [None])[0]
    others = [k for k in varying if k != x]
    data = results.assign(_all="all runs") if x is None else results
    xkey = "_all" if x is None else x
    stats = data.groupby(others + [xkey], sort=False, dropna=False)[figures].agg(["mean", "std", "min", "max",
                                                                               "count"])
    categorical = x is None or not pd.api.types.is_numeric_dtype(results[x])
    categories = list(dict.fromkeys(data[xkey]))
    replicates = int(stats[(figures[0], "count")].max()) if figures else 1
    empty = {c for c in figures if c in COUNTS and np.nansum(np.asarray(results[c], float)) == 0}
    with _style():
        fig, drawn = _panels(len(figures), ax, fig, width=4.2, height=3.4)
        groups = stats.groupby(level=list(range(len(others))), sort=False) if others else [((), stats)]
        for i, (name, part) in enumerate(groups):
            name = name if isinstance(name, tuple) else (name,)
            label = ", ".join(f"{k}={v}" for k, v in zip(others, name)) or None
            xs = part.index.get_level_values(xkey)
            order = np.argsort([categories.index(v) for v in xs]) if categorical else np.argsort(np.asarray(xs))
            pos = np.array([categories.index(v) for v in xs] if categorical else xs, dtype=float)[order]
            for panel, col in zip(drawn, figures):
                if col in empty:
                    continue
                mean = part[(col, "mean")].to_numpy(float)[order]
                if spread == "std":
                    err = np.nan_to_num(part[(col, "std")].to_numpy(float)[order])
                    yerr = np.vstack([err, err])
                else:
                    yerr = np.vstack([mean - part[(col, "min")].to_numpy(float)[order],
                                      part[(col, "max")].to_numpy(float)[order] - mean])
                panel.errorbar(pos, mean, yerr=yerr if replicates > 1 else None, fmt="o-", color=f"C{i}",
                               capsize=3, lw=1.3, ms=4.5, label=label)
        caption = ("one run per point" if replicates <= 1 else
                   f"mean ± std over {replicates} runs" if spread == "std" else
                   f"mean and min–max over {replicates} runs")
        if fixed:
            caption += "; " + ", ".join(f"{k} = {results[k].iloc[0]}" for k in fixed)
        for panel, col in zip(drawn, figures):
            panel.set_title(SWEEP_FIGURES.get(col, col))
            if col in empty:
                note(panel, COUNTS[col])
                continue
            if categorical:
                panel.set_xticks(range(len(categories)), [str(c) for c in categories], rotation=30, ha="right")
            else:
                _grid_key_axis(panel, x, np.asarray(categories, dtype=float))
            if col in COUNTS:
                _count_axis(panel, np.asarray(results[col], dtype=float))
            _grid(panel)
        with_lines = [panel for panel, col in zip(drawn, figures) if col not in empty]
        if others and with_lines:
            with_lines[0].legend(frameon=False, fontsize="small")
        if ax is None:
            fig.suptitle(caption, fontsize="small", color="#444444")
    return fig


def _count_axis(ax, counts: np.ndarray) -> None:
    """y axis of a count: integer ticks in plain numbers, or a symmetric-log scale
    (0, 1, 10, 100, ...) when the non-zero counts span more than a factor of 50."""
    from matplotlib.ticker import FuncFormatter

    positive = counts[np.isfinite(counts) & (counts > 0)]
    if positive.size and positive.max() > 50 * positive.min():
        ax.set_yscale("symlog", linthresh=1.0)
        ax.set_ylim(bottom=0)
        ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:.0f}"))
        return
    _integer_ticks(ax)
    ax.ticklabel_format(axis="y", style="plain", useOffset=False)


def _grid_key_axis(ax, key: str, values: np.ndarray) -> None:
    """x axis of a numeric grid key: ticks at its values (up to 8), engineering notation
    with the unit of a known key, plain numbers otherwise."""
    from matplotlib.ticker import EngFormatter, ScalarFormatter

    unit = _KEY_UNITS.get(key)
    ax.set_xlabel(key)
    if values.size <= 8:
        ax.set_xticks(np.unique(values))
    elif key in _INTEGER_KEYS:
        _integer_ticks(ax, "x")
    if unit:
        ax.xaxis.set_major_formatter(EngFormatter(unit=unit, sep=" "))
    else:
        plain = ScalarFormatter(useOffset=False)
        plain.set_scientific(False)
        ax.xaxis.set_major_formatter(plain)


def plot_sizing(table, *, ax=None, fig=None) -> Figure:
    """The answer of ``fleet-sim size``, one colour per policy (solid, dots), with that
    policy's necessary bound dashed (down triangles), its worst-case bound dotted (up
    triangles) and the range of the per-seed answers shaded.

    ``table`` is the sizing table of ``fleet-sim size``: with ``--drones`` the minimum
    bitrate (bit/s) against fleet size (columns ``drones``, ``policy``, ``min_bitrate``,
    ``necessary_bps``, ``worst_case_bps``), with ``--bitrate`` the largest fleet (drones)
    against bitrate (``bitrate``, ``policy``, ``max_drones``, ``necessary_drones``,
    ``worst_case_drones``); ``seed_band_lo``, ``seed_band_hi`` (optional) give the band.
    A policy without an answer keeps its bounds. Log-log axes when either axis spans a
    factor of 4 or more, linear otherwise. ``ax`` / ``fig``: where to draw (default a
    new figure). Returns the :class:`~matplotlib.figure.Figure`.
    """
    from matplotlib.ticker import EngFormatter, FuncFormatter, NullFormatter

    inverse = "max_drones" in table
    x_col, y_cols = (("bitrate", ("max_drones", "necessary_drones", "worst_case_drones")) if inverse else
                     ("drones", ("min_bitrate", "necessary_bps", "worst_case_bps")))
    eng = EngFormatter(unit="bit/s")
    _mantissa = lambda v: round(v / 10 ** np.floor(np.log10(v))) if v > 0 else 0  # noqa: E731

    values = np.concatenate([np.asarray(table[c], float) for c in y_cols])
    values = values[np.isfinite(values) & (values > 0)]
    xs = np.unique(np.asarray(table[x_col], float))
    span = lambda v: v.max() / v.min() if v.size and v.min() > 0 else 1.0  # noqa: E731
    log = span(xs) >= 4 or span(values) >= 4
    bits = xs if inverse else values
    with _style():
        fig, (panel,) = _panels(1, ax, fig, width=6.4, height=4.2)
        panel.set_title("largest fleet with no deadline miss and no safety violation" if inverse else
                        "smallest bitrate with no deadline miss and no safety violation")
        if values.size == 0:
            note(panel, "no answer found and no bound: nothing to show")
            return fig
        what = "largest fleet" if inverse else "minimum bitrate"
        for i, (policy, part) in enumerate(table.groupby("policy", sort=False)):
            part = part.sort_values(x_col)
            colour = f"C{i}"
            x = np.asarray(part[x_col], float)
            answer = np.asarray(part[y_cols[0]], float)
            if inverse:
                answer = np.where(np.asarray(part["found"], bool), answer, np.nan)
            panel.plot(x, answer, "o-", color=colour, lw=1.6, label=f"{policy}: {what}")
            panel.plot(x, part[y_cols[1]], "v--", color=colour, lw=1.0, ms=5, mfc="none",
                       label=f"{policy}: necessary (average)")
            panel.plot(x, part[y_cols[2]], "^:", color=colour, lw=1.2, ms=5, mfc="none",
                       label=f"{policy}: worst case (design)")
            if {"seed_band_lo", "seed_band_hi"} <= set(part.columns):
                lo, hi = np.asarray(part["seed_band_lo"], float), np.asarray(part["seed_band_hi"], float)
                if np.isfinite(lo).any():
                    if x.size > 1:
                        panel.fill_between(x, lo, hi, color=colour, alpha=0.18, lw=0, label=f"{policy}: per-seed range")
                    else:
                        panel.errorbar(x, (lo + hi) / 2, yerr=(hi - lo) / 2, fmt="none", color=colour, alpha=0.5,
                                       capsize=6, lw=6, label=f"{policy}: per-seed range")
        if log:
            panel.set_xscale("log")
            panel.set_yscale("log")
        else:
            panel.set_ylim(bottom=0)
        if inverse:  # bitrates at the points run, whole drones
            panel.set_xticks(xs, [eng(b) for b in xs])
            panel.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
            panel.yaxis.set_minor_formatter(FuncFormatter(
                lambda v, _: f"{v:g}" if log and span(values) < 100 and _mantissa(v) in (2, 5) else ""))
        else:
            panel.set_xticks(xs, [f"{d:g}" for d in xs])
            panel.yaxis.set_major_formatter(eng)
            panel.yaxis.set_minor_formatter(FuncFormatter(
                lambda v, _: eng(v) if log and span(bits) < 100 and _mantissa(v) in (2, 5) else ""))
        panel.xaxis.set_minor_formatter(NullFormatter())
        if xs.size == 1:
            panel.set_xlim(xs[0] / 1.5, xs[0] * 1.5)
        panel.set_xlabel("air bitrate" if inverse else "fleet size (drones)")
        panel.set_ylabel("fleet size (drones)" if inverse else "air bitrate")
        panel.grid(True, which="both", color="#b0b0b0", lw=0.5, alpha=0.5)
        panel.legend(frameon=False, fontsize="small")
    return fig
