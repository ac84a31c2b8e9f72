"""Tests for fleet_sim.plots: the design figure is written, and what it draws is right.

The geometry helpers are checked against the policy's own definitions: a point of
``∂R(t)`` has min-max time ``t``, a point of ``∂W`` has gauge 1, the worst-case off
phase ends where ``A_D(t_contact)`` touches ``∂S*_used``.
"""

from __future__ import annotations

import subprocess
import sys
from types import SimpleNamespace

import numpy as np
import pytest

from fleet_sim.plots import (
    SafeSets,
    Window,
    attainable_boundary,
    design_title,
    plot_design,
    reachable_boundary,
    region_boundary,
    settling_time,
    switching_branches,
    worst_off_trajectory,
)
from fleet_sim.scenario import parse_scenario
from policies.model import AxisModel
from policies.sets import boundary_point_AD, design
from policies.time_optimal import MinMaxFeedback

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
    path = tmp_path / "paper.png"
    plot_design([spec], path)
    assert_png(path)


def test_box_region_figure(specs, tmp_path):
    assert specs["boxed"].model.region.kind == "box"
    path = tmp_path / "box.png"
    plot_design([specs["boxed"]], str(path))  # str paths work too
    assert_png(path)


def test_feedback_never_needed_figure(specs, tmp_path):
    spec = specs["stable"]
    assert spec.model.hurwitz and spec.design.t_off is None
    path = tmp_path / "stable.png"
    plot_design([spec], path)
    assert_png(path)
    assert "never needed" in design_title(spec.name, spec.design)


def test_panels_side_by_side(specs, tmp_path):
    one, three = tmp_path / "one.png", tmp_path / "three.png"
    plot_design([specs["paper"]], one)
    plot_design([specs["paper"], specs["drone_50Hz"], specs["stable"]], three)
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


def test_refuses_what_it_cannot_draw(tmp_path):
    with pytest.raises(ValueError, match="at least one axis"):
        plot_design([], tmp_path / "none.png")
    three = SimpleNamespace(name="z3", design=SimpleNamespace(model=SimpleNamespace(n=3)))
    with pytest.raises(ValueError, match="z3"):
        plot_design([three], tmp_path / "z3.png")
    assert not (tmp_path / "z3.png").exists()


def test_no_pyplot_and_core_stays_matplotlib_free(tmp_path):
    code = (
        "import sys\n"
        "import fleet_sim.scenario, policies.sets, policies.time_optimal\n"
        "assert 'matplotlib' not in sys.modules, 'the core imported matplotlib'\n"
        "from fleet_sim.scenario import parse_scenario\n"
        "from fleet_sim.plots import plot_design\n"
        f"s = parse_scenario({{'duration': 1.0, 'dt': 1e-4, 'axes': {{'p': {PAPER!r}}}, "
        "'fleet': {'drones': 1}})\n"
        f"plot_design(list(s.axes.values()), {str(tmp_path / 'sub.png')!r})\n"
        "assert 'matplotlib.pyplot' not in sys.modules, 'pyplot was imported'\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert_png(tmp_path / "sub.png")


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
