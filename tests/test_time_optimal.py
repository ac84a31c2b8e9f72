"""Tests for policies.time_optimal: min-max feedback, plans, min-max time, switching curve.

Everything is checked against exact integration with the matrix exponential
(conftest.py), textbook formulas, or the paper's Section VI numbers. States are
reconstructed from plans *backwards* from the origin, which is well conditioned;
forward integration (which amplifies errors by e^{lam T}) is used only for short plans.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, example, given, settings
from hypothesis import strategies as st
from scipy.linalg import expm
from scipy.optimize import brentq

from conftest import (
    arc_integral,
    examples,
    make_system,
    max_over_angles,
    plan_state,
    propagate,
    propagate_piecewise,
    sign_changes,
    systems,
    unit,
)
from policies.model import AxisModel, ModelError
from policies.sets import boundary_point_AD, boundary_point_R, design, support_R
from policies.time_optimal import MinMaxFeedback, Plan

PAPER = dict(A=[[1.0, 0.0], [0.0, 10.0]], B=[1.0, 1.0], umax=1.0, dmax=0.2, alpha=0.1)
X0_PAPER = np.array([-0.14, 0.01])
angles = st.floats(0.0, np.pi)


@pytest.fixture(scope="module")
def paper():
    model = AxisModel.build(**PAPER)
    return model, design(model), MinMaxFeedback(model)


def plan_of(fb: MinMaxFeedback, x) -> tuple[float, float, float]:
    """(sign, t_switch, t_go) of one state as floats."""
    p = fb.plan(np.asarray(x, float))
    return float(p.sign), float(p.t_switch), float(p.t_go)


def run_plan(A, B, x, v_max: float, sign: float, t_switch: float, t_go: float) -> np.ndarray:
    """Exact forward integration of the plan's two arcs of v = ±v_max from x."""
    return propagate_piecewise(A, B, x, [0.0, t_switch, t_go], [sign * v_max, -sign * v_max])


def step_switches(f, t0: float, t1: float, num: int = 2001) -> list[float]:
    """Jump instants in (t0, t1) of a piecewise-constant function: fine grid, then bisection to 1e-15 s."""
    grid = np.linspace(t0, t1, num)
    vals = np.asarray(f(grid))
    out = []
    for k in np.flatnonzero(vals[:-1] != vals[1:]):
        lo, hi = grid[k], grid[k + 1]
        v_lo = vals[k]
        while hi - lo > 1e-15 * max(1.0, hi):
            mid = 0.5 * (lo + hi)
            if f(np.array([mid]))[0] == v_lo:
                lo = mid
            else:
                hi = mid
        out.append(0.5 * (lo + hi))
    return out


def off_phase_end(d, t_off: float) -> np.ndarray:
    """Exact state after t_off of u = 0 and d = Design.worst_off_disturbance from the origin."""
    f = d.worst_off_disturbance
    edges = [0.0, *step_switches(f, 0.0, t_off), t_off]
    values = [float(f(np.array([0.5 * (a + b)]))[0]) for a, b in zip(edges[:-1], edges[1:])]
    return propagate_piecewise(d.model.A, d.model.B, np.zeros(d.model.n), edges, values)


# ----------------------------------------------------------------------------
# Paper, Section VI
# ----------------------------------------------------------------------------


def test_paper_min_max_time_from_x0(paper):
    """Section VI: the first on-phase from x0 = [-0.14, 0.01] takes T_on1 = 0.4003 s."""
    _, _, fb = paper
    assert round(float(fb.min_time(X0_PAPER)), 4) == 0.4003


def test_paper_first_on_phase_reaches_the_origin(paper):
    """Under f_u* and the worst disturbance f_d* (so v = ±v_max) the plan from x0 reaches the origin
    exactly at t_go (exact forward integration; t_go is short enough here)."""
    model, _, fb = paper
    sign, t_switch, t_go = plan_of(fb, X0_PAPER)
    assert sign == float(fb.sign(X0_PAPER))
    assert sign * model.umax + float(fb.f_d(X0_PAPER)) == pytest.approx(sign * model.v_max, abs=1e-15)
    x_end = run_plan(model.A, model.B, X0_PAPER, model.v_max, sign, t_switch, t_go)
    assert np.linalg.norm(x_end) <= 1e-12
    np.testing.assert_allclose(plan_state(model.A, model.B, model.v_max, sign, t_switch, t_go), X0_PAPER,
                               rtol=1e-12)


def test_paper_worst_case_cycle_ends_on_the_boundary_of_S_star(paper):
    """Section VI cycle: from the origin, u = 0 and Design.worst_off_disturbance for t_off*(0) (exactly
    integrated between its switching instants) end on ∂S*: t*(x) = t_max (1e-6), so T_on2 = 0.1114 s.
    The end point is also the touching point of A_D(t_off) with S*."""
    model, d, fb = paper
    x_end = off_phase_end(d, d.t_off_ideal)
    assert float(fb.min_time(x_end)) == pytest.approx(d.t_max, rel=1e-6)
    assert round(float(fb.min_time(x_end)), 4) == 0.1114
    eta = d.eta_star / np.linalg.norm(d.eta_star)
    np.testing.assert_allclose(x_end, boundary_point_AD(model, eta, d.t_off_ideal), rtol=1e-9, atol=1e-13)
    assert float(eta @ x_end) == pytest.approx(float(support_R(model, eta, d.t_max)), rel=1e-9)
    # Earlier on the same trajectory the state is strictly inside S*.
    assert float(fb.min_time(off_phase_end(d, 0.9 * d.t_off_ideal))) < d.t_max
    phases = [fb.min_time(X0_PAPER), d.t_off_ideal, fb.min_time(x_end), d.t_off_ideal]
    assert [round(float(p), 4) for p in phases] == [0.4003, 0.0749, 0.1114, 0.0749]  # sum 0.6615 s


# ----------------------------------------------------------------------------
# Textbook switching curve: axis with linear drag
# ----------------------------------------------------------------------------

DRAG_CASES = [(0.3, 1.0, 0.2), (1.0, 2.0, 1.5), (2.5, 0.7, 0.1)]  # (k 1/s, umax, dmax)


def drag_feedback(k: float, umax: float, dmax: float) -> MinMaxFeedback:
    return MinMaxFeedback(AxisModel.build([[0.0, 1.0], [0.0, -k]], [0.0, 1.0], umax, dmax, alpha=1.0))


def drag_curve_x1(x2, k: float, v_max: float):
    """Textbook curve x1 = -x2/k + sign(x2) (v_max/k^2) ln(1 + k|x2|/v_max) (log1p: no cancellation)."""
    x2 = np.asarray(x2, float)
    return -x2 / k + np.sign(x2) * (v_max / k**2) * np.log1p(k * np.abs(x2) / v_max)


def correct_first_arc(k: float, v_max: float, x, t_end: float | None = None) -> tuple[float, float, float]:
    """The bang-bang plan (sign, t1, T) with at most one switch that brings x to the origin, derived by
    exact simulation of the drag axis, independently of the code under test.

    With v = sign * v_max the closed-form trajectory is y2(t) = e^{-kt} x2 + sign v_max (1 - e^{-kt})/k,
    y1(t) = x1 + x2 (1 - e^{-kt})/k + sign v_max (t/k - (1 - e^{-kt})/k^2). The first arc is right iff
    it meets the curve branch of the opposite arc (M_1^- has x2 > 0, M_1^+ has x2 < 0) at some t1 >= 0;
    the last arc then takes s = ln(1 + k |y2| / v_max) / k. Exactly one sign works.
    """
    t = np.linspace(0.0, t_end or 40.0 / k, 40001)

    def y(t, sign):
        e = -np.expm1(-k * t)  # 1 - e^{-kt}
        y2 = (1 - e) * x[1] + sign * v_max * e / k
        y1 = x[0] + x[1] * e / k + sign * v_max * (t / k - e / k**2)
        return y1, y2

    found = []
    for sign in (1.0, -1.0):
        def miss(t):
            y1, y2 = y(t, sign)
            return y1 - drag_curve_x1(y2, k, v_max)

        y1, y2 = y(t, sign)
        f = miss(t)
        ok = sign * y2 > 0  # on the branch of the opposite arc
        cells = np.flatnonzero(ok[:-1] & ok[1:] & (np.sign(f[:-1]) * np.sign(f[1:]) <= 0))
        if cells.size:
            c = cells[0]
            t1 = brentq(lambda s: float(miss(s)), t[c], t[c + 1], xtol=1e-15, rtol=1e-15)
            y2_hit = float(y(t1, sign)[1])
            found.append((sign, t1, t1 + np.log1p(k * abs(y2_hit) / v_max) / k))
    assert len(found) == 1, found
    return found[0]


@pytest.mark.parametrize("k, umax, dmax", DRAG_CASES)
def test_drag_switching_curve_matches_the_textbook_formula(k, umax, dmax):
    """Points of switching_curve satisfy x1 = -x2/k + sign(x2) (v_max/k^2) ln(1 + k|x2|/v_max) to 1e-9,
    and its M_1^- half is v_max int_0^s e^{-A tau} B dtau (exact, expm)."""
    fb = drag_feedback(k, umax, dmax)
    v_max = umax - dmax
    s_max, num = 4.0 / k, 50
    pts = fb.switching_curve(s_max, num)
    assert pts.shape == (2 * num - 1, 2)
    np.testing.assert_array_equal(pts[num - 1], [0.0, 0.0])
    scale = np.abs(pts[:, 0]) + np.abs(pts[:, 1]) / k
    assert np.all(np.abs(pts[:, 0] - drag_curve_x1(pts[:, 1], k, v_max)) <= 1e-9 * scale)
    A, B = fb.model.A, fb.model.B
    for j, s in enumerate(np.linspace(0.0, s_max, num)):
        ref = v_max * arc_integral(A, B, 0.0, s)
        np.testing.assert_allclose(pts[num - 1 + j], ref, rtol=1e-10, atol=1e-14)
        np.testing.assert_allclose(pts[num - 1 - j], -ref, rtol=1e-10, atol=1e-14)
    assert np.all(pts[num:, 1] > 0)  # M_1^- (reached with v = -v_max) is the x2 > 0 branch


@pytest.mark.parametrize("k, umax, dmax", DRAG_CASES)
@pytest.mark.parametrize("s_rel", [0.3, 1.0, 3.0])
@pytest.mark.parametrize("branch", [1.0, -1.0])
def test_drag_feedback_sign_is_minus_above_and_plus_below_the_curve(k, umax, dmax, s_rel, branch):
    """Textbook sense: u = -umax above the curve (x1 > curve(x2)), +umax below. The correct first arc of
    a state shifted off the curve is derived by solving for the bang-bang plan that reaches the origin;
    the plan's switch and arrival times agree with that solution."""
    fb = drag_feedback(k, umax, dmax)
    v_max = umax - dmax
    A, B = fb.model.A, fb.model.B
    s = s_rel / k
    on_curve = -branch * v_max * arc_integral(A, B, 0.0, s)  # branch = first-arc sign along the curve
    assert on_curve[0] == pytest.approx(float(drag_curve_x1(on_curve[1], k, v_max)), rel=1e-9)
    delta = 0.05 * abs(on_curve[0]) + 0.05 * v_max / k**2
    for shift, expected in ((+delta, -1.0), (-delta, +1.0)):  # above, below
        x = on_curve + np.array([shift, 0.0])
        sign, t1, T = correct_first_arc(k, v_max, x)
        assert sign == expected
        assert float(fb.sign(x)) == expected
        assert float(fb.f_u(x)) == expected * umax
        p_sign, p_switch, p_go = plan_of(fb, x)
        assert p_sign == expected
        assert p_switch == pytest.approx(t1, rel=1e-7, abs=1e-9 * T)
        assert p_go == pytest.approx(T, rel=1e-9)


@pytest.mark.parametrize("k, umax, dmax", DRAG_CASES)
def test_drag_states_on_the_curve_use_the_arc_sign(k, umax, dmax):
    """On M_1^± the plan is the single arc ±v_max for the arc's time s (up to rounding: a switch
    within 1e-6 s is allowed, the control seen after it is the arc's sign)."""
    fb = drag_feedback(k, umax, dmax)
    s_max, num = 3.0 / k, 13
    pts = fb.switching_curve(s_max, num)
    s = np.linspace(0.0, s_max, num)[1:]
    for part, arc_sign in ((pts[num:], -1.0), (pts[: num - 1][::-1], 1.0)):
        p = fb.plan(part)
        np.testing.assert_allclose(p.t_go, s, rtol=1e-6)
        tau = 0.5 * s
        np.testing.assert_array_equal(p.control_sign(tau), np.full(s.shape, arc_sign))
        assert np.all((p.sign == arc_sign) | (p.t_switch <= 1e-6 * s))


# ----------------------------------------------------------------------------
# Plans on random systems
# ----------------------------------------------------------------------------


def fast_time(s) -> float:
    """The fastest time constant 1 / max|lam| (s)."""
    return 1.0 / np.max(np.abs(s.lam))


def well_conditioned_T(s, rel: float) -> float:
    """A plan length rel / max|lam|, kept below 5 / lam_max for unstable modes (then e^{lam T} <= 150)."""
    T = rel * fast_time(s)
    if np.max(s.lam) > 0:
        T = min(T, 5.0 / np.max(s.lam))
    return T


@settings(max_examples=examples(40), deadline=None)
@given(systems(), st.sampled_from([-1.0, 1.0]), st.floats(0.05, 4.0), st.floats(0.02, 0.98))
def test_plan_recovers_the_bang_bang_control_that_reaches_the_origin(s, sign, rel, frac):
    """For x built backwards from the origin by (sign, t1, T), the plan returns exactly that control:
    same sign, t_switch = t1 and t_go = T (1e-9); the feedback laws agree with it."""
    fb = MinMaxFeedback(s.model)
    T = well_conditioned_T(s, rel)
    t1 = frac * T
    x = plan_state(s.A, s.B, s.v_max, sign, t1, T)
    p_sign, p_switch, p_go = plan_of(fb, x)
    assert p_sign == sign
    assert p_go == pytest.approx(T, rel=1e-9)
    assert p_switch == pytest.approx(t1, rel=1e-9, abs=1e-9 * T)
    assert bool(fb.in_X0(x))
    assert float(fb.sign(x)) == sign
    assert float(fb.f_u(x)) == sign * s.umax
    assert float(fb.f_d(x)) == -sign * s.dmax
    assert float(fb.f_v(x)) == pytest.approx(float(fb.f_u(x)) + float(fb.f_d(x)), abs=1e-15)
    assert float(fb.f_v(x)) == pytest.approx(sign * s.v_max, abs=1e-15)


# A far state of a Hurwitz axis (long plan, lam T ~ 7), once planned wrongly: Newton
# steps of ~1 s from a far initial guess ran out of iterations.
def test_far_state_on_a_hurwitz_axis_is_reachable_in_2_5_s():
    """Sanity check of the bug case: the plan (+1 for 1.25 s, -1 until 2.5 s) really reaches the origin
    from x (exact forward integration; A is Hurwitz, so forward is well conditioned)."""
    s = make_system([-3.0, -2.0], np.eye(2), [1.0, 1.0], 1.0, 0.5, {"alpha": 1.0})
    x = np.array([287.33337507608036, 31.262042795292935])
    np.testing.assert_allclose(plan_state(s.A, s.B, s.v_max, 1.0, 1.25, 2.5), x, rtol=1e-12)
    assert np.linalg.norm(run_plan(s.A, s.B, x, s.v_max, 1.0, 1.25, 2.5)) <= 1e-12 * np.linalg.norm(x)


def test_plan_of_a_far_state_on_a_hurwitz_axis():
    """The case above: plan(x) must be (+1, 1.25 s, 2.5 s)."""
    s = make_system([-3.0, -2.0], np.eye(2), [1.0, 1.0], 1.0, 0.5, {"alpha": 1.0})
    sign, t_switch, t_go = plan_of(MinMaxFeedback(s.model), [287.33337507608036, 31.262042795292935])
    assert sign == 1.0
    assert t_go == pytest.approx(2.5, rel=1e-9)
    assert t_switch == pytest.approx(1.25, rel=1e-9)


@settings(max_examples=examples(15), deadline=None)
@given(systems(kinds=("stable", "zero-stable")), st.sampled_from([-1.0, 1.0]), st.floats(4.0, 12.0),
       st.floats(0.05, 0.95))
@example(make_system([-3.0, -2.0], np.eye(2), [1.0, 1.0], 1.0, 0.5, {"alpha": 1.0}), 1.0, 7.5, 0.5)
def test_plan_recovers_long_plans_on_axes_without_unstable_modes(s, sign, rel, frac):
    """Without unstable modes X_0 is the whole plane and far states need long plans (T up to 12 / max|lam|);
    the plan still returns the bang-bang control that was used to build the state (1e-9)."""
    T = rel * fast_time(s)
    x = plan_state(s.A, s.B, s.v_max, sign, frac * T, T)
    p_sign, p_switch, p_go = plan_of(MinMaxFeedback(s.model), x)
    assert p_sign == sign
    assert p_go == pytest.approx(T, rel=1e-9)
    # t_switch is computed from t_go and inherits e^{|lam_a| (T - t1)} times its rounding: up to ~4e-9 T
    # was seen for T = 12 / |lam| (a few ns on a 12 s plan), hence 1e-7 of the plan's length.
    assert p_switch == pytest.approx(frac * T, rel=1e-9, abs=1e-7 * T)


def test_far_state_of_a_drag_axis_has_a_finite_min_max_time():
    """Drag axis, X_0 = R^2: the state 301 m away has the textbook min-max time (about 603 s)."""
    fb = drag_feedback(1.0, 1.0, 0.5)
    x = np.array([301.0, 0.0])
    sign, t1, T = correct_first_arc(1.0, 0.5, x, t_end=2000.0)
    assert bool(fb.in_X0(x))
    assert plan_of(fb, x) == pytest.approx((sign, t1, T), rel=1e-9)


@settings(max_examples=examples(25), deadline=None)
@given(systems(), st.integers(0, 2**32 - 1), st.floats(0.1, 6.0))
def test_plans_of_random_states_rebuild_the_states(s, seed, rel):
    """Random states: inside X_0 the plan has 0 <= t_switch <= t_go < inf, its sign is sign(x), and the
    state rebuilt backwards from the plan equals x (1e-11 of the arcs' size); outside X_0 sign = 0,
    t_go = inf, f_u = 0."""
    fb = MinMaxFeedback(s.model)
    rng = np.random.default_rng(seed)
    theta = rng.uniform(0, 2 * np.pi, 12)
    # Scaled boundary points of R(rel / max|lam|): inside it up to 1, also outside X_0 when bounded.
    x = boundary_point_R(s.model, unit(theta), rel * fast_time(s)) * rng.uniform(0.0, 1.5, 12)[:, None]
    p = fb.plan(x)
    inside = fb.in_X0(x)
    np.testing.assert_array_equal(p.sign, fb.sign(x))
    np.testing.assert_array_equal(np.isfinite(p.t_go), inside)
    assert np.all(p.sign[~inside] == 0) and np.all(fb.f_u(x)[~inside] == 0)
    np.testing.assert_array_equal(fb.f_u(x), s.umax * p.sign)
    np.testing.assert_array_equal(fb.f_d(x), -s.dmax * p.sign)
    for k in np.flatnonzero(inside):
        assert abs(p.sign[k]) == 1.0
        assert 0.0 <= p.t_switch[k] <= p.t_go[k] < np.inf
        # Rebuilt backwards as in plan_state; the two arcs can be much larger than x and cancel
        # (stable modes, long plans), so compare relative to the size of the terms summed.
        first = arc_integral(s.A, s.B, 0.0, p.t_switch[k])
        second = arc_integral(s.A, s.B, p.t_switch[k], p.t_go[k])
        rebuilt = -s.v_max * p.sign[k] * (first - second)
        terms = s.v_max * (np.linalg.norm(first) + np.linalg.norm(second))
        np.testing.assert_allclose(rebuilt, x[k], rtol=0, atol=1e-11 * terms)


@settings(max_examples=examples(40), deadline=None)
@given(systems(), angles, st.floats(0.05, 2.0))
def test_short_plans_reach_the_origin_by_forward_integration(s, theta, rel):
    """Forward check for short plans (t_go <= 2 / max|lam|): the two arcs, integrated exactly from x,
    end at the origin (error <= 1e-10 |x| e^{lam+ T})."""
    fb = MinMaxFeedback(s.model)
    x = boundary_point_R(s.model, unit(theta), rel * fast_time(s)) * 0.7
    sign, t_switch, t_go = plan_of(fb, x)
    x_end = run_plan(s.A, s.B, x, s.v_max, sign, t_switch, t_go)
    growth = np.exp(max(float(np.max(s.lam)), 0.0) * t_go)
    assert np.linalg.norm(x_end) <= 1e-10 * np.linalg.norm(x) * growth


@settings(max_examples=examples(40), deadline=None)
@given(systems(), st.floats(0.2, 4.0))
def test_switching_curve_points_reach_the_origin_in_their_arc_time(s, rel):
    """switching_curve points are v_max int_0^s e^{-A tau} B dtau (M_1^-) and its mirror (M_1^+); the
    constant arc reaches the origin from them in time s: the exact forward arc ends at the origin, and
    min_time = s (to 1e-4: on the curve t* is only square-root conditioned, a rounding-sized offset
    of x moves it by up to ~1e-5 relative)."""
    fb = MinMaxFeedback(s.model)
    s_max = well_conditioned_T(s, rel)
    num = 9
    pts = fb.switching_curve(s_max, num)
    times = np.linspace(0.0, s_max, num)
    for j in range(1, num):
        minus = s.v_max * arc_integral(s.A, s.B, 0.0, times[j])
        scale = np.linalg.norm(minus)
        np.testing.assert_allclose(pts[num - 1 + j], minus, rtol=0, atol=1e-10 * scale)
        np.testing.assert_allclose(pts[num - 1 - j], -minus, rtol=0, atol=1e-10 * scale)
        for x, arc in ((pts[num - 1 + j], -1.0), (pts[num - 1 - j], 1.0)):
            assert float(fb.min_time(x)) == pytest.approx(times[j], rel=1e-4)
            x_end = propagate(s.A, s.B, x, arc * s.v_max, times[j])
            growth = np.exp(max(float(np.max(s.lam)), 0.0) * times[j])
            assert np.linalg.norm(x_end) <= 1e-10 * scale * growth


def test_plan_control_sign():
    """Plan.control_sign: first-arc sign before t_switch, the opposite until t_go, 0 after."""
    p = Plan(np.array([1.0, -1.0]), np.array([0.2, 0.0]), np.array([0.5, 0.3]))
    tau = np.array([[0.1, 0.1], [0.3, 0.2], [0.6, 0.4]])
    np.testing.assert_array_equal(p.control_sign(tau), [[1.0, 1.0], [-1.0, 1.0], [0.0, 0.0]])


def test_single_states_and_the_origin(paper):
    """A single state of shape (2,) works for every method, also at the origin and exactly on the
    curve (regression: sign() and in_X0() raised TypeError there); the origin has sign 0, t_go 0."""
    _, _, fb = paper
    origin = np.zeros(2)
    assert float(fb.sign(origin)) == 0.0 and float(fb.f_u(origin)) == 0.0 and float(fb.f_d(origin)) == 0.0
    assert bool(fb.in_X0(origin))
    assert plan_of(fb, origin) == (0.0, 0.0, 0.0)
    on_curve = fb.switching_curve(0.05, 3)[-1]
    assert abs(float(fb.sign(on_curve))) == 1.0
    assert bool(fb.in_X0(on_curve))
    assert np.shape(fb.sign(on_curve)) == () and np.shape(fb.plan(on_curve).t_go) == ()
    batch = np.stack([X0_PAPER, origin, on_curve])[None]  # shape (1, 3, 2)
    assert fb.sign(batch).shape == (1, 3) and fb.plan(batch).t_go.shape == (1, 3)
    np.testing.assert_array_equal(fb.min_time(batch)[0], [fb.min_time(v) for v in batch[0]])


def test_feedback_refuses_axes_of_order_5():
    """MinMaxFeedback is for n = 2, 3 and 4: a 5-state axis is refused naming A (a 3-state one is
    accepted since order 3 and 4 plans exist)."""
    m = AxisModel.build(np.diag([-1.0, -2.0, -3.0, -4.0, -5.0]), np.ones(5), 1.0, 0.2, alpha=1.0)
    with pytest.raises(ModelError) as info:
        MinMaxFeedback(m)
    assert info.value.key == "A"
    assert "n = 2, 3 or 4" in info.value.message


# ----------------------------------------------------------------------------
# Min-max time t*(x) and the sets
# ----------------------------------------------------------------------------


def rounding_slack(s, t: float, x) -> float:
    """Bound on |t*(x') - t| for |x' - x| <= 1e-14 |x| with x on ∂R(t): the smallest ds with
    e^{-A t} R(ds) holding that ball, since R(t + ds) = R(t) ⊕ e^{-A t} R(ds) (see test below)."""
    return time_slack(s, t, 1e-14 * np.linalg.norm(x))


def zoom_min(F) -> float:
    """min over unit eta of a vectorised even F: a grid, then four zooms by 100 around the best point."""
    lo, hi, best = 0.0, np.pi, np.inf
    for _ in range(5):
        theta = np.linspace(lo, hi, 201)
        vals = F(unit(theta))
        k = int(np.argmin(vals))
        best = min(best, float(vals[k]))
        step = theta[1] - theta[0]
        lo, hi = theta[k] - step, theta[k] + step
    return best


def time_slack(s, t: float, rho: float) -> float:
    """Smallest ds with inradius(e^{-A t} R(ds)) >= rho: then ball(x, rho) ⊆ R(t + ds) for x in R(t).

    h_{e^{-A t} R(ds)}(eta) = h_R(ds)(e^{-A' t} eta); the inradius is its minimum over unit eta (a
    refined search: R(ds) is a thin sliver for small ds). 5 % margin on ds.
    """
    E = expm(-s.A * t)

    def inradius(ds):
        return zoom_min(lambda e: support_R(s.model, e @ E, ds))

    hi = 1e-7 * max(t, fast_time(s))
    while inradius(hi) < rho:
        hi *= 4
    return 1.05 * brentq(lambda ds: inradius(ds) - rho, 0.0, hi, xtol=1e-16, rtol=1e-4)


@settings(max_examples=examples(25), deadline=None)
@given(systems(), angles, st.floats(0.05, 1.0))
def test_min_time_of_boundary_points_is_their_horizon(s, theta, frac):
    """Key identity t*(boundary_point_R(eta, t)) = t: to 1e-7 when the boundary point needs a switch
    well inside (0, t); on the curve (no switch) t* is only square-root conditioned, so there the bound
    is the time needed to cover a rounding-sized ball. Just inside/outside: t* < t and t* > t."""
    d = design(s.model)
    fb = MinMaxFeedback(s.model)
    t = min(frac * d.t_max, well_conditioned_T(s, 4.0))
    eta = unit(theta)
    x = boundary_point_R(s.model, eta, t)
    zeros = sign_changes(s.g(eta), 0.0, t, num=801)
    t_star = float(fb.min_time(x))
    if zeros and 1e-3 * t < zeros[0] < (1 - 1e-3) * t:
        assert t_star == pytest.approx(t, rel=1e-7)
    else:
        assert abs(t_star - t) <= rounding_slack(s, t, x) + 1e-12 * t
    assert float(fb.min_time(0.999 * x)) < t
    assert float(fb.min_time(1.001 * x)) > t


@settings(max_examples=examples(15), deadline=None)
@given(systems())
def test_min_time_is_at_most_t_max_on_S_star(s):
    """x in S* = R(t_max) (0.999 * boundary points of R(t), t <= t_max): t*(x) <= t_max (1 + 1e-9), and
    Design.in_S_star agrees (for the S* used, R(t_max_used)); 1.01 * boundary points of it are outside."""
    d = design(s.model)
    fb = MinMaxFeedback(s.model)
    eta = unit(np.linspace(0.0, 2 * np.pi, 64, endpoint=False))
    for t in (0.3 * d.t_max_used, d.t_max_used):
        x = 0.999 * boundary_point_R(s.model, eta, t)
        assert np.all(fb.min_time(x) <= d.t_max_used * (1 + 1e-9))
        assert np.all(d.in_S_star(x))
    outside = 1.01 * boundary_point_R(s.model, eta, d.t_max_used)
    assert not np.any(d.in_S_star(outside, fb))


@settings(max_examples=examples(10), deadline=None)
@given(systems(), angles, st.floats(0.1, 1.0), st.integers(0, 2**32 - 1))
def test_min_time_is_continuous(s, theta, frac, seed):
    """Continuity with an explicit modulus: for x on ∂R(t) and |dx| <= rho, |t*(x + dx) - t| <= ds(rho),
    where ds is the time after which e^{-A t} R(ds) holds a ball of radius rho (R(t + ds) =
    R(t) ⊕ e^{-A t} R(ds)); ds ~ sqrt(rho), so t* is Hölder-1/2 (and no better, on the curve)."""
    d = design(s.model)
    fb = MinMaxFeedback(s.model)
    t = min(frac * d.t_max, well_conditioned_T(s, 3.0))
    x = boundary_point_R(s.model, unit(theta), t)
    rng = np.random.default_rng(seed)
    for rel in (1e-3, 1e-6, 1e-9):
        rho = rel * np.linalg.norm(x)
        dx = rng.standard_normal(2)
        dx *= rho / np.linalg.norm(dx)
        t_new = float(fb.min_time(x + dx))
        # Upper bound from R(t + ds) ⊇ ball(x, rho); lower bound from the same argument at t_new.
        slack = rounding_slack(s, t, x) + 1e-12 * t  # x itself is on ∂R(t) only up to rounding
        assert t_new <= t + time_slack(s, t, rho) + slack
        assert t <= t_new + time_slack(s, t_new, rho) + slack


# ----------------------------------------------------------------------------
# X_0
# ----------------------------------------------------------------------------


@settings(max_examples=examples(25), deadline=None)
@given(systems(kinds=("unstable",)), st.integers(0, 2**32 - 1))
def test_X0_with_two_unstable_modes_is_R_infinity(s, seed):
    """All eigenvalues > 0: x in X_0 iff max_eta (eta.x - h_R(inf)(eta)) < 0 (tested 1e-3 away from ∂X_0)."""
    fb = MinMaxFeedback(s.model)
    rng = np.random.default_rng(seed)
    size = max_over_angles(lambda e: support_R(s.model, e, np.inf))[0]
    x = rng.uniform(-1.2 * size, 1.2 * size, (30, 2))
    eta = unit(np.linspace(0.0, 2 * np.pi, 1440, endpoint=False))
    excess = np.max(x @ eta.T - support_R(s.model, eta, np.inf), axis=1)
    clear = np.abs(excess) > 1e-3 * size
    assume(clear.any())
    np.testing.assert_array_equal(fb.in_X0(x)[clear], excess[clear] < 0)


@settings(max_examples=examples(25), deadline=None)
@given(systems(kinds=("saddle", "zero-unstable")), st.integers(0, 2**32 - 1))
def test_X0_with_one_unstable_mode_is_a_strip(s, seed):
    """One unstable mode lam_u: x in X_0 iff |w'x| < |w'B| v_max / lam_u, w the left eigenvector of lam_u
    (the mode's projection must stay within the reach of v_max); tested away from the strip's edges."""
    # lam is ascending: index 1 is the unstable one
    assert_X0_is_the_strip(s, 1, np.random.default_rng(seed).uniform(-3, 3, (40, 2)), 1e-6)


def assert_X0_is_the_strip(s, u: int, spread, edge: float) -> None:
    """States ``spread`` (k, n) times the strip's half-width of the one unstable mode ``u``: inside
    X_0 iff |w'x| < |w'B| v_max / lam_u, t* infinite outside (not tested within ``edge`` relative
    of the edges)."""
    fb = MinMaxFeedback(s.model)
    w = s.left_eigvec(u)
    half_width = abs(w @ s.B) * s.v_max / s.lam[u]
    x = spread * half_width / np.linalg.norm(w)
    ratio = np.abs(x @ w) / half_width
    clear = np.abs(ratio - 1) > edge
    np.testing.assert_array_equal(fb.in_X0(x)[clear], ratio[clear] < 1)
    assert np.all(np.isinf(fb.min_time(x[ratio > 1 + edge])))


@settings(max_examples=examples(15), deadline=None)
@given(systems(kinds=("stable", "zero-stable")), st.integers(0, 2**32 - 1))
def test_X0_without_unstable_modes_is_everything(s, seed):
    """No unstable mode: X_0 is the whole plane, every state has a finite min-max time."""
    fb = MinMaxFeedback(s.model)
    x = np.random.default_rng(seed).uniform(-5, 5, (20, 2)) * s.v_max / np.max(np.abs(s.lam))
    assert np.all(fb.in_X0(x))
    p = fb.plan(x)
    assert np.all(np.isfinite(p.t_go)) and np.all(np.abs(p.sign[np.any(x != 0, axis=1)]) == 1)


# ----------------------------------------------------------------------------
# Theorem 11 and the worst-case disturbances
# ----------------------------------------------------------------------------


def first_arc_under(s, fb, x0, disturbance, pieces: int = 12):
    """Continuous feedback f_u* along the first arc, exactly: u = sign * umax with a piecewise-constant d
    until the state reaches the switching curve (the surface M_{n-1} for n >= 3), located by bisection
    to 1e-13 T. Returns (time the curve is reached, largest t + t*(x(t)) at the piece ends and there, T).

    Off the curve f_u* is constant, so this is the exact closed loop; on the curve the feedback slides
    along it with equivalent control v = ±v_max (always feasible as dmax < umax), so the remaining
    time from there is exactly t*.
    """
    sign, _, T = plan_of(fb, x0)
    t, x, worst = 0.0, x0.copy(), T
    dt = T / pieces

    def on_first_arc(y):
        q = fb.plan(y)
        return float(q.sign) == sign and float(q.t_switch) > 0

    while True:
        d = disturbance(sign)
        x_next = propagate(s.A, s.B, x, sign * s.umax + d, dt)
        if on_first_arc(x_next):
            t, x = t + dt, x_next
            worst = max(worst, t + float(fb.min_time(x)))
            continue
        lo, hi = 0.0, dt  # the curve is reached within this piece
        while hi - lo > 1e-13 * T:
            mid = 0.5 * (lo + hi)
            if on_first_arc(propagate(s.A, s.B, x, sign * s.umax + d, mid)):
                lo = mid
            else:
                hi = mid
        x_hit = propagate(s.A, s.B, x, sign * s.umax + d, lo)
        return t + lo, max(worst, t + lo + float(fb.min_time(x_hit))), T


@settings(max_examples=examples(8), deadline=None)
@given(systems(), angles, st.floats(0.3, 0.95), st.integers(0, 2**32 - 1))
def test_theorem_11_no_disturbance_beats_the_worst_case(s, theta, scale, seed):
    """Theorem 11.1 from states in S*: under f_u* and f_d* the arrival time is t*(x0) (t + t*(x(t)) stays
    = t*(x0)); under random piecewise-constant disturbances it is never later: t + t*(x(t)) <= t*(x0)."""
    d = design(s.model)
    fb = MinMaxFeedback(s.model)
    t = min(d.t_max, well_conditioned_T(s, 3.0))
    x0 = scale * boundary_point_R(s.model, unit(theta), t)
    sign0, t1, T = plan_of(fb, x0)
    assume(t1 > 0.05 * T)  # a real first arc
    t_hit, worst, T = first_arc_under(s, fb, x0, lambda sign: -sign * s.dmax)
    assert t_hit == pytest.approx(t1, rel=1e-6)
    assert worst == pytest.approx(T, rel=1e-6)
    rng = np.random.default_rng(seed)
    for _ in range(2):
        _, worst, _ = first_arc_under(s, fb, x0, lambda sign: rng.uniform(-s.dmax, s.dmax))
        assert worst <= T * (1 + 1e-7)


def sampled_on_phase(s, fb, x0, dt: float, disturbance) -> tuple[float, float]:
    """Sampled implementation: every dt, re-plan from the state and switch inside the sample at the
    planned instant; d constant per sample. Ends when t_go < dt ("time-to-go below a sample"). Returns
    (arrival time t + t_go, largest t + t_go seen)."""
    t, x, worst = 0.0, x0.copy(), 0.0
    while True:
        sign, t_switch, t_go = plan_of(fb, x)
        worst = max(worst, t + t_go)
        if t_go < dt or t > 10 * worst:
            return t + t_go, worst
        d = disturbance(sign)
        cut = min(t_switch, dt)
        x = propagate_piecewise(s.A, s.B, x, [0.0, cut, dt], [sign * s.umax + d, -sign * s.umax + d])
        t += dt


def test_theorem_11_sampled_on_phase_on_the_paper_example(paper):
    """The sampled controller of docs/theory.md sections 5-6 (re-plan every sample, switch inside the
    sample at the planned instant) on the paper's example with 200 µs samples: under random disturbances
    the first on-phase ends no later than the min-max time 0.4003 s plus a small slack (two samples
    plus 0.5 %: samples overshoot the switching curve by O(dmax dt), where t* is only square-root
    continuous)."""
    model, _, fb = paper
    T = float(fb.min_time(X0_PAPER))
    dt = 200e-6  # s
    rng = np.random.default_rng(7)
    for dist in (lambda sg: rng.uniform(-model.dmax, model.dmax), lambda sg: model.dmax * rng.choice([-1, 1])):
        arrival, _ = sampled_on_phase(_paper_system(model), fb, X0_PAPER, dt, dist)
        assert arrival <= T * 1.005 + 2 * dt


def _paper_system(model):
    return make_system(model.lam, np.eye(2), [1.0, 1.0], model.umax, model.dmax, {"alpha": 0.1})


@settings(max_examples=examples(15), deadline=None)
@given(systems())
@example(make_system(lam=[2.25, 2.3046875], V=[[0.7922858596771786, 0.5533838014899721],
                                               [0.6101500770757914, 0.832926388253192]],
                     b_tilde=[-1.0, -1.625], umax=1.0, dmax=0.5, region={"alpha": 3.72105021272595e-05}))
def test_worst_off_phase_ends_on_the_boundary_of_S_star(s):
    """Design.worst_off_disturbance from the origin with u = 0, integrated exactly between its
    switching instants for t_contact, ends on ∂R(t_reach) at its touching point: t*(x) = t_reach (1e-6),
    the end state counts as inside S*. Ideal, uncapped design: t_contact = t_off*(0), t_reach = t_max."""
    d = design(s.model)
    if d.t_off is None:
        np.testing.assert_array_equal(d.worst_off_disturbance(np.array([0.0, 1.0])), [0.0, 0.0])
        return
    if d.t_max_used == d.t_max:
        assert d.t_contact == d.t_off_ideal and d.t_reach == d.t_max
    fb = MinMaxFeedback(s.model)
    values = d.worst_off_disturbance(np.linspace(0.0, d.t_contact, 101))
    assert np.all(np.abs(values) == s.dmax)
    x_end = off_phase_end(d, d.t_contact)
    assert float(fb.min_time(x_end)) == pytest.approx(d.t_reach, rel=1e-6)
    assert bool(d.in_S_star(x_end, fb))
    eta = d.eta_contact / np.linalg.norm(d.eta_contact)
    np.testing.assert_allclose(x_end, boundary_point_AD(s.model, eta, d.t_contact),
                               rtol=0, atol=1e-9 * np.linalg.norm(x_end))


def test_worst_off_phase_end_is_in_S_star():
    """The state the worst-case off-phase drives onto ∂S* counts as inside S* (S* is closed)."""
    model = AxisModel.build([[1.0, 0.0], [0.0, 10.0]], [1.0, 1.0], 1.0, 0.7, alpha=0.03)
    d = design(model)
    x = off_phase_end(d, d.t_off_ideal)
    assert float(MinMaxFeedback(model).min_time(x)) == pytest.approx(d.t_max, rel=1e-9)
    assert bool(d.in_S_star(x))


def test_worst_off_phase_end_stays_recoverable_when_W_exceeds_the_X0_strip():
    """The worst-case off-phase end must stay in X_0 with t* = t_max (theory), or the design must refuse."""
    model = AxisModel.build([[0.0, 0.0], [0.0, 4.0]], [1.0, 1.0], 1.0, 0.8, alpha=3.0)
    d = design(model)
    assert d.t_max * 4.0 > 25 and d.t_max_used == pytest.approx(25 / 4.0)  # S* used keeps clear of ∂X_0
    fb = MinMaxFeedback(model)
    x = off_phase_end(d, d.t_contact)
    assert bool(fb.in_X0(x))
    assert float(fb.min_time(x)) == pytest.approx(d.t_reach, rel=1e-6)
