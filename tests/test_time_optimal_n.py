"""Tests for policies.time_optimal on axes of order 3 and 4: plans, min-max time, X_0, Theorem 11.

References: exact integration with the matrix exponential (conftest.py), linear programming on a
time grid for the minimum time (conftest.lp_min_time), the left eigenvectors of A for X_0.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, example, given, settings
from hypothesis import strategies as st
from scipy.linalg import expm

from conftest import (
    arc_integral,
    examples,
    krylov_frame,
    lp_min_time,
    make_system,
    plan_state_n,
    propagate,
    propagate_piecewise,
    quadrotor_axis,
    run_plan_n,
    sign_changes,
    sphere_max_reference,
    systems_n,
)
from policies import _kernels_n
from policies.model import AxisModel
from policies.sets import boundary_point_R, support_R
from policies.time_optimal import MinMaxFeedback, Plan, PlanTable
from test_time_optimal import assert_X0_is_the_strip, fast_time, first_arc_under, well_conditioned_T


def lands(A, B, x, v_max, p, k=None) -> float:
    """|x(t_go)| after the plan, relative to the size of the state and of the arcs, over the growth
    e^{lam_max+ t_go} that forward integration gives rounding errors."""
    sign, sw, t_go = (p.sign, p.switches, p.t_go) if k is None else (p.sign[k], p.switches[k], p.t_go[k])
    end = run_plan_n(A, B, x, v_max, float(sign), list(sw), float(t_go))
    lam_max = max(float(np.max(np.linalg.eigvals(A).real)), 0.0)
    size = np.linalg.norm(x) + v_max * float(t_go)
    return float(np.linalg.norm(end) / (size * np.exp(lam_max * float(t_go))))


# ----------------------------------------------------------------------------
# Plans rebuild their states
# ----------------------------------------------------------------------------


@settings(max_examples=examples(30), deadline=None)
@given(st.sampled_from([3, 4]).flatmap(lambda n: st.tuples(systems_n(n), st.sampled_from([-1.0, 1.0]),
                                                           st.floats(0.1, 4.0),
                                                           st.lists(st.floats(0.05, 0.95), min_size=n - 1,
                                                                    max_size=n - 1))))
def test_plan_recovers_the_bang_bang_control_that_reaches_the_origin(case):
    """x built backwards from the origin by a plan with n - 1 switches (arcs at least 5 % of T apart):
    the plan of x is that plan, sign exact, t_go and the switches to 1e-9 of T or, where the times are
    ill-conditioned (short plans of close eigenvalues), to the rounding of x over the smallest
    singular value of d x / d(times) (columns +-2 v_max e^{-A t_j} B and v_max e^{-A T} B)."""
    s, sign, rel, fracs = case
    n = s.model.n
    T = well_conditioned_T(s, rel)
    switches = np.sort(fracs) * T
    assume(np.min(np.diff(np.concatenate([[0.0], switches, [T]]))) >= 0.05 * T)
    x = plan_state_n(s.A, s.B, s.v_max, sign, switches, T)
    cols = [2 * s.v_max * expm(-s.A * tj) @ s.B for tj in switches] + [s.v_max * expm(-s.A * T) @ s.B]
    terms = s.v_max * sum(np.linalg.norm(arc_integral(s.A, s.B, a, b))
                          for a, b in zip([0.0, *switches], [*switches, T]))
    tol = max(1e-9 * T, 1e-15 * terms / np.linalg.svd(np.column_stack(cols), compute_uv=False)[-1])
    p = MinMaxFeedback(s.model).plan(x)
    assert float(p.sign) == sign
    assert float(p.t_go) == pytest.approx(T, abs=tol)
    np.testing.assert_allclose(p.switches, switches, rtol=0, atol=max(tol, 1e-7 * T))
    assert float(p.t_switch) == float(p.switches[0])


@settings(max_examples=examples(25), deadline=None)
@given(st.sampled_from([3, 4]).flatmap(systems_n), st.integers(0, 2**32 - 1), st.floats(0.1, 3.0))
def test_plans_of_random_states_reach_the_origin(s, seed, rel):
    """Random states (scaled boundary points of R(rel / max|lam|), some outside X_0 when it is
    bounded): inside X_0 the plan has at most n - 1 ordered switches in [0, t_go] and, integrated
    exactly forward from x, ends at the origin (1e-9 relative, over the growth of unstable modes);
    outside X_0: sign 0, t_go inf, f_u 0. The feedback laws agree with the plan."""
    fb = MinMaxFeedback(s.model)
    n = s.model.n
    rng = np.random.default_rng(seed)
    eta = rng.standard_normal((8, n))
    eta /= np.linalg.norm(eta, axis=1, keepdims=True)
    x = boundary_point_R(s.model, eta, well_conditioned_T(s, rel)) * rng.uniform(0.0, 1.5, 8)[:, None]
    p = fb.plan(x)
    inside = fb.in_X0(x)
    assert p.switches.shape == (8, n - 1)
    np.testing.assert_array_equal(p.sign, fb.sign(x))
    np.testing.assert_array_equal(fb.f_u(x), s.umax * p.sign)
    np.testing.assert_array_equal(fb.f_d(x), -s.dmax * p.sign)
    assert np.all(p.sign[~inside] == 0) and np.all(np.isinf(p.t_go[~inside]))
    for k in np.flatnonzero(inside):
        assert abs(p.sign[k]) == 1.0
        assert 0.0 <= p.switches[k, 0] and np.all(np.diff(p.switches[k]) >= 0)
        assert p.switches[k, -1] <= p.t_go[k] < np.inf
        assert lands(s.A, s.B, x[k], s.v_max, p, k) <= 1e-9


def test_quadrotor_plans_reach_the_origin():
    """The quadrotor axis with actuator lag: random states of W (and far ones: 100 m away the plan
    lasts more than 10 s) are brought to the origin by their plans (exact forward integration)."""
    m = quadrotor_axis()
    fb = MinMaxFeedback(m)
    rng = np.random.default_rng(3)
    x = np.concatenate([rng.uniform(-1, 1, (20, 3)) * [1.0, 1.5, 20.0], [[100.0, 0.0, 0.0], [-5.0, 4.0, -3.0]]])
    p = fb.plan(x)
    assert np.all(fb.in_X0(x)) and np.all(np.isfinite(p.t_go))
    assert p.t_go[20] > 10.0
    for k in range(x.shape[0]):
        assert lands(m.A, m.B, x[k], m.v_max, p, k) <= 1e-9


# ----------------------------------------------------------------------------
# The min-max time is the minimum time: linear programming on a grid
# ----------------------------------------------------------------------------

LP_STEPS = 200


def assert_lp_agrees(model, x, t_go):
    """T <= T_LP <= T + one grid step (the LP's piecewise-constant inputs are admissible, so its
    minimum is at least the true one, and one step more always suffices), 1e-6 relative slack for
    the LP's residual tolerance (1e-12 of the scaled equations: conftest.lp_feasible)."""
    T_lp = lp_min_time(model.A, model.B, model.v_max, x, 0.9 * t_go, 1.1 * t_go + 1e-9, LP_STEPS)
    assert t_go * (1 - 1e-6) <= T_lp <= t_go + T_lp / LP_STEPS


@settings(max_examples=examples(12), deadline=None)
@given(st.sampled_from([3, 3, 4]).flatmap(systems_n), st.integers(0, 2**32 - 1), st.floats(0.2, 2.0))
@example(make_system([-3.0, -2.0, -1.5, -1.0], np.eye(4), [-1.0] * 4, 1.0, 0.5, {"alpha": 1.0}), 0, 1.0)
@example(make_system([-3.0, -2.0, -1.5, -1.0], [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0.7 / 1.49**0.5],
                                               [0, 0, 0, 1 / 1.49**0.5]], [-1.0] * 4, 1.0, 0.5,
                     {"alpha": 1.0}), 0, 0.25)
def test_min_time_equals_the_linear_programming_minimum(s, seed, rel):
    """t_go of a random state of X_0 equals the minimum time found by linear programming on a
    200-step grid (within one step), for third- and fourth-order axes, unstable ones included."""
    fb = MinMaxFeedback(s.model)
    rng = np.random.default_rng(seed)
    eta = rng.standard_normal(s.model.n)
    x = 0.9 * boundary_point_R(s.model, eta / np.linalg.norm(eta), well_conditioned_T(s, rel))
    t_go = float(fb.min_time(x))
    assert np.isfinite(t_go)
    assert_lp_agrees(s.model, x, t_go)


def test_quadrotor_min_time_equals_the_linear_programming_minimum():
    """Three states of the quadrotor axis: t_go is the LP minimum time (within a grid step)."""
    m = quadrotor_axis()
    fb = MinMaxFeedback(m)
    for x in ([0.5, -0.3, 1.0], [-0.8, 1.2, -10.0], [0.05, 0.0, 0.0]):
        assert_lp_agrees(m, np.array(x), float(fb.min_time(np.array(x))))


# ----------------------------------------------------------------------------
# Min-max time and the sets R(t)
# ----------------------------------------------------------------------------


@settings(max_examples=examples(20), deadline=None)
@given(st.sampled_from([3, 4]).flatmap(systems_n), st.integers(0, 2**32 - 1), st.floats(0.1, 2.0))
def test_min_time_of_boundary_points_is_their_horizon(s, seed, rel):
    """t*(boundary_point_R(eta, t)) = t (1e-7 when the switching function has n - 1 zeros well inside
    (0, t); else 1e-5: fewer switches, t* only square-root conditioned); 0.999 x needs less, 1.001 x
    more."""
    fb = MinMaxFeedback(s.model)
    eta = np.random.default_rng(seed).standard_normal(s.model.n)
    eta /= np.linalg.norm(eta)
    t = well_conditioned_T(s, rel)
    x = boundary_point_R(s.model, eta, t)
    zeros = sign_changes(s.g(eta), 0.0, t, num=2001)
    inner = len(zeros) == s.model.n - 1 and 1e-3 * t < zeros[0] and zeros[-1] < (1 - 1e-3) * t
    assert float(fb.min_time(x)) == pytest.approx(t, rel=1e-7 if inner else 1e-5)
    assert float(fb.min_time(0.999 * x)) < t < float(fb.min_time(1.001 * x))


# ----------------------------------------------------------------------------
# X_0
# ----------------------------------------------------------------------------


@settings(max_examples=examples(15), deadline=None)
@given(systems_n(3, kinds=("mixed", "zero-stable", "stable")), st.integers(0, 2**32 - 1))
def test_X0_is_given_by_the_unstable_modes(s, seed):
    """With at most two unstable modes the test is the n = 2 one on them: one unstable mode lam_u:
    x in X_0 iff |w'x| < |w'B| v_max / lam_u (w its left eigenvector); none: everything. Tested away
    from the edge."""
    fb = MinMaxFeedback(s.model)
    unstable = np.flatnonzero(s.lam > 0)
    assume(unstable.size <= 1)
    rng = np.random.default_rng(seed)
    x = rng.uniform(-2, 2, (30, 3)) * s.v_max * fast_time(s)
    if unstable.size == 0:
        assert np.all(fb.in_X0(x))
        assert np.all(np.isfinite(fb.min_time(x)))
        return
    assert_X0_is_the_strip(s, int(unstable[0]), rng.uniform(-2, 2, (30, 3)), 1e-3)


# Kept counterexample of the exploring profile: three close unstable modes (2.16, 2.53, 2.81 1/s)
# make X_0 thin (widths 0.84, 0.096, 0.0047 along the Krylov directions of B), and the reference
# search over plain directions missed where two states leave it (by 14 % and 25 % of the inradius):
# it called them inside while the planner (rightly) found them outside.
_THIN_X0 = dict(lam=[2.1649377834596932, 2.532805368673624, 2.814337015677781],
                V=[[1.0, -0.26384147516827866, 0.0], [6.999999999999998e-10, 0.9645660557893517, 0.01409840662537044],
                   [0.0, 0.0, 0.9999006125263779]],
                b_tilde=[-1.0274392871286624, -0.7, -1.9], umax=1.682599098170162, dmax=0.6652904960127352,
                region={"alpha": 0.0003637171322184899})


@settings(max_examples=examples(10), deadline=None)
@given(systems_n(3, kinds=("unstable",)), st.integers(0, 2**32 - 1))
@example(make_system(**_THIN_X0), 0)
def test_X0_with_three_unstable_modes_is_R_infinity(s, seed):
    """All eigenvalues > 0: x in X_0 iff max_eta (eta.x - h_R(inf)(eta)) < 0. The excess is taken over
    2000 directions and, where that does not already show x outside, refined by the independent
    sphere search over plain directions and over the frame of R(inf)'s Krylov directions
    (krylov_frame: a thin X_0 hides its peak from plain directions); tested 1e-2 of the inradius
    away from the edge."""
    fb = MinMaxFeedback(s.model)
    K = krylov_frame(s.model, np.inf)

    def framed(mu):
        e = mu @ K
        return e / np.linalg.norm(e, axis=-1, keepdims=True)

    rng = np.random.default_rng(seed)
    eta = rng.standard_normal((2000, 3))
    eta /= np.linalg.norm(eta, axis=1, keepdims=True)
    h = support_R(s.model, eta, np.inf)
    size = np.min(h)
    x = rng.standard_normal((12, 3))
    x *= rng.uniform(0.4, 3.0, (12, 1)) * size / np.linalg.norm(x, axis=1, keepdims=True)
    excess = np.max(x @ eta.T - h, axis=1)
    for k in np.flatnonzero(excess <= 1e-2 * size):
        def gap(e):
            return e @ x[k] - support_R(s.model, e, np.inf)

        excess[k] = max(sphere_max_reference(gap, 3, count=2000, starts=3)[0],
                        sphere_max_reference(lambda mu: gap(framed(mu)), 3, count=2000, starts=3)[0])
    clear = np.abs(excess) > 1e-2 * size
    assume(clear.sum() >= 4)
    np.testing.assert_array_equal(fb.in_X0(x)[clear], excess[clear] < 0)


# ----------------------------------------------------------------------------
# Theorem 11 with the sampled re-planning controller
# ----------------------------------------------------------------------------


def sampled_on_phase(s, fb, x0, dt: float, disturbance, near: float = 1.0):
    """Re-plan every dt from the sampled state (warm-started from the previous plan advanced by dt)
    and switch inside the sample at the planned instants; ``disturbance(control_sign)`` gives d on
    each piece of the sample. Ends when t_go < near * dt. Returns (arrival time t + t_go, largest and
    smallest t + t_go seen)."""
    t, x, worst, best = 0.0, x0.copy(), 0.0, np.inf
    start = None
    while True:
        p = fb.plan(x, start)
        t_go = float(p.t_go)
        worst, best = max(worst, t + t_go), min(best, t + t_go)
        if t_go < near * dt or t > 3 * worst:
            return t + t_go, worst, best
        cuts = [c for c in p.switches if 0.0 < c < dt]
        edges = [0.0, *cuts, dt]
        signs = [float(p.control_sign(np.array(0.5 * (a + b)))) for a, b in zip(edges[:-1], edges[1:])]
        inputs = [sg * s.umax + disturbance(sg) for sg in signs]
        x = propagate_piecewise(s.A, s.B, x, edges, inputs)
        start = p.advance(dt)
        t += dt


@settings(max_examples=examples(8), deadline=None)
@given(st.sampled_from([3, 4]).flatmap(systems_n), st.integers(0, 2**32 - 1), st.floats(0.3, 0.95))
def test_theorem_11_no_disturbance_beats_the_worst_case(s, seed, scale):
    """Theorem 11.1 along the first arc (exact continuous closed loop), orders 3 and 4: under f_u* and
    f_d* the first arc ends at the plan's first switch and t + t*(x(t)) stays t*(x0) (1e-6); under
    random piecewise-constant disturbances it never exceeds t*(x0) (1e-7)."""
    fb = MinMaxFeedback(s.model)
    rng = np.random.default_rng(seed)
    eta = rng.standard_normal(s.model.n)
    x0 = scale * boundary_point_R(s.model, eta / np.linalg.norm(eta), well_conditioned_T(s, 3.0))
    p = fb.plan(x0)
    assume(np.isfinite(p.t_go) and float(p.t_switch) > 0.05 * float(p.t_go))
    t_hit, worst, T = first_arc_under(s, fb, x0, lambda sign: -sign * s.dmax)
    assert t_hit == pytest.approx(float(p.t_switch), rel=1e-6)
    assert worst == pytest.approx(T, rel=1e-6)
    for _ in range(2):
        _, worst, _ = first_arc_under(s, fb, x0, lambda sign: rng.uniform(-s.dmax, s.dmax))
        assert worst <= T * (1 + 1e-7)


# Kept counterexample of the exploring profile: at sample 943 of 1000, on the last arc, rounding
# moved the state off M_1 and the plan gained a wiggle of two switches 2.4e-5 s apart at its end:
# t + t_go jumped by 4.9e-5 s, 1.1e-4 of T (dmax / umax = 0.5).
_WIGGLE = dict(lam=[-4.312438190621226, -1.5546594960190183, 0.0],
               V=[[0.9827273875912755, 0.0, 0.0], [0.0, 0.9094310719533126, -0.18788790418989598],
                  [-0.18505913022065903, -0.41585469261010943, 0.9821904781961229]],
               b_tilde=[-2.0, -1.885213910924529, 1.9], umax=2.309421610137634, dmax=1.154710805068817,
               region={"alpha": 0.5})


@settings(max_examples=examples(4), deadline=None)
@given(systems_n(3), st.integers(0, 2**32 - 1), st.floats(0.5, 0.95))
@example(make_system(**_WIGGLE), 0, 0.8472768493542808)
def test_theorem_11_sampled_on_phase(s, seed, scale):
    """The sampled re-planning controller (1000 samples per on-phase) from a state of R(t) with two
    real switches. Worst case f_d* = -dmax sign(f_v*), switching with u inside each sample: the
    on-phase takes the min-max time T to within one sample (t + t_go stays T to 1e-3: rounding moves
    the state off the lower switching surfaces, where t* is only Hoelder-1/2 (M_2) and -1/3 (M_1),
    by ~1e-16 per sample of the state's size, and an offset delta from M_1 costs about delta^(1/3);
    seen: 1e-5, and 1.1e-4 once, _WIGGLE). Random disturbances, constant per sample: the state comes within 10 samples
    of the origin by 1.05 T. (Sampled, the switches planned for the worst case overshoot the surface
    when d is weaker, and on the far side t* is larger by about the square root of the overshoot:
    1 % late at 1600 samples, 3 % at 400 were seen; t_go may then hover at a few samples, so the
    arrival test must be coarser than one sample for n >= 3.)"""
    fb = MinMaxFeedback(s.model)
    rng = np.random.default_rng(seed)
    eta = rng.standard_normal(3)
    x0 = scale * boundary_point_R(s.model, eta / np.linalg.norm(eta), well_conditioned_T(s, 2.0))
    p = fb.plan(x0)
    T = float(p.t_go)
    assume(np.isfinite(T) and np.min(np.diff(np.concatenate([[0.0], p.switches, [T]]))) > 0.05 * T)
    dt = T / 1000
    arrival, worst, best = sampled_on_phase(s, fb, x0, dt, lambda sg: -sg * s.dmax)
    assert arrival == pytest.approx(T, abs=dt)
    assert worst == pytest.approx(T, abs=dt) and best == pytest.approx(T, abs=dt)
    arrival, _, _ = sampled_on_phase(s, fb, x0, dt, lambda sg: rng.uniform(-s.dmax, s.dmax), near=10.0)
    assert arrival <= 1.05 * T + 10 * dt


def test_theorem_11_on_the_quadrotor_axis():
    """The quadrotor axis from x0 = (0.8 m, -0.5 m/s, 2 m/s^2), 1 ms samples: the worst case takes T
    (to 1e-4, see above); along the first arc (exact closed loop) bounded random gusts never make
    t + t* exceed T."""
    m = quadrotor_axis()
    s = make_system(m.lam, m.P, np.ones(3), m.umax, m.dmax, {"scales": [1.0, 1.5, 20.0]})
    fb = MinMaxFeedback(s.model)
    x0 = np.array([0.8, -0.5, 2.0])
    T = float(fb.min_time(x0))
    arrival, worst, _ = sampled_on_phase(s, fb, x0, 1e-3, lambda sg: -sg * s.dmax)
    assert arrival == pytest.approx(T, rel=1e-4) and worst == pytest.approx(T, rel=1e-4)
    rng = np.random.default_rng(11)
    for dist in (lambda sg: rng.uniform(-s.dmax, s.dmax), lambda sg: s.dmax * rng.choice([-1.0, 1.0])):
        _, worst, _ = first_arc_under(s, fb, x0, dist)
        assert worst <= T * (1 + 1e-7)


# ----------------------------------------------------------------------------
# Warm starts, Plan arrays, PlanTable
# ----------------------------------------------------------------------------


_NEAR_FACE = dict(lam=[-0.25, 0.96875, 2.75, 4.125], V=np.eye(4), b_tilde=[-1.0] * 4, umax=1.0, dmax=0.5,
                  region={"alpha": 1.0})
"""Kept counterexample: from a perturbed start Newton found a last arc of 3.6e-7 ``T`` where the
plan has none (and ``T`` 7e-7 of itself too long); near such a face the plan is planned cold
(``policies._kernels_n._WARM_SHORTEST``)."""


@settings(max_examples=examples(15), deadline=None)
@given(st.sampled_from([3, 4]).flatmap(systems_n), st.integers(0, 2**32 - 1))
@example(make_system(**_NEAR_FACE), 0)
def test_warm_start_gives_the_cold_plan(s, seed):
    """Along the worst-case trajectory the advanced previous plan, a perturbed one, one of the wrong
    sign and garbage all give the cold plan (a start changes speed, never the plan)."""
    fb = MinMaxFeedback(s.model)
    n = s.model.n
    rng = np.random.default_rng(seed)
    eta = rng.standard_normal((6, n))
    eta /= np.linalg.norm(eta, axis=1, keepdims=True)
    x = 0.8 * boundary_point_R(s.model, eta, well_conditioned_T(s, 1.5))
    cold = fb.plan(x)
    assume(np.all(np.isfinite(cold.t_go)))
    dt = 0.1 * float(np.min(cold.t_go))
    x1 = np.array([_advance_state(s, x[k], cold, k, dt) for k in range(6)])
    ref = fb.plan(x1)
    adv = cold.advance(dt)
    starts = [adv, Plan(adv.sign, adv.t_switch * 1.01, adv.t_go * 1.02, adv.switches * 1.01),
              Plan(-adv.sign, adv.t_switch, adv.t_go, adv.switches),
              Plan(adv.sign, np.full(6, 1e3), np.full(6, 2e3), np.full((6, n - 1), 1e3))]
    for start in starts:
        p = fb.plan(x1, start)
        np.testing.assert_array_equal(p.sign, ref.sign)
        np.testing.assert_allclose(p.t_go, ref.t_go, rtol=1e-9)
        np.testing.assert_allclose(p.switches, ref.switches, rtol=0, atol=1e-7 * np.max(ref.t_go))
    np.testing.assert_allclose(ref.t_go, cold.t_go - dt, rtol=1e-8)  # the worst case keeps t + t_go


def _advance_state(s, x, plan: Plan, k: int, dt: float) -> np.ndarray:
    """The exact state dt after x under the plan k with v = ±v_max (the worst-case disturbance)."""
    cuts = [c for c in plan.switches[k] if c < dt]
    edges = [0.0, *cuts, dt]
    return propagate_piecewise(s.A, s.B, x, edges, [plan.sign[k] * s.v_max * (-1) ** j for j in range(len(edges) - 1)])


def test_plan_advance_and_control_sign():
    """Plan.advance drops the passed switches and flips the sign for each; control_sign counts the
    switches passed; a finished plan has sign 0 and t_go 0; a single (n = 2) switch is the default."""
    p = Plan(np.array([1.0, -1.0]), np.array([0.2, 0.1]), np.array([1.0, 0.5]),
             np.array([[0.2, 0.6], [0.1, 0.5]]))
    np.testing.assert_array_equal(p.control_sign(np.array([[0.1, 0.05], [0.3, 0.2], [0.7, 0.45], [1.1, 0.6]])),
                                  [[1, -1], [-1, 1], [1, 1], [0, 0]])
    a = p.advance(0.3)
    np.testing.assert_array_equal(a.sign, [-1.0, 1.0])
    np.testing.assert_allclose(a.switches, [[0.3, 0.7], [0.2, 0.2]])
    np.testing.assert_allclose(a.t_go, [0.7, 0.2])
    np.testing.assert_array_equal(a.t_switch, a.switches[:, 0])
    tau = np.array([0.05, 0.25, 0.5])
    np.testing.assert_array_equal(a.control_sign(tau[:, None]), p.control_sign(tau[:, None] + 0.3))
    done = p.advance(2.0)
    np.testing.assert_array_equal(done.sign, [0.0, 0.0])
    np.testing.assert_array_equal(done.t_go, [0.0, 0.0])
    two = Plan(np.array(1.0), np.array(0.2), np.array(0.5))
    assert two.switches.shape == (1,)


def test_plan_table_mixes_orders():
    """A PlanTable of order 2, 3 and 4 models plans each state as its own MinMaxFeedback does (states
    padded to 4 columns; switches padded with t_go)."""
    models = [AxisModel.build([[0.0, 1.0], [0.0, -0.4]], [0.0, 1.0], 4.0, 1.5, scales=[1.0, 1.5]),
              quadrotor_axis(),
              AxisModel.build(np.diag([-3.0, -1.0, 0.5, 2.0]), np.ones(4), 2.0, 0.5, alpha=0.05)]
    fbs = [MinMaxFeedback(m) for m in models]
    table = PlanTable(fbs)
    rng = np.random.default_rng(2)
    k = 600
    model = rng.integers(0, 3, k)
    x = rng.uniform(-1, 1, (k, 4)) * 0.2
    p = table.plan(model, x)
    assert p.switches.shape == (k, 3)
    for m, fb in enumerate(fbs):
        rows = np.flatnonzero(model == m)
        n = models[m].n
        q = fb.plan(x[rows, :n])
        np.testing.assert_array_equal(p.sign[rows], q.sign)
        np.testing.assert_array_equal(p.t_go[rows], q.t_go)
        np.testing.assert_array_equal(p.switches[rows, : n - 1], q.switches)
        pad = p.switches[rows, n - 1:]
        finite = np.isfinite(q.t_go) & (q.sign != 0)
        np.testing.assert_array_equal(pad[finite], np.broadcast_to(q.t_go[finite, None], pad[finite].shape))
    empty = table.plan(np.zeros(0, dtype=np.int64), np.zeros((0, 4)))  # a tick with nothing to plan
    assert empty.sign.shape == empty.t_go.shape == (0,) and empty.switches.shape == (0, 3)
    assert fbs[1].plan(np.zeros((0, 3))).switches.shape == (0, 2)


def test_threaded_plans_equal_one_thread():
    """The threaded build of the order-n kernel gives the same plans as the one-thread build."""
    m = quadrotor_axis()
    table = PlanTable([MinMaxFeedback(m)])
    rng = np.random.default_rng(4)
    k = 3000
    x = rng.uniform(-1, 1, (k, 3)) * [1.0, 1.5, 20.0]
    outs = []
    for kernel in (_kernels_n._plan_n_serial, _kernels_n._plan_n_parallel):
        out = [np.empty(k), np.empty((k, 3)), np.empty(k, dtype=np.int64)]
        kernel(x, np.zeros(k, dtype=np.int64), table._Zn, table._lam, table.orders, np.zeros(k, dtype=np.bool_),
               np.zeros(k), np.zeros((k, 3)), *out)
        outs.append(out)
    for a, b in zip(*outs):
        np.testing.assert_array_equal(a, b)
    assert _kernels_n._plan_n_parallel.targetoptions.get("parallel")
    assert _kernels_n._plan_n_serial.py_func.__qualname__ != _kernels_n._plan_n_parallel.py_func.__qualname__


def test_origin_and_single_states():
    """The origin plans to (0, 0, 0); a state of shape (3,) gives scalar arrays and switches (2,)."""
    fb = MinMaxFeedback(quadrotor_axis())
    p = fb.plan(np.zeros(3))
    assert float(p.sign) == 0.0 and float(p.t_go) == 0.0 and p.switches.shape == (2,)
    assert bool(fb.in_X0(np.zeros(3))) and float(fb.f_u(np.zeros(3))) == 0.0
    q = fb.plan(np.array([[[0.3, 0.1, 0.0]]]))
    assert q.t_go.shape == (1, 1) and q.switches.shape == (1, 1, 2)


def test_single_arc_states_of_the_curve():
    """switching_curve (M_1: one arc) for n = 3: its points are reached by the single arc in time s
    (exact forward arc), and their plans have that sign and t_go = s (1e-6: square-root conditioned)."""
    fb = MinMaxFeedback(quadrotor_axis())
    m = fb.model
    pts = fb.switching_curve(0.5, 6)
    s = np.linspace(0.0, 0.5, 6)[1:]
    for part, arc in ((pts[6:], -1.0), (pts[:5][::-1], 1.0)):
        p = fb.plan(part)
        np.testing.assert_allclose(p.t_go, s, rtol=1e-6)
        np.testing.assert_array_equal(p.control_sign(0.5 * s), np.full(5, arc))
        for x, si in zip(part, s):
            assert np.linalg.norm(propagate(m.A, m.B, x, arc * m.v_max, si)) <= 1e-9 * np.linalg.norm(x)
