"""Report figures (PNG) of the offline design and, later, of simulation runs.

Matplotlib is used here and nowhere else; the simulation core never imports this
module. Figures are built on :class:`matplotlib.figure.Figure` with an explicit
Agg canvas, so no pyplot state, no GUI backend and no ``matplotlib.use`` call is
involved: any process (a test run, a Dask worker) can draw safely.

The module has two layers:

* **geometry** (plain arrays, no matplotlib): boundaries of ``W``, ``R(t)`` and
  ``A_D(t)``, the switching curve ``M_1`` clipped to a window, and the worst-case
  off-phase trajectory;
* **drawing**: :func:`draw_safe_sets` (``W``, ``S*``, ``S*_used``), reused by every
  phase-plane figure, and the figures themselves (:func:`plot_design`).

All states are in the axis's own units (for a translational axis: position in m,
velocity in m/s), shape (..., 2); times in s.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
from scipy.special import exprel

from policies.model import AxisModel, SafeRegion
from policies.sets import Design, boundary_point_AD, boundary_point_R
from policies.time_optimal import MinMaxFeedback

__all__ = [
    "Window",
    "region_boundary",
    "reachable_boundary",
    "attainable_boundary",
    "settling_time",
    "switching_branches",
    "worst_off_trajectory",
    "plot_trajectory",
    "plot_timeline",
    "plot_gauge",
    "plot_compare",
    "plot_sweep",
    "SafeSets",
    "design_title",
    "draw_safe_sets",
    "plot_design",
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
        """Membership of states ``x`` (shape (..., 2)); bool (...)."""
        return np.all(np.abs(x) <= self.half, axis=-1)


def region_boundary(region: SafeRegion, num: int = 721) -> np.ndarray:
    """Closed polygon of ``∂W`` for a 2-state safe region, shape (m, 2).

    A box is drawn as its rectangle (corners exact); any other region radially
    from its gauge, ``x = u / gauge(u)`` for ``num`` unit directions ``u`` (for a
    weighted ball this is the ellipse ``x = scales * (cos, sin)``). Every vertex
    has gauge 1.
    """
    if region.n != 2:
        raise ValueError(f"region_boundary draws 2-state regions, this one has n = {region.n}")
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
    circle, so every point has min-max time ``t`` (s) to the origin.
    """
    return _trace(lambda eta: boundary_point_R(model, eta, t), num)


def attainable_boundary(model: AxisModel, t: float, num: int = 720) -> np.ndarray:
    """Closed boundary of ``A_D(t)`` (disturbance alone, ``u = 0``), shape (m, 2).

    ``t`` in s, finite (for ``A_D(inf)`` of a Hurwitz axis use :func:`settling_time`).
    """
    return _trace(lambda eta: boundary_point_AD(model, eta, t), num)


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
def _new_figure(widths: Sequence[float], width: float = 4.6, height: float = 5.8):
    """A Figure with its own Agg canvas (never pyplot) and axes side by side.

    ``widths`` are the panels' relative widths (1 = ``width`` inches).
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width * sum(widths), height), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, len(widths), squeeze=False, width_ratios=list(widths))[0]
    return fig, list(axes)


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
                   frame: bool = True) -> SafeSets:
    """Draw ``∂W``, ``∂S*`` and (if visibly different) ``∂S*_used`` on ``ax``.

    The common background of every phase-plane figure. With ``frame`` (default)
    it also sets the limits to a window around ``W``, equal aspect (unless ``W``
    is more than 4 times longer along one state than the other), tick locators,
    state labels, a light grid and legend labels; without, it only draws the
    lines (for a zoomed inset).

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
        ax.set_xlabel(r"$x_1$")
        ax.set_ylabel(r"$x_2$")
        ax.grid(True, color="#b0b0b0", lw=0.5, alpha=0.5)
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
        model = design.model
        sets = SafeSets.of(design)
        plus, minus = switching_branches(MinMaxFeedback(model), sets.window)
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
        return cls(sets, plus, minus, A_D, A_contact, traj, contact)


def _draw_picture(ax, design: Design, pic: _DesignPicture, *, frame: bool) -> None:
    draw_safe_sets(ax, design, pic.sets, frame=frame)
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
    _draw_picture(ax, design, pic, frame=True)
    ax.set_title(design_title(spec.name, design))
    if design.t_off is not None:
        _zoom_on_contact(ax, design, pic)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=ncol, frameon=False,
              handlelength=2.2, columnspacing=1.2)


def plot_design(axes: Sequence, path: str | Path) -> None:
    """Draw the offline design of each 2-state axis, one panel per axis, to ``path``.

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
        Axes with ``name`` and ``design`` (``model.n == 2``).
    path : str or Path
        Output file; the format follows the suffix (PNG at 150 dpi by default).

    Raises
    ------
    ValueError
        If ``axes`` is empty or holds an axis that does not have 2 states.
    """
    axes = list(axes)
    if not axes:
        raise ValueError("plot_design needs at least one axis")
    bad = [a.name for a in axes if a.design.model.n != 2]
    if bad:
        raise ValueError(f"plot_design draws 2-state axes only; not: {', '.join(bad)}")
    from matplotlib import rc_context

    with rc_context(STYLE):
        pictures = [_DesignPicture.of(spec.design) for spec in axes]
        widths = [_panel_width(pic.sets.window) for pic in pictures]
        fig, panels = _new_figure(widths)
        for ax, spec, pic, w in zip(panels, axes, pictures, widths):
            _draw_design_panel(ax, spec, pic, ncol=2 if w >= 0.95 else 1)
        fig.savefig(Path(path), dpi=DPI, bbox_inches="tight", pad_inches=0.1)


# ----------------------------------------------------------------------------
# Run figures
# ----------------------------------------------------------------------------
def plot_trajectory(result, path: str | Path, drone: int = 0) -> None:
    """The paper's Fig. 2 for one drone: each 2-state axis's path in its phase
    plane, over ``W`` and ``S*``, on-phases and off-phases in two colours."""
    from matplotlib import rc_context

    slots = [s for s, name in enumerate(result.axis_names)]
    rows = [int(np.flatnonzero((result.drone_of == drone) & (result.slot_of == s))[0]) for s in slots]
    t = result.trajectory_time
    with rc_context(STYLE):
        designs = [result.scenario.axes[result.axis_names[s]].design for s in slots]
        sets = [SafeSets.of(d) for d in designs]
        fig, panels = _new_figure([_panel_width(s.window) for s in sets])
        for ax, slot, row, design, ss in zip(panels, slots, rows, designs, sets):
            draw_safe_sets(ax, design, ss)
            x = result.trajectories.get(row)
            if x is None:
                continue
            on = _phase_mask(result, drone, result.axis_names[slot], t)
            for mask, color, label in ((on, "#c0392b", "feedback on"),
                                       (~on, "#2e8b57", "feedback off")):
                xs = np.where(mask[:, None], x, np.nan)
                ax.plot(xs[:, 0], xs[:, 1], color=color, lw=1.1, label=label, zorder=5)
            ax.plot(*x[0], "o", color="black", ms=4, label="start", zorder=6)
            lim = np.max(np.abs(x), axis=0) * 1.08
            half = np.maximum(ss.window.half, lim)
            ax.set_xlim(-half[0], half[0])
            ax.set_ylim(-half[1], half[1])
            ax.set_title(f"drone {drone}, axis {result.axis_names[slot]}")
            ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.2), ncol=2, frameon=False)
        fig.savefig(Path(path), dpi=DPI, bbox_inches="tight", pad_inches=0.1)


def _phase_mask(result, drone: int, axis: str, t: np.ndarray) -> np.ndarray:
    """Whether the link of ``(drone, axis)`` was on at each time of ``t``."""
    on = np.zeros(t.shape, dtype=bool)
    iv = result.intervals
    mine = iv[(iv.drone == drone) & (iv.axis == axis) & (iv.phase == "on")]
    for start, end in zip(mine.start.to_numpy(), mine.end.to_numpy()):
        on |= (t >= start) & (t <= end)
    return on


def plot_timeline(result, path: str | Path, max_drones: int = 40) -> None:
    """Feedback link on/off per drone (the first ``max_drones``) over time."""
    from matplotlib import rc_context

    n = min(result.scenario.fleet.drones, max_drones)
    by_drone: dict[int, list[tuple[float, float]]] = {}
    for d, a, b in result.link_intervals:
        if d < n and b > a:
            by_drone.setdefault(d, []).append((a, b - a))
    with rc_context(STYLE):
        fig, (ax,) = _new_figure([1.0], width=9.0, height=max(2.2, 0.9 + 0.22 * n))
        for d, bars in by_drone.items():
            ax.broken_barh(bars, (d - 0.35, 0.7), facecolors=COLORS.get("S", "#1f77b4"))
        ax.set_ylim(-0.7, n - 0.3)
        ax.set_xlim(0, result.totals["duration"])
        ax.invert_yaxis()
        ax.set_xlabel("time (s)")
        ax.set_ylabel("drone")
        shown = "" if n == result.scenario.fleet.drones else f" (first {n} of {result.scenario.fleet.drones})"
        ax.set_title(f"feedback link on{shown}")
        ax.grid(True, axis="x", color="#b0b0b0", lw=0.5, alpha=0.5)
        fig.savefig(Path(path), dpi=DPI, bbox_inches="tight", pad_inches=0.1)


def plot_gauge(result, path: str | Path) -> None:
    """Distribution of ``||x||/alpha`` (the ``W``-gauge) over all axis-steps after
    entering ``S*``; ``1`` is the boundary of ``W``."""
    from matplotlib import rc_context

    counts = result.gauge_hist.astype(float)
    edges = result.gauge_edges
    with rc_context(STYLE):
        fig, (ax,) = _new_figure([1.0], width=7.0, height=3.6)
        total = counts.sum()
        if total > 0:
            widths = np.diff(edges)
            ax.bar(edges[:-1], counts[:-1] / total, width=widths, align="edge",
                   color=COLORS.get("S", "#1f77b4"), alpha=0.8, label="share of axis-steps")
            if counts[-1] > 0:
                ax.bar(edges[-1], counts[-1] / total, width=widths[-1], align="edge", color="#c0392b",
                       label=f">= {edges[-1]:g}")
        ax.axvline(1.0, color="black", lw=1.2, ls="--", label=r"$\partial W$")
        ax.set_xlabel(r"$\|x\|/\alpha$  (W-gauge: 1 on the boundary of W)")
        ax.set_ylabel("share of samples")
        ax.set_xlim(0, edges[-1] + np.diff(edges)[-1])
        ax.legend(frameon=False)
        ax.grid(True, color="#b0b0b0", lw=0.5, alpha=0.5)
        fig.savefig(Path(path), dpi=DPI, bbox_inches="tight", pad_inches=0.1)


def plot_channel(result, path: str | Path) -> bool:
    """The shared channel: utilisation per sample tick over time (with the share of
    ticks in a deadline miss), the queueing-delay distribution and the deadline
    misses per drone. Returns False (and draws nothing) on an unconstrained channel."""
    from matplotlib import rc_context

    ch = result.channel
    if not ch["constrained"]:
        return False
    util = np.asarray(ch["utilisation"], dtype=float)
    Ts = ch["Ts"]
    t = np.arange(util.size) * Ts
    misses = result.per_drone["deadline_misses"]
    with rc_context(STYLE):
        fig, axes = _new_figure([2.0, 1.0, 1.0], width=3.6, height=3.4)
        ax = axes[0]
        ax.plot(t, 100 * util, color=COLORS["S"], lw=0.5, alpha=0.6, label="per tick")
        window = max(1, int(round(1.0 / Ts)))  # one-second running mean
        if util.size >= window:
            mean = np.convolve(util, np.ones(window) / window, mode="valid")
            ax.plot(t[window - 1:], 100 * mean, color="black", lw=1.2, label="1 s mean")
        ax.axhline(100, color="#c0392b", lw=1.0, ls="--", label="capacity")
        ax.set_ylim(0, 105)
        ax.set_xlim(0, result.totals["duration"])
        ax.set_xlabel("time (s)")
        ax.set_ylabel("airtime used (% of the tick)")
        ax.set_title("channel utilisation")
        ax.legend(frameon=False, fontsize="small", loc="lower right")
        ax = axes[1]
        hist = np.asarray(ch["delay_hist"], dtype=float)
        if hist.sum() > 0:
            edges = np.arange(hist.size + 1) * Ts / 20.0 * 1000.0  # ms
            last = int(np.flatnonzero(hist)[-1]) + 1
            ax.bar(edges[:last], hist[:last] / hist.sum(), width=np.diff(edges)[:last], align="edge",
                   color=COLORS["S"], alpha=0.85)
        ax.set_xlabel("queueing delay (ms)")
        ax.set_ylabel("share of samples")
        ax.set_title("sample delay")
        ax = axes[2]
        ax.bar(np.arange(misses.size), misses, color="#c0392b", width=1.0)
        ax.set_ylim(0, max(1.0, 1.1 * float(misses.max(initial=0))))
        ax.set_xlabel("drone")
        ax.set_ylabel("episodes")
        ax.set_title(f"deadline misses: {int(misses.sum())}")
        for a in axes:
            a.grid(True, color="#b0b0b0", lw=0.5, alpha=0.5)
        fig.savefig(Path(path), dpi=DPI, bbox_inches="tight", pad_inches=0.1)
    return True


def plot_compare(table, path: str | Path) -> None:
    """Bar charts of a policy comparison (one bar per policy): link time, air load,
    radio energy, control effort, deadline misses, safety violations."""
    from matplotlib import rc_context

    panels = [("comm_time_s", "link-on time (s)"), ("offered_load_bps", "MAVLink load (bit/s)"),
              ("energy_j", "radio energy (J)"), ("control_effort", "control effort"),
              ("deadline_misses", "deadline misses"), ("safety_violations", "safety violations")]
    with rc_context(STYLE):
        fig, axes = _new_figure([1.0] * len(panels), width=2.6, height=3.2)
        names = list(table["policy"])
        for ax, (col, label) in zip(axes, panels):
            ax.bar(range(len(names)), table[col], color=COLORS["S"], alpha=0.85)
            ax.set_xticks(range(len(names)), names, rotation=35, ha="right")
            ax.set_title(label)
            ax.grid(True, axis="y", color="#b0b0b0", lw=0.5, alpha=0.5)
        fig.savefig(Path(path), dpi=DPI, bbox_inches="tight", pad_inches=0.1)


def plot_sweep(summary, keys: Sequence[str], path: str | Path) -> bool:
    """Link duty and frames against the first numeric grid key, one line per value of the
    other keys. Returns False (and draws nothing) when no grid key is numeric."""
    from matplotlib import rc_context

    import pandas as pd

    numeric = [k for k in keys if pd.api.types.is_numeric_dtype(summary[k])]
    numeric = [k for k in numeric if summary[k].nunique() > 1] or numeric
    if not numeric:
        return False
    x = numeric[0]
    others = [k for k in keys if k != x]
    groups = summary.groupby(others, sort=False) if others else [((), summary)]
    with rc_context(STYLE):
        fig, axes = _new_figure([1.0, 1.0], width=4.6, height=3.4)
        for name, part in groups:
            label = ", ".join(f"{k}={v}" for k, v in zip(others, name if isinstance(name, tuple) else (name,)))
            part = part.sort_values(x)
            for ax, col in zip(axes, ("link_duty", "messages")):
                ax.plot(part[x], part[col], "o-", label=label or None)
        for ax, title in zip(axes, ("link duty (fraction of time on)", "MAVLink frames")):
            ax.set_xlabel(x)
            ax.set_title(title)
            ax.grid(True, color="#b0b0b0", lw=0.5, alpha=0.5)
        if others:
            axes[0].legend(frameon=False, fontsize="small")
        fig.savefig(Path(path), dpi=DPI, bbox_inches="tight", pad_inches=0.1)
    return True


def plot_sizing(table, path: str | Path) -> None:
    """Minimum bitrate (bit/s) against fleet size, one colour per policy (solid, dots),
    with that policy's necessary bound dashed (down triangles) and its worst-case bound
    dotted (up triangles).

    ``table`` is the sizing table of ``fleet-sim size`` (columns ``drones``, ``policy``,
    ``min_bitrate``, ``necessary_bps``, ``worst_case_bps``; bit/s). A policy without a
    found bitrate keeps its bounds. Log-log axes when the fleet sizes or the bitrates
    span a factor of 4 or more, linear otherwise.
    """
    from matplotlib import rc_context
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.ticker import EngFormatter, FuncFormatter, NullFormatter

    eng = EngFormatter(unit="bit/s")
    _mantissa = lambda v: round(v / 10 ** np.floor(np.log10(v))) if v > 0 else 0  # noqa: E731

    values = np.concatenate([np.asarray(table[c], float) for c in ("min_bitrate", "necessary_bps",
                                                                    "worst_case_bps")])
    values = values[np.isfinite(values) & (values > 0)]
    drones = np.unique(np.asarray(table["drones"], float))
    span = lambda v: v.max() / v.min() if v.size and v.min() > 0 else 1.0  # noqa: E731
    log = span(drones) >= 4 or span(values) >= 4
    with rc_context(STYLE):
        fig = Figure(figsize=(6.4, 4.2), dpi=DPI, layout="constrained")
        FigureCanvasAgg(fig)
        ax = fig.subplots()
        for i, (policy, part) in enumerate(table.groupby("policy", sort=False)):
            part = part.sort_values("drones")
            colour = f"C{i}"
            ax.plot(part["drones"], part["min_bitrate"], "o-", color=colour, lw=1.6,
                    label=f"{policy}: minimum bitrate")
            ax.plot(part["drones"], part["necessary_bps"], "v--", color=colour, lw=1.0, ms=5, mfc="none",
                    label=f"{policy}: necessary (average)")
            ax.plot(part["drones"], part["worst_case_bps"], "^:", color=colour, lw=1.2, ms=5, mfc="none",
                    label=f"{policy}: worst case (design)")
        if log:
            ax.set_xscale("log")
            ax.set_yscale("log")
        else:
            ax.set_ylim(bottom=0)
        ax.set_xticks(drones, [f"{d:g}" for d in drones])
        ax.xaxis.set_minor_formatter(NullFormatter())
        if drones.size == 1:
            ax.set_xlim(drones[0] / 1.5, drones[0] * 1.5)
        ax.yaxis.set_major_formatter(eng)
        ax.yaxis.set_minor_formatter(FuncFormatter(
            lambda v, _: eng(v) if log and span(values) < 100 and _mantissa(v) in (2, 5) else ""))
        ax.set_xlabel("fleet size (drones)")
        ax.set_ylabel("air bitrate")
        ax.set_title("smallest bitrate with no deadline miss and no safety violation")
        ax.grid(True, which="both", color="#b0b0b0", lw=0.5, alpha=0.5)
        ax.legend(frameon=False, fontsize="small")
        fig.savefig(Path(path), dpi=DPI, bbox_inches="tight", pad_inches=0.1)
