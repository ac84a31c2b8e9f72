"""Tests for fleet_sim.plots: every figure is returned, drawn where asked and written,
and what it draws is right.

The geometry helpers are checked against the policy's own definitions: a point of
``∂R(t)`` has min-max time ``t``, a point of ``∂W`` has gauge 1, the worst-case off
phase ends where ``A_D(t_contact)`` touches ``∂S*_used``. The run figures are drawn
from real runs of the engine; the time series from exact runs of an axis under the
intermittent policy with the worst-case disturbance (:func:`axis_timeseries`).
"""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest
from matplotlib.figure import Figure
from scipy.linalg import expm
from scipy.special import exprel

from fleet_sim.plots import (
    ReportFigure,
    SafeSets,
    Window,
    attainable_boundary,
    design_title,
    new_figure,
    plot_channel,
    plot_compare,
    plot_design,
    plot_gauge,
    plot_sweep,
    plot_timeline,
    plot_timeseries,
    plot_trajectory,
    reachable_boundary,
    region_boundary,
    save_figure,
    settling_time,
    state_label,
    switching_branches,
    worst_off_trajectory,
)
from fleet_sim.runner import simulate
from fleet_sim.scenario import load_scenario, parse_scenario
from policies.model import AxisModel, weighted_ball
from policies.sets import boundary_point_AD, design, support_R
from policies.time_optimal import MinMaxFeedback

ROOT = Path(__file__).resolve().parents[1]

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"

PAPER = {"A": [[1.0, 0.0], [0.0, 10.0]], "B": [1.0, 1.0], "umax": 1.0, "dmax": 0.2, "alpha": 0.1}
BOXED = {"A": [[0.0, 1.0], [0.0, -0.3]], "B": [0.0, 1.0], "umax": 3.0, "dmax": 1.0,
         "limits": [0.5, 1.0]}
DRONE = {"A": [[0.0, 1.0], [0.0, -0.3]], "B": [0.0, 1.0], "umax": 3.0, "dmax": 1.0,
         "scales": [0.5, 1.0]}
# Hurwitz, small disturbance, large W: A_D(inf) fits in S*, feedback is never needed again.
STABLE = {"A": [[-1.0, 0.0], [0.0, -2.0]], "B": [1.0, 1.0], "umax": 1.0, "dmax": 0.02,
          "alpha": 1.0}


def scenario(axes: dict, sample_rate: float = 10000.0):
    """A minimal valid scenario holding ``axes`` (a sample per step at 10 kHz by default)."""
    return parse_scenario({
        "name": "plots",
        "duration": 1.0,
        "dt": 1e-4,
        "axes": axes,
        "fleet": {"drones": 1},
        "channel": {"sample_rate": sample_rate},
    })


@pytest.fixture(scope="module")
def specs():
    s = scenario({"paper": PAPER, "boxed": BOXED, "drone": DRONE, "stable": STABLE})
    slow = scenario({"drone": DRONE}, sample_rate=50.0)  # visible sampling margins
    return {**s.axes, "drone_50Hz": slow.axes["drone"]}


def assert_png(path, min_bytes: int = 10_000):
    data = path.read_bytes()
    assert data[:8] == PNG_SIGNATURE
    assert len(data) > min_bytes


# ----------------------------------------------------------------------------
# Figures
# ----------------------------------------------------------------------------
def test_paper_design_figure(specs, tmp_path):
    spec = specs["paper"]
    assert spec.design.t_max == pytest.approx(0.1114, abs=1e-4)  # paper, Section VI
    fig = plot_design([spec])
    assert isinstance(fig, Figure)
    path = tmp_path / "paper.png"
    assert save_figure(fig, path) == path
    assert_png(path)


def test_box_region_figure(specs, tmp_path):
    assert specs["boxed"].model.region.kind == "box"
    path = tmp_path / "box.png"
    save_figure(plot_design([specs["boxed"]]), str(path))  # str paths work too
    assert_png(path)


def test_feedback_never_needed_figure(specs, tmp_path):
    spec = specs["stable"]
    assert spec.model.hurwitz and spec.design.t_off is None
    path = tmp_path / "stable.png"
    save_figure(plot_design([spec]), path)
    assert_png(path)
    assert "never needed" in design_title(spec.name, spec.design)


def test_design_draws_into_given_axes_with_units(specs):
    fig = new_figure(9.0, 5.0)
    left, right = fig.subplots(1, 2)
    assert plot_design([specs["paper"], specs["drone"]], ax=[left, right]) is fig
    assert (left.get_xlabel(), left.get_ylabel()) == ("$x_1$", "$x_2$")  # component "none"
    drone = scenario({"d": {**DRONE, "component": "east"}}).axes["d"]
    ax = new_figure().subplots()
    plot_design([drone], ax=ax)
    assert (ax.get_xlabel(), ax.get_ylabel()) == ("position $x_1$ (m)", "velocity $x_2$ (m/s)")
    with pytest.raises(ValueError, match="2 panel"):
        plot_design([specs["paper"], specs["drone"]], ax=ax)


def test_panels_side_by_side(specs, tmp_path):
    one, three = tmp_path / "one.png", tmp_path / "three.png"
    save_figure(plot_design([specs["paper"]]), one)
    save_figure(plot_design([specs["paper"], specs["drone_50Hz"], specs["stable"]]), three)
    assert_png(three)
    w1 = int.from_bytes(one.read_bytes()[16:20], "big")  # IHDR width
    w3 = int.from_bytes(three.read_bytes()[16:20], "big")
    assert w3 > 2 * w1


def test_title_has_the_design_times(specs):
    d = specs["paper"].design
    title = design_title("paper", d)
    assert "paper" in title
    assert "0.1114" in title and "0.0749" in title  # t_max, t_off*(0) of the paper
    assert f"{d.t_off:.4f}" in title  # the used off-time of the sampled design


def test_refuses_what_it_cannot_draw():
    with pytest.raises(ValueError, match="at least one axis"):
        plot_design([])


def test_design_of_a_three_state_axis_is_drawn_projected():
    """For n > 2 every curve of the design panel lies in the (x1, x2) plane: W and S* as
    projections, M_1, A_D, the worst-case off phase and its contact point projected."""
    lag = dict(THREE_STATE, component="north")
    sc = parse_scenario({"duration": 1.0, "dt": 1e-3, "axes": {"lag": lag}, "fleet": {"drones": 1},
                         "channel": {"sample_rate": 500.0, "commands": "exact"}})
    spec = sc.axes["lag"]
    fig = plot_design([spec])
    ax = fig.axes[0]
    lines = {ln.get_label(): np.asarray(ln.get_xydata()) for ln in ax.get_lines()}
    assert lines["$M_1^+$"].shape[1] == 2 and lines[r"worst-case off phase, $u = 0$"].shape[1] == 2
    off = worst_off_trajectory(spec.design)[1]
    np.testing.assert_allclose(lines[r"worst-case off phase, $u = 0$"], off[:, :2])
    contact = boundary_point_AD(spec.model, spec.design.eta_contact, spec.design.t_contact)
    star = [ln for ln in ax.get_lines() if ln.get_marker() == "*"][0]
    np.testing.assert_allclose(star.get_xydata()[0], contact[:2])
    assert ax.get_xlabel() == "position $x_1$ (m)" and ax.get_ylabel() == "velocity $x_2$ (m/s)"


def test_no_pyplot_and_core_stays_matplotlib_free(tmp_path):
    code = (
        "import sys\n"
        "import fleet_sim.scenario, policies.sets, policies.time_optimal\n"
        "assert 'matplotlib' not in sys.modules, 'the core imported matplotlib'\n"
        "from fleet_sim.scenario import parse_scenario\n"
        "from fleet_sim.plots import plot_design, save_figure\n"
        f"s = parse_scenario({{'duration': 1.0, 'dt': 1e-4, 'axes': {{'p': {PAPER!r}}}, "
        "'fleet': {'drones': 1}})\n"
        "fig = plot_design(list(s.axes.values()))\n"
        f"save_figure(fig, {str(tmp_path / 'sub.png')!r})\n"
        "assert fig._repr_png_()[:8] == b'\\x89PNG\\r\\n\\x1a\\n'\n"
        "assert 'matplotlib.pyplot' not in sys.modules, 'pyplot was imported'\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert_png(tmp_path / "sub.png")


def test_figures_display_inline_in_ipython():
    """A figure made without pyplot renders as PNG in IPython (not as '<Figure ...>')."""
    fig = new_figure(3.0, 2.0)
    assert isinstance(fig, ReportFigure)
    fig.subplots().plot([0.0, 1.0], [0.0, 1.0])
    png = fig._repr_png_()
    assert png[:8] == PNG_SIGNATURE and int.from_bytes(png[16:20], "big") > 300
    interactive = pytest.importorskip("IPython.core.interactiveshell")
    data, _ = interactive.InteractiveShell.instance().display_formatter.format(fig)
    assert data["image/png"][:8] == PNG_SIGNATURE


# ----------------------------------------------------------------------------
# Geometry drawn
# ----------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["paper", "boxed", "drone", "stable"])
def test_S_star_boundary_has_min_time_t_max(specs, name):
    d = specs[name].design
    pts = reachable_boundary(d.model, d.t_max)
    assert pts.shape[0] > 500 and np.allclose(pts[0], pts[-1])  # dense and closed
    t = MinMaxFeedback(d.model).min_time(pts)
    assert np.max(np.abs(t - d.t_max)) < 1e-6


@pytest.mark.parametrize("name", ["paper", "boxed", "drone", "stable"])
def test_W_boundary_has_gauge_one(specs, name):
    region = specs[name].model.region
    pts = region_boundary(region)
    np.testing.assert_allclose(region.gauge(pts), 1.0, rtol=0, atol=1e-12)
    assert np.allclose(pts[0], pts[-1])


def test_box_boundary_is_its_rectangle(specs):
    pts = region_boundary(specs["boxed"].model.region)
    np.testing.assert_allclose(np.abs(pts), [[0.5, 1.0]] * 5)
    assert len({tuple(np.sign(p)) for p in pts}) == 4


def test_S_star_inside_W_and_touching(specs):
    for name in ("paper", "boxed", "drone", "stable"):
        spec = specs[name]
        g = spec.model.region.gauge(SafeSets.of(spec.design).S_star)
        assert g.max() <= 1 + 1e-7, name
        assert g.max() >= 1 - 1e-3, name  # t_max is the largest t with R(t) in W


@pytest.mark.parametrize("name", ["paper", "drone_50Hz"])
def test_worst_off_phase_ends_at_the_contact_point(specs, name):
    d = specs[name].design
    times, x = worst_off_trajectory(d)
    assert times[0] == 0 and times[-1] == pytest.approx(d.t_contact, rel=1e-12)
    np.testing.assert_allclose(x[0], 0.0)
    contact = boundary_point_AD(d.model, d.eta_contact, d.t_contact)
    np.testing.assert_allclose(x[-1], contact, rtol=1e-9, atol=1e-12)
    fb = MinMaxFeedback(d.model)
    assert fb.min_time(x[-1]) == pytest.approx(d.t_reach, abs=1e-6)  # on ∂R(t_reach)
    assert d.t_reach <= d.t_max_used * (1 + 1e-12)  # inside S*_used
    assert np.all(fb.min_time(x[:-1]) <= d.t_reach * (1 + 1e-9))  # inside before


def test_trajectory_is_exact_for_piecewise_constant_disturbance(specs):
    # Coarse and fine grids give the same end point: the switches are located,
    # and each piece is integrated in closed form.
    d = specs["paper"].design
    _, coarse = worst_off_trajectory(d, num=20)
    _, fine = worst_off_trajectory(d, num=4000)
    np.testing.assert_allclose(coarse[-1], fine[-1], rtol=1e-11, atol=1e-14)


def test_no_trajectory_when_feedback_is_never_needed(specs):
    times, x = worst_off_trajectory(specs["stable"].design)
    assert times.shape == (0,) and x.shape == (0, 2)


@pytest.mark.parametrize("name", ["paper", "drone_50Hz"])
def test_A_D_of_t_off_inside_S_star_used(specs, name):
    d = specs[name].design
    t = MinMaxFeedback(d.model).min_time(attainable_boundary(d.model, d.t_off))
    assert t.max() <= d.t_max_used * (1 + 1e-9)
    # ... and A_D(t_contact) touches ∂R(t_reach), inside it.
    t = MinMaxFeedback(d.model).min_time(attainable_boundary(d.model, d.t_contact))
    assert t.max() == pytest.approx(d.t_reach, abs=1e-5)
    assert d.t_reach <= d.t_max_used


def test_A_D_infinity_inside_S_star_when_never_needed(specs):
    d = specs["stable"].design
    t = MinMaxFeedback(d.model).min_time(attainable_boundary(d.model, settling_time(d.model)))
    assert t.max() <= d.t_max


@pytest.mark.parametrize("dmax, needed", [(0.05, False), (0.9, True)])
def test_never_needed_matches_A_D_inf_inside_W(dmax, needed):
    """Section II-C: for Hurwitz A feedback is never needed again iff A_D(inf) ⊆ W."""
    model = AxisModel.build([[-1.0, 0.0], [0.0, -2.0]], [1.0, 1.0], 1.0, dmax, alpha=0.5)
    d = design(model)
    gauge = model.region.gauge(attainable_boundary(model, settling_time(model)))
    assert d.feedback_needed == needed
    assert (gauge.max() <= 1.0) == (not needed)


@pytest.mark.parametrize("name", ["paper", "boxed", "stable"])
def test_switching_curve_branches(specs, name):
    spec = specs[name]
    fb = MinMaxFeedback(spec.model)
    window = SafeSets.of(spec.design).window
    plus, minus = switching_branches(fb, window)
    np.testing.assert_allclose(plus[0], 0.0, atol=1e-15)
    np.testing.assert_allclose(minus[0], 0.0, atol=1e-15)
    np.testing.assert_allclose(plus, -minus, atol=1e-15)  # M1+ = -M1-
    assert np.all(window.contains(minus[:-1]))
    # M1- is the last arc of v = -v_max: the plan from it never switches, and its
    # min-max time grows along the branch.
    plan = fb.plan(minus[1:-1])
    assert np.all(plan.control_sign(0.5 * plan.t_go) == -1)
    assert np.all(np.diff(plan.t_go) > 0)


def test_window_around():
    w = Window.around(np.array([[0.1, -0.02], [-0.05, 0.04]]), margin=1.0)
    np.testing.assert_allclose(w.half, [0.1, 0.04])
    assert w.contains(np.array([0.1, 0.0])) and not w.contains(np.array([0.0, 0.05]))


def test_projection_of_a_three_state_region_and_reachable_set():
    """For n > 2 the phase plane shows the projection on (x1, x2): W's ellipse of the first
    two scales, and R(t)'s outline whose support in every planar direction is R(t)'s own."""
    region = weighted_ball([1.0, 1.5, 4.0], 3)
    pts = region_boundary(region)
    np.testing.assert_allclose(weighted_ball([1.0, 1.5], 2).gauge(pts), 1.0, atol=1e-12)
    model = AxisModel.build(THREE_STATE["A"], THREE_STATE["B"], THREE_STATE["umax"], THREE_STATE["dmax"],
                            scales=THREE_STATE["scales"])
    outline = reachable_boundary(model, 0.1)
    assert outline.shape[1] == 2 and np.allclose(outline[0], outline[-1])
    theta = np.linspace(0.0, 2.0 * np.pi, 37)
    eta = np.stack([np.cos(theta), np.sin(theta), np.zeros_like(theta)], axis=-1)
    drawn = np.max(outline @ eta[:, :2].T, axis=0)
    np.testing.assert_allclose(drawn, support_R(model, eta, 0.1), rtol=2e-4)


# ----------------------------------------------------------------------------
# Labels
# ----------------------------------------------------------------------------
def test_state_labels_carry_units_where_the_component_says_what_the_state_is():
    assert state_label("north", 2, 0) == "position $x_1$ (m)"
    assert state_label("down", 2, 1) == "velocity $x_2$ (m/s)"
    assert state_label("east", 3, 2) == "actuator $x_3$ (m/s²)"
    assert state_label("east", 4, 2) == "$x_3$"  # the meaning of a fourth-order axis's states is unknown
    assert state_label("north", 2, "u") == "acceleration $u$ (m/s²)"
    assert state_label("north", 2, "d") == "disturbance $d$ (m/s²)"
    assert [state_label("none", 3, i) for i in range(3)] == ["$x_1$", "$x_2$", "$x_3$"]
    assert state_label("none", 2, "u") == "$u$"
    with pytest.raises(ValueError, match="out of range"):
        state_label("north", 2, 2)


# ----------------------------------------------------------------------------
# Run figures, drawn from real runs
# ----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def paper_run():
    """The paper's example (one drone, unconstrained channel, worst-case disturbance)."""
    return simulate(load_scenario(ROOT / "scenarios" / "paper-example.toml"))


@pytest.fixture(scope="module")
def shared_runs():
    """Four drones on the 2 Mbit/s shared link (no deadline miss), and thirty on 0.6 Mbit/s (misses)."""
    path = ROOT / "scenarios" / "fleet-30-shared.toml"
    easy = simulate(load_scenario(path, {"duration": 1.5, "fleet.drones": 4}))
    tight = simulate(load_scenario(path, {"duration": 1.5, "channel.bitrate": 6e5}))
    return easy, tight


def texts(ax) -> list[str]:
    return [t.get_text() for t in ax.texts]


def test_run_figures_return_figures_and_save(paper_run, shared_runs, tmp_path):
    _, tight = shared_runs
    for name, fig in [("trajectory", plot_trajectory(paper_run)), ("timeline", plot_timeline(tight)),
                      ("gauge", plot_gauge(paper_run)), ("channel", plot_channel(tight))]:
        assert isinstance(fig, Figure), name
        save_figure(fig, tmp_path / f"{name}.png")
        assert_png(tmp_path / f"{name}.png")


def test_run_figures_draw_into_the_given_axes(shared_runs):
    easy, tight = shared_runs
    fig = new_figure(12.0, 4.0)
    ax = fig.subplots(1, 4)
    assert plot_trajectory(easy, 1, ax=ax[:2]) is fig
    assert ax[0].get_title() == "drone 1, axis north" and ax[1].get_title() == "drone 1, axis east"
    assert len(ax[0].lines) > 5  # the sets and the path
    assert plot_trajectory(easy, 0, axes="east", ax=ax[2]) is fig
    assert ax[2].get_title() == "drone 0, axis east"
    assert plot_channel(tight, panels=["misses"], ax=ax[3]) is fig
    assert len(ax[3].patches) == tight.scenario.fleet.drones  # one bar per drone
    other = new_figure().subplots()
    assert plot_timeline(tight, ax=other) is other.figure and other.collections
    assert plot_gauge(tight, ax=other) is other.figure
    with pytest.raises(ValueError, match="2 panel"):
        plot_trajectory(easy, ax=other)
    with pytest.raises(ValueError, match="unknown axis 'up'"):
        plot_trajectory(easy, axes=["up"])


def test_trajectory_labels_have_units(paper_run, shared_runs):
    easy, _ = shared_runs
    north = plot_trajectory(easy).axes[0]
    assert (north.get_xlabel(), north.get_ylabel()) == ("position $x_1$ (m)", "velocity $x_2$ (m/s)")
    paper = plot_trajectory(paper_run).axes[0]
    assert (paper.get_xlabel(), paper.get_ylabel()) == ("$x_1$", "$x_2$")


def test_empty_panels_say_why(paper_run, shared_runs):
    easy, tight = shared_runs
    (panel,) = plot_channel(paper_run).axes
    assert texts(panel) == ["unconstrained channel: no airtime"]
    given = new_figure().subplots(1, 2)
    plot_channel(paper_run, ax=given)
    assert [texts(a) for a in given] == [["unconstrained channel: no airtime"]] * 2
    assert easy.per_drone["deadline_misses"].sum() == 0
    _, _, misses = plot_channel(easy).axes
    assert texts(misses) == ["no deadline misses"] and not misses.patches
    assert tight.per_drone["deadline_misses"].sum() > 0
    _, _, misses = plot_channel(tight).axes
    assert not texts(misses) and misses.patches
    silent = dataclasses.replace(paper_run, link_intervals=[])
    assert texts(plot_timeline(silent).axes[0]) == ["no feedback link was on"]
    never = dataclasses.replace(paper_run, gauge_hist=np.zeros_like(paper_run.gauge_hist))
    assert texts(plot_gauge(never).axes[0]) == ["no axis entered S*: no samples to show"]


def integer_ticks(ax, axis: str = "y") -> bool:
    ax.figure.canvas.draw()
    ticks = ax.get_yticks() if axis == "y" else ax.get_xticks()
    return ticks.size > 1 and bool(np.all(ticks == np.round(ticks)))


def test_counts_get_integer_ticks(shared_runs):
    _, tight = shared_runs
    _, _, misses = plot_channel(tight).axes
    assert integer_ticks(misses, "y") and integer_ticks(misses, "x")
    # few misses: a plain locator would put ticks at 0.25, 0.5, ...
    table = pd.DataFrame({"policy": ["intermittent", "continuous", "periodic"], "deadline_misses": [0, 2, 1],
                          "safety_violations": [0, 0, 0], "comm_time_s": [1.2, 3.0, 2.1]})
    fig = plot_compare(table, panels=["comm_time_s", "deadline_misses", "safety_violations"])
    time_panel, miss_panel, violation_panel = fig.axes
    assert integer_ticks(miss_panel)
    assert [p.get_height() for p in miss_panel.patches] == [0, 2, 1]
    assert texts(violation_panel) == ["no safety violations"] and not violation_panel.patches
    assert miss_panel.get_title() == "deadline misses" and time_panel.get_title() == "link-on time (s)"


# ----------------------------------------------------------------------------
# Sweep plots: error bars over replicates
# ----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def sweep_table() -> pd.DataFrame:
    return sweep_results(3)


def sweep_results(replicates: int) -> pd.DataFrame:
    """A results table as ``fleet-sim sweep`` writes it: one row per run, from real runs
    of the paper's example, the grid over the sample rate and the policy."""
    rows = []
    for kind in ("intermittent", "continuous"):
        for rate in (2000.0, 10000.0):
            for r in range(replicates):
                overrides = {"channel.sample_rate": rate, "policy.kind": kind, "seed": 1 + r,
                             "fleet.initial_state.paper": "random", "duration": 0.3}
                result = simulate(load_scenario(ROOT / "scenarios" / "paper-example.toml", overrides))
                on = result.intervals[result.intervals.phase == "on"]
                duty = float((on.end - on.start).sum()) / result.totals["duration"]
                rows.append({"channel.sample_rate": rate, "policy.kind": kind, "duration": 0.3, "seed": 1 + r,
                             "link_duty": duty, "messages": int(sum(result.frames.values())),
                             "deadline_misses": 0})
    return pd.DataFrame(rows)


def error_bars(ax) -> list[np.ndarray]:
    """Per line of ``ax``: the (low, high) ends of its vertical error bars, shape (k, 2)."""
    out = []
    for container in ax.containers:
        _, _, bars = container.lines
        out.append(np.array([[seg[0][1], seg[1][1]] for seg in bars[0].get_segments()]) if bars else None)
    return out


def test_sweep_plot_has_error_bars_over_replicates(sweep_table):
    results = sweep_table
    keys = ["channel.sample_rate", "policy.kind", "duration"]
    fig = plot_sweep(results, keys)
    duty, frames, misses = fig.axes
    assert duty.get_xlabel() == "channel.sample_rate"
    fig.canvas.draw()
    assert [t.get_text() for t in duty.get_xticklabels()] == ["2 kHz", "10 kHz"]  # the grid's values
    assert texts(misses) == ["no deadline misses"]
    assert "mean ± std over 3 runs; duration = 0.3" in fig._suptitle.get_text()
    stats = results.groupby(["policy.kind", "channel.sample_rate"], sort=False)["link_duty"].agg(["mean", "std"])
    for kind, bars in zip(("intermittent", "continuous"), error_bars(duty)):
        part = stats.loc[kind].sort_index()
        np.testing.assert_allclose(bars, np.stack([part["mean"] - part["std"], part["mean"] + part["std"]], 1),
                                   rtol=1e-12)
    assert integer_ticks(frames)
    fig = plot_sweep(results, keys, spread="range")
    ranges = results.groupby(["policy.kind", "channel.sample_rate"], sort=False)["messages"].agg(["min", "max"])
    np.testing.assert_allclose(error_bars(fig.axes[1])[0], ranges.loc["intermittent"].sort_index().to_numpy())
    single = plot_sweep(results[results.seed == 1], keys)
    assert error_bars(single.axes[0]) == [None, None]  # one run per point: no bars
    assert "one run per point" in single._suptitle.get_text()


def test_sweep_plot_over_categories_only(sweep_table, tmp_path):
    results = sweep_table[sweep_table["channel.sample_rate"] == 10000.0]
    ax = new_figure().subplots()
    fig = plot_sweep(results, ["policy.kind"], figures=["link_duty"], ax=ax)
    assert fig is ax.figure
    assert [t.get_text() for t in ax.get_xticklabels()] == ["intermittent", "continuous"]
    save_figure(fig, tmp_path / "sweep.png")
    assert_png(tmp_path / "sweep.png", min_bytes=5_000)


# ----------------------------------------------------------------------------
# State and input against time
# ----------------------------------------------------------------------------
def axis_timeseries(design, x0, duration: float, dt: float, *, drone: int = 0, axis: str = "paper",
                    width: int | None = None) -> pd.DataFrame:
    """The time-series table of one axis under the intermittent policy, exactly.

    On-phases follow the time-optimal plan from the state where the link switched on
    (``u = ±umax`` switching once) against the worst-case disturbance ``f_d*`` (so the
    state moves as the v-system and reaches the origin at the min-max time); off-phases
    last the design's ``t_off`` with ``u = 0`` and the worst-case off-phase disturbance.
    Each mode is integrated in closed form over pieces of at most ``dt`` (s). Columns
    as the engine's: ``t, drone, axis, x0..x{width-1}, u, d, phase``.
    """
    model = design.model
    fb = MinMaxFeedback(model)
    b = model.P_inv @ model.B
    xi = model.to_eigen(np.asarray(x0, dtype=float))
    rows, t = [], 0.0

    def run(pieces, phase):
        nonlocal xi, t
        for length, u, disturbance in pieces:
            s = 0.0
            while s < length - 1e-15 and t < duration - 1e-15:
                h = min(dt, length - s, duration - t)
                d = disturbance(s)
                rows.append((t, *model.from_eigen(xi), u, d, phase))
                lh = model.lam * h
                xi = np.exp(lh) * xi + b * (u + d) * h * exprel(lh)
                s, t = s + h, t + h

    while t < duration - 1e-15:
        plan = fb.plan(model.from_eigen(xi)[None, :])
        sign, t_switch, t_go = float(plan.sign[0]), float(plan.t_switch[0]), float(plan.t_go[0])
        run([(t_switch, sign * model.umax, lambda s, v=-sign * model.dmax: v),
             (t_go - t_switch, -sign * model.umax, lambda s, v=sign * model.dmax: v)], "on")
        xi = np.zeros_like(xi)  # arrived (to rounding)
        run([(design.t_off, 0.0, lambda s: float(design.worst_off_disturbance(s)))], "off")
    rows.append((t, *model.from_eigen(xi), *rows[-1][-3:]))
    width = width or model.n
    states = [f"x{i}" for i in range(width)]
    table = pd.DataFrame(rows, columns=["t", *states[:model.n], "u", "d", "phase"])
    for name in states[model.n:]:
        table[name] = np.nan
    table["drone"], table["axis"] = drone, axis
    return table[["t", "drone", "axis", *states, "u", "d", "phase"]]


def phase_runs(table: pd.DataFrame) -> list[tuple[str, float, float]]:
    t, phase = table.t.to_numpy(), table.phase.to_numpy()
    cut = np.flatnonzero(phase[1:] != phase[:-1]) + 1
    starts, ends = np.concatenate([[0], cut]), np.concatenate([cut, [t.size - 1]])
    return [(phase[a], t[a], t[b]) for a, b in zip(starts, ends)]


@pytest.fixture(scope="module")
def paper_series(specs):
    return axis_timeseries(specs["paper"].design, [-0.14, 0.01], 0.6615, 1e-4)


def test_paper_series_is_the_papers_run(specs, paper_series):
    """The helper is right: on 0.4003 s, off t_off, on at most t_max (Section VI, with margins)."""
    d = specs["paper"].design
    runs = phase_runs(paper_series)
    lengths = [b - a for _, a, b in runs]
    assert [p for p, _, _ in runs[:4]] == ["on", "off", "on", "off"]
    assert lengths[0] == pytest.approx(0.4003, abs=1e-4)
    assert lengths[1] == pytest.approx(d.t_off, abs=1e-9) and lengths[3] == pytest.approx(d.t_off, abs=1e-9)
    assert lengths[2] <= d.t_max_used + 1e-9
    assert np.max(np.abs(paper_series[["x0", "x1"]].to_numpy()[-1])) < 0.1  # inside W


def shaded_spans(panel) -> list[tuple[float, float]]:
    """The time spans (s) shaded over a panel's full height (one collection of rectangles)."""
    spans = []
    for coll in panel.collections:
        if coll.get_transform() == panel.get_xaxis_transform():  # x in data, y in the panel's height
            for path in coll.get_paths():
                spans.append((float(path.vertices[:, 0].min()), float(path.vertices[:, 0].max())))
    return spans


def test_timeseries_figure_of_the_paper_example(specs, paper_series, tmp_path):
    fig = plot_timeseries(paper_series, {"paper": specs["paper"]})
    strip, x1, x2, inputs = fig.axes
    assert isinstance(fig, Figure)
    assert [x1.get_ylabel(), x2.get_ylabel(), inputs.get_ylabel()] == ["$x_1$", "$x_2$", "$u$, $d$"]
    assert inputs.get_xlabel() == "time (s)"
    d = specs["paper"].design
    assert f"{d.t_max_used:.4f} s" in strip.get_title() and f"{d.t_off:.4f} s" in strip.get_title()
    runs = phase_runs(paper_series)
    on = [(a, b) for p, a, b in runs if p == "on"]
    # on-phases shaded on every panel, exactly where the table says
    for panel in (x1, x2, inputs):
        np.testing.assert_allclose(shaded_spans(panel), on, atol=1e-12)
    # every off-phase bracketed by t_off, every on-phase after one by t_max
    assert texts(strip).count("$t_{off}$") == sum(p == "off" for p, _, _ in runs)
    assert texts(strip).count("$t_{max}$") == 1  # the second on-phase; the third is cut by the end
    brackets = [line.get_xdata() for line in strip.lines]
    off_start = runs[1][1]
    assert any(np.allclose(x, [off_start, off_start, off_start + d.t_off, off_start + d.t_off]) for x in brackets)
    save_figure(fig, tmp_path / "paper_timeseries.png")
    assert_png(tmp_path / "paper_timeseries.png")


def test_timeseries_of_translational_axes_has_units_and_columns(tmp_path):
    fleet = load_scenario(ROOT / "scenarios" / "fleet-10.toml")
    parts = [axis_timeseries(fleet.axes[a].design, x0, 3.0, 0.002, drone=k, axis=a)
             for k in (0, 1) for a, x0 in (("north", [0.3, -0.4]), ("down", [0.1, 0.2]))]
    table = pd.concat(parts, ignore_index=True)
    fig = plot_timeseries(table, fleet, drones=[0, 1])
    assert len(fig.axes) == 4 * 4  # 4 columns (drone, axis) x (strip, 2 states, input)
    titles = [ax.get_title().splitlines()[0] for ax in fig.axes if ax.get_title()]
    assert titles == ["drone 0, axis north", "drone 0, axis down", "drone 1, axis north", "drone 1, axis down"]
    labels = {ax.get_ylabel() for ax in fig.axes}
    assert {"position $x_1$ (m)", "velocity $x_2$ (m/s)", "input $u$, $d$ (m/s²)"} <= labels
    save_figure(fig, tmp_path / "fleet.png")
    assert_png(tmp_path / "fleet.png")
    # one axis of one drone, into given Axes, in a time window
    grid = new_figure(4.0, 6.0).subplots(4, 1, sharex=True)
    fig = plot_timeseries(table, fleet, drones=1, axes="north", t_range=(0.5, 1.5), ax=grid)
    assert fig is grid[0].figure
    assert grid[-1].get_xlim() == pytest.approx((0.5, 1.5), abs=0.003)
    with pytest.raises(ValueError, match="no rows for drone 7"):
        plot_timeseries(table, fleet, drones=7)
    with pytest.raises(ValueError, match="16 panel"):
        plot_timeseries(table, fleet, drones=[0, 1], ax=grid)


# A third-order translational axis: position, velocity and an actuator lag of 1/8 s
# (the actuator state is the delivered acceleration, m/s^2).
THREE_STATE = {"A": [[0.0, 1.0, 0.0], [0.0, -0.4, 1.0], [0.0, 0.0, -8.0]], "B": [0.0, 0.0, 8.0],
               "umax": 4.0, "dmax": 1.0, "scales": [1.0, 1.5, 4.0]}


def three_state_series(duration: float = 2.0, period: float = 0.02) -> tuple[pd.DataFrame, SimpleNamespace]:
    """A run of the third-order axis, integrated exactly (matrix exponential per sample period):
    sampled bang-bang feedback on the position and velocity while on (a simple law, not the
    min-max one), alternating with off-phases of ``u = 0``, against a constant ``d = dmax``.
    Returns the table (columns x0..x2) and a stand-in design with the times that
    ``policies.sets.design`` computes for this axis (t_max 0.1054 s, t_off*(0) 0.0438 s)."""
    model = AxisModel.build(THREE_STATE["A"], THREE_STATE["B"], THREE_STATE["umax"], THREE_STATE["dmax"],
                            scales=THREE_STATE["scales"])
    n = 3
    M = np.zeros((n + 1, n + 1))
    M[:n, :n], M[:n, n] = model.A, model.B
    step = expm(M * period)
    x, rows = np.array([0.3, -0.2, 0.0]), []
    for k in range(int(round(duration / period))):
        t = k * period
        on = (t % 0.6) < 0.4
        u = -model.umax * np.sign(x[0] + 0.8 * x[1]) if on else 0.0
        rows.append((t, *x, u, model.dmax, "on" if on else "off"))
        x = (step @ np.append(x, u + model.dmax))[:n]
    table = pd.DataFrame(rows, columns=["t", "x0", "x1", "x2", "u", "d", "phase"])
    table["drone"], table["axis"] = 0, "lagged"
    stand_in = SimpleNamespace(model=model, t_max_used=0.1054, t_off=0.0438,
                               support_S_star=lambda eta: support_R(model, eta, 0.1054))
    return table, stand_in


def test_timeseries_mixes_axes_of_different_order():
    lagged, stand_in = three_state_series()
    fleet = load_scenario(ROOT / "scenarios" / "fleet-10.toml")
    north = axis_timeseries(fleet.axes["north"].design, [0.3, -0.4], 2.0, 0.002, axis="north", width=3)
    assert north["x2"].isna().all()
    table = pd.concat([north, lagged], ignore_index=True)
    designs = {"north": fleet.axes["north"], "lagged": SimpleNamespace(design=stand_in, component="north")}
    fig = plot_timeseries(table, designs)
    grid = np.array(fig.axes).reshape(5, 2)  # strip, 3 states, input; columns north, lagged
    assert not grid[3, 0].get_visible()  # north has two states
    assert grid[3, 1].get_visible() and grid[3, 1].get_ylabel() == "actuator $x_3$ (m/s²)"
    assert grid[4, 1].get_ylabel() == "input $u$, $d$ (m/s²)"


def test_readme_figures_example_runs(tmp_path, monkeypatch):
    """The README's "Figures from Python" example, as written (scenario paths relative to the checkout)."""
    readme = (ROOT / "README.md").read_text()
    section = readme.split("## Figures from Python", 1)[1].split("\n## ", 1)[0]
    code = section.split("```python\n", 1)[1].split("```", 1)[0]
    (tmp_path / "scenarios").symlink_to(ROOT / "scenarios")
    monkeypatch.chdir(tmp_path)
    exec(compile(code, "README.md", "exec"), {})
    assert_png(tmp_path / "north.png")
