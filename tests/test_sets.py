"""Tests for policies.sets: support functions, boundary points, t_max, t_off, margins.

Reference values come from the definitions of docs/theory.md section 2, computed independently
(adaptive quadrature of ``|eta' e^{-A tau} B|`` with the zeros as breakpoints, the matrix
exponential, a dense+refined search over directions: see conftest.py), or from the
paper's Section VI.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from scipy.integrate import quad
from scipy.linalg import expm

from conftest import (
    arc_integral,
    examples,
    make_system,
    max_over_angles,
    propagate,
    quad_abs,
    sign_changes,
    systems,
    unit,
)
from policies.model import AxisModel, ModelError
from policies.sets import (
    Sampling,
    abs_exp_integral,
    boundary_point_AD,
    boundary_point_R,
    design,
    max_over_directions,
    support_AD,
    support_R,
)

PAPER = dict(A=[[1.0, 0.0], [0.0, 10.0]], B=[1.0, 1.0], umax=1.0, dmax=0.2, alpha=0.1)
angles = st.floats(0.0, np.pi)


@pytest.fixture(scope="module")
def paper():
    model = AxisModel.build(**PAPER)
    return model, design(model)


def horizon(system, rel: float) -> float:
    """A horizon ``rel`` times the fastest time constant (s)."""
    return rel / np.max(np.abs(system.lam))


# ----------------------------------------------------------------------------
# Paper, Section VI
# ----------------------------------------------------------------------------


def test_paper_t_max(paper):
    """Section VI: t_max = 0.1114 s (eq. 12)."""
    _, d = paper
    assert round(d.t_max, 4) == 0.1114


def test_paper_t_off(paper):
    """Section VI: t_off*(0) = 0.0749 s (eq. 14); feedback is needed (A is anti-Hurwitz)."""
    _, d = paper
    assert round(d.t_off_ideal, 4) == 0.0749
    assert d.feedback_needed
    assert d.t_off == d.t_off_ideal and d.t_max_used == d.t_max  # ideal feedback: no margins
    assert d.summary()["t_off"] == d.t_off_ideal
    assert d.summary()["t_max"] == d.t_max


# ----------------------------------------------------------------------------
# abs_exp_integral
# ----------------------------------------------------------------------------

rates = st.one_of(st.just(0.0), st.floats(-4.0, -0.05), st.floats(0.05, 4.0))
coeffs = st.floats(0.2, 3.0).flatmap(lambda m: st.sampled_from([-m, m]))


@settings(max_examples=examples(40), deadline=None)
@given(coeffs, coeffs, rates, rates, st.floats(0.01, 3.0))
def test_abs_exp_integral_matches_quadrature(c1, c2, r1, r2, t):
    """J_i = int_0^t sign(g) e^{-r_i tau} dtau and sum c_i J_i = int_0^t |g| (g = sum c_i e^{-r_i tau})."""
    if abs(r1 - r2) < 0.05:
        r2 = r1 + 0.5
    c, r = np.array([c1, c2]), np.array([r1, r2])

    def g(tau):
        return np.exp(-np.multiply.outer(tau, r)) @ c

    J = abs_exp_integral(c, r, t)
    edges = [0.0, *sign_changes(g, 0.0, t), t]
    for i in range(2):
        ref = sum(
            np.sign(float(g(0.5 * (a + b)))) * quad(lambda s: np.exp(-r[i] * s), a, b, epsrel=1e-14)[0]
            for a, b in zip(edges[:-1], edges[1:])
        )
        assert J[i] == pytest.approx(ref, rel=1e-10, abs=1e-14 * t)
    assert float(c @ J) == pytest.approx(quad_abs(g, t), rel=1e-10)


def test_abs_exp_integral_is_vectorised_and_zero_at_t0():
    """Rows of c are independent; t = 0 gives zeros of the same shape."""
    c = np.array([[1.0, -2.0], [0.5, 0.5], [-1.0, 3.0]])
    r = np.array([-1.0, 2.0])
    J = abs_exp_integral(c, r, 0.7)
    assert J.shape == (3, 2)
    for k in range(3):
        np.testing.assert_allclose(J[k], abs_exp_integral(c[k], r, 0.7), rtol=1e-15)
    np.testing.assert_array_equal(abs_exp_integral(c, r, 0.0), np.zeros((3, 2)))


def test_abs_exp_integral_infinite_horizon_with_a_zero():
    """t = inf with r > 0: g = e^{-tau} - 2 e^{-2 tau} changes sign at ln 2; closed form."""
    c, r = np.array([1.0, -2.0]), np.array([1.0, 2.0])
    J = abs_exp_integral(c, r, np.inf)
    # sign(g) = -1 on (0, ln 2), +1 after.
    z = np.log(2.0)
    J_ref = [-(1 - np.exp(-z)) + np.exp(-z), -(1 - np.exp(-2 * z)) / 2 + np.exp(-2 * z) / 2]
    np.testing.assert_allclose(J, J_ref, rtol=1e-14)


def test_abs_exp_integral_infinite_horizon_without_a_zero():
    """t = inf, g = e^{-tau} + e^{-2 tau} > 0: J = [1, 1/2] (regression: the single infinite piece was dropped)."""
    J = abs_exp_integral(np.array([1.0, 1.0]), np.array([1.0, 2.0]), np.inf)
    np.testing.assert_allclose(J, [1.0, 0.5], rtol=1e-14)


# ----------------------------------------------------------------------------
# Support functions and boundary points vs quadrature
# ----------------------------------------------------------------------------


@settings(max_examples=examples(40), deadline=None)
@given(systems(), angles, st.floats(0.02, 3.0))
def test_support_R_matches_quadrature(s, theta, rel):
    """h_R(t)(eta) = v_max int_0^t |eta' e^{-A tau} B| dtau, to 1e-8 relative."""
    eta = unit(theta)
    t = horizon(s, rel)
    ref = s.v_max * quad_abs(s.g(eta), t)
    assert float(support_R(s.model, eta, t)) == pytest.approx(ref, rel=1e-8)


@settings(max_examples=examples(40), deadline=None)
@given(systems(), angles, st.floats(0.02, 3.0))
def test_support_AD_matches_quadrature(s, theta, rel):
    """h_A_D(t)(eta) = dmax int_0^t |eta' e^{A s} B| ds, to 1e-8 relative; bound= rescales it."""
    eta = unit(theta)
    t = horizon(s, rel)
    ref = s.dmax * quad_abs(s.g_forward(eta), t)
    assert float(support_AD(s.model, eta, t)) == pytest.approx(ref, rel=1e-8)
    assert float(support_AD(s.model, eta, t, bound=2 * s.dmax)) == pytest.approx(2 * ref, rel=1e-8)


@settings(max_examples=examples(12), deadline=None)
@given(systems(kinds=("unstable", "stable")), angles)
def test_supports_at_infinite_horizon_match_quadrature(s, theta):
    """h_R(inf) = h_X0 (two unstable modes) and h_A_D(inf) (Hurwitz A) match quadrature on [0, inf)."""
    assert_infinite_horizon_supports(s, unit(theta))


def assert_infinite_horizon_supports(s, eta) -> None:
    """h_R(inf) (all modes unstable) or h_A_D(inf) (Hurwitz A) at ``eta`` is quadrature on [0, inf)
    to 1e-8."""
    tail = 60.0 / np.min(np.abs(s.lam))
    if np.all(s.lam > 0):
        ref = s.v_max * quad_abs(s.g(eta), np.inf, tail=tail)
        assert float(support_R(s.model, eta, np.inf)) == pytest.approx(ref, rel=1e-8)
    else:
        ref = s.dmax * quad_abs(s.g_forward(eta), np.inf, tail=tail)
        assert float(support_AD(s.model, eta, np.inf)) == pytest.approx(ref, rel=1e-8)


def test_support_R_at_infinite_horizon_without_zero_crossing():
    """A = diag(1, 2), B = [1, 1], v_max = 0.8: h_X0(e1) = 0.8 int_0^inf e^{-tau} dtau = 0.8 (regression)."""
    m = AxisModel.build([[1.0, 0.0], [0.0, 2.0]], [1.0, 1.0], 1.0, 0.2, alpha=0.1)
    assert float(support_R(m, np.array([1.0, 0.0]), np.inf)) == pytest.approx(0.8, rel=1e-12)


def test_support_AD_at_infinite_horizon_without_zero_crossing():
    """A = diag(-1, -2), B = [1, 1], dmax = 0.6: h_A_D(inf)(e1) = 0.6 int_0^inf e^{-s} ds = 0.6 (regression)."""
    m = AxisModel.build([[-1.0, 0.0], [0.0, -2.0]], [1.0, 1.0], 1.0, 0.6, alpha=0.5)
    assert float(support_AD(m, np.array([1.0, 0.0]), np.inf)) == pytest.approx(0.6, rel=1e-12)


def test_boundary_point_of_X0_without_zero_crossing():
    """A = diag(1, 2), B = [1, 1]: the point of ∂X_0 with normal e1 is v_max A^-1 B = [0.8, 0.4] (regression)."""
    m = AxisModel.build([[1.0, 0.0], [0.0, 2.0]], [1.0, 1.0], 1.0, 0.2, alpha=0.1)
    np.testing.assert_allclose(boundary_point_R(m, np.array([1.0, 0.0]), np.inf), [0.8, 0.4], rtol=1e-12)


def _reference_boundary_point(s, eta, t, forward: bool) -> np.ndarray:
    """bound * int_0^t e^{∓A tau} B sign(eta' e^{∓A tau} B) dtau by exact arcs between zeros."""
    g = s.g_forward(eta) if forward else s.g(eta)
    M = -s.A if forward else s.A  # arc_integral integrates e^{-M tau} B
    edges = [0.0, *sign_changes(g, 0.0, t), t]
    total = sum(np.sign(float(g(0.5 * (a + b)))) * arc_integral(M, s.B, a, b) for a, b in zip(edges[:-1], edges[1:]))
    return (s.dmax if forward else s.v_max) * total


@settings(max_examples=examples(40), deadline=None)
@given(systems(), angles, st.floats(0.02, 3.0))
def test_boundary_points_match_exact_arcs_and_lie_in_the_set(s, theta, rel):
    """boundary_point_R/AD equal the bang-bang integrals (expm arcs); eta.x = h(eta) (support attained)
    and zeta.x <= h(zeta) for all zeta (the point is in the set)."""
    eta = unit(theta)
    t = horizon(s, rel)
    others = unit(np.linspace(0.0, 2 * np.pi, 97))
    for bp_fn, h_fn, forward in ((boundary_point_R, support_R, False), (boundary_point_AD, support_AD, True)):
        x = bp_fn(s.model, eta, t)
        ref = _reference_boundary_point(s, eta, t, forward)
        np.testing.assert_allclose(x, ref, rtol=1e-8, atol=1e-10 * np.linalg.norm(ref))
        h = float(h_fn(s.model, eta, t))
        assert float(eta @ x) == pytest.approx(h, rel=1e-10)
        assert np.all(others @ x <= h_fn(s.model, others, t) + 1e-10 * h)


@settings(max_examples=examples(30), deadline=None)
@given(systems(), st.floats(0.01, 2.0), st.floats(0.01, 2.0))
def test_sets_are_nested_in_time(s, rel1, rel2):
    """R(t1) ⊆ R(t2) and A_D(t1) ⊆ A_D(t2) for t1 < t2 (Lemma 4.3): supports increase with t."""
    t1, t2 = sorted((horizon(s, rel1), horizon(s, rel2)))
    eta = unit(np.linspace(0.0, np.pi, 181))
    for h in (support_R, support_AD):
        h1, h2 = h(s.model, eta, t1), h(s.model, eta, t2)
        assert np.all(h1 <= h2 * (1 + 1e-13))
        if t2 > 1.001 * t1:
            assert np.all(h1 < h2)  # strictly: every direction keeps growing


# ----------------------------------------------------------------------------
# max_over_directions
# ----------------------------------------------------------------------------


@settings(max_examples=examples(30), deadline=None)
@given(st.floats(0.0, np.pi), st.floats(0.1, 10.0))
def test_max_over_directions_finds_the_peak(theta0, k):
    """max over unit eta of an even function peaked at theta0 is found to 1e-12 (value and eta up to sign)."""
    e0 = unit(theta0)
    value, eta = max_over_directions(lambda e: -k * (1 - (e @ e0) ** 2), 2)
    assert value == pytest.approx(0.0, abs=1e-12)
    assert abs(float(eta @ e0)) == pytest.approx(1.0, abs=1e-10)
    value, eta = max_over_directions(lambda e: np.abs(e @ e0), 2, directions=np.eye(2))
    assert value == pytest.approx(max(abs(e0[0]), abs(e0[1])), rel=1e-15)


# ----------------------------------------------------------------------------
# t_max: R(t_max) touches W
# ----------------------------------------------------------------------------


@settings(max_examples=examples(25), deadline=None)
@given(systems())
def test_R_t_max_is_inside_W_and_touches_it(s):
    """Eq. 12: max_eta h_R(t_max)/h_W = 1 (1e-9); R(1.01 t_max) leaves W; boundary points of
    R(t_max) have gauge <= 1 + 1e-9 and the largest is 1."""
    d = design(s.model)
    W = s.model.region
    ratio, _ = max_over_angles(lambda e: support_R(s.model, e, d.t_max) / W.support(e))
    assert ratio == pytest.approx(1.0, abs=1e-9)
    beyond, _ = max_over_angles(lambda e: support_R(s.model, e, 1.01 * d.t_max) / W.support(e))
    assert beyond > 1.0
    gauge = lambda e: W.gauge(boundary_point_R(s.model, e, d.t_max))  # noqa: E731
    assert np.all(gauge(unit(np.linspace(0.0, np.pi, 721))) <= 1 + 1e-9)
    assert max_over_angles(gauge)[0] == pytest.approx(1.0, abs=1e-8)


def test_two_unstable_modes_with_W_around_X0_is_refused():
    """If W holds all of X_0 (bounded, two unstable modes) t_max is unbounded: refused with key alpha."""
    m = AxisModel.build([[1.0, 0.0], [0.0, 2.0]], [1.0, 1.0], 1.0, 0.2, alpha=5.0)  # |X_0| <= 0.8 sqrt(2)
    with pytest.raises(ModelError) as info:
        design(m)
    assert info.value.key == "alpha"
    assert "X_0" in info.value.message


def test_design_with_W_inside_X0_has_a_finite_t_max():
    """A = diag(1, 2), B = [1, 1], v_max = 0.8, alpha = 0.5: the X_0 boundary point v_max A^-1 B = [0.8, 0.4]
    has norm 0.89 > alpha, so W does not hold X_0 and t_max must be finite (regression)."""
    m = AxisModel.build([[1.0, 0.0], [0.0, 2.0]], [1.0, 1.0], 1.0, 0.2, alpha=0.5)
    d = design(m)
    ratio, _ = max_over_angles(lambda e: support_R(m, e, d.t_max) / m.region.support(e))
    assert ratio == pytest.approx(1.0, abs=1e-9)


# ----------------------------------------------------------------------------
# t_off: A_D(t_off) touches S*
# ----------------------------------------------------------------------------


def _off_gap(model, d, t):
    """eta -> h_A_D(t)(eta) - h_S*(eta) for unit eta (> 0 where A_D(t) leaves S*)."""
    return lambda e: support_AD(model, e, t) - support_R(model, e, d.t_max)


# A zero and a fast unstable mode whose W reaches near the edge of X_0: t_max = 10.25 s lies beyond
# the cap 25 / lam_u = 8.33 s, so even the ideal design shrinks S* (by < 1e-10 in the fast mode, by up to
# 20 % along the neutral one: docs/theory.md section 7.3), and A_D(t_off) touches ∂S*_used at the
# upper end of the t_reach bracket (brentq once failed on its sign there).
_CAPPED = dict(lam=[0.0, 3.0], V=[[1.0, 0.5403023058681398], [0.0, 0.8414709848078965]],
               b_tilde=[-0.5, -1.0], umax=1.0, dmax=0.25, region={"scales": [4.0, 2.0]})


@settings(max_examples=examples(25), deadline=None)
@given(systems())
@example(make_system(**_CAPPED))
def test_A_D_t_off_is_inside_S_star_and_touches_it(s):
    """Eq. 14: max_eta (h_A_D(t_off) - h_S*)(eta) = 0 (to 1e-9 * size of S*) and > 0 for 1.01 t_off;
    eta_star is the touching direction."""
    d = design(s.model)
    if d.t_off is None:
        return  # covered by the Hurwitz tests
    m = s.model
    size = max_over_angles(lambda e: support_R(m, e, d.t_max))[0]
    assert max_over_angles(_off_gap(m, d, d.t_off_ideal))[0] == pytest.approx(0.0, abs=1e-9 * size)
    assert max_over_angles(_off_gap(m, d, 1.01 * d.t_off_ideal))[0] > 0
    e_star = d.eta_star / np.linalg.norm(d.eta_star)
    assert float(_off_gap(m, d, d.t_off_ideal)(e_star)) == pytest.approx(0.0, abs=1e-9 * size)
    # The design actually used (S* capped at lam_u t = 25 near the edge of X_0): A_D(t_off) ⊆ S*_used.
    assert d.t_off <= d.t_off_ideal
    used = max_over_angles(lambda e: support_AD(m, e, d.t_off) - support_R(m, e, d.t_max_used))[0]
    assert used <= 1e-9 * size


# Neutral + fast mode, t_max = 8 s: S* is a long thin set and the touching direction a needle-sharp peak.
_ELONGATED = dict(lam=[0.0, 5.0], V=[[0.5403023058681398, -0.8011436155469337],
                                     [0.8414709848078965, 0.5984721441039565]],
                  b_tilde=[-1.0, -1.0], umax=1.0, dmax=0.875, region={"alpha": 1.0})


def test_A_D_t_off_touches_S_star_to_1e_9_on_an_elongated_S_star():
    """The _ELONGATED case: max_eta (h_A_D(t_off) - h_S*)(eta) <= 1e-9 * size of S* (checked by quadrature).

    Regression: the direction search once resolved angles only to sqrt(eps) |theta| ~ 4e-8 rad and let
    A_D(t_off) poke 2.8e-9 out of S* here.
    """
    s = make_system(**_ELONGATED)
    d = design(s.model)
    size = max_over_angles(lambda e: support_R(s.model, e, d.t_max))[0]
    excess, theta = max_over_angles(_off_gap(s.model, d, d.t_off_ideal))
    # The excess is real, not an artefact of the closed forms: quadrature agrees.
    eta = unit(theta)
    by_quadrature = s.dmax * quad_abs(s.g_forward(eta), d.t_off_ideal) - s.v_max * quad_abs(s.g(eta), d.t_max)
    assert by_quadrature == pytest.approx(excess, rel=1e-3, abs=1e-12)
    assert excess <= 1e-9 * size


# ----------------------------------------------------------------------------
# Hurwitz A: is feedback needed at all? (Section II-C)
# ----------------------------------------------------------------------------


def _A_D_infinity_ratio(s) -> float:
    """max_eta h_A_D(inf)(eta) / h_W(eta) for dmax = 1, by a trapezoid rule on a log-spaced grid (~1e-5)."""
    span = 40.0 / np.min(np.abs(s.lam))
    tau = np.concatenate([[0.0], np.geomspace(1e-7 * span, span, 6000)])
    eta = unit(np.linspace(0.0, np.pi, 360, endpoint=False))
    c = (eta @ s.V) * s.b_tilde
    h = np.trapezoid(np.abs(c @ np.exp(np.outer(s.lam, tau))), tau, axis=-1)
    return float(np.max(h / s.model.region.support(eta)))


def _with_dmax(s, dmax: float):
    return make_system(s.lam, s.V, s.b_tilde, max(s.umax, 2 * dmax), dmax, s.region)


@settings(max_examples=examples(10), deadline=None)
@given(systems(kinds=("stable",)))
def test_hurwitz_axis_with_small_disturbance_needs_no_feedback(s):
    """A Hurwitz, A_D(inf) ⊆ W (dmax = 0.95 / ratio): design says feedback is not needed, t_off None."""
    s = _with_dmax(s, 0.95 / _A_D_infinity_ratio(s))
    d = design(s.model)
    assert not d.feedback_needed
    assert d.t_off is None and d.t_off_ideal is None
    assert d.duty == 0.0
    assert d.summary()["t_off"] is None and d.summary()["feedback_needed"] is False
    np.testing.assert_array_equal(d.worst_off_disturbance(np.linspace(0, 1, 5)), np.zeros(5))


# A = diag(-1, -2), B = [1, 1], dmax = 0.6, alpha = 0.5: constant d = dmax drives x to -A^-1 B dmax = [0.6, 0.3].
_HURWITZ_LEAVES_W = dict(lam=[-2.0, -1.0], V=[[0.0, 1.0], [1.0, 0.0]], b_tilde=[1.0, 1.0], umax=1.0, dmax=0.6,
                    region={"alpha": 0.5})


def test_hurwitz_case_leaves_W_without_feedback():
    """Sanity check of the case below by exact integration: d = dmax for 50 s ends at [0.6, 0.3], outside W."""
    s = make_system(**_HURWITZ_LEAVES_W)
    np.testing.assert_allclose(s.A, np.diag([-1.0, -2.0]), atol=1e-15)
    x = propagate(s.A, s.B, np.zeros(2), s.dmax, 50.0)
    np.testing.assert_allclose(x, [0.6, 0.3], rtol=1e-12)
    assert s.model.region.gauge(x) > 1.3


def test_hurwitz_axis_whose_A_D_leaves_W_needs_feedback():
    """The case above: design must say feedback is needed and give a finite t_off (regression)."""
    d = design(make_system(**_HURWITZ_LEAVES_W).model)
    assert d.feedback_needed
    assert 0 < d.t_off_ideal < np.inf


@settings(max_examples=examples(10), deadline=None)
@given(systems(kinds=("stable",)))
@example(make_system(**_HURWITZ_LEAVES_W))
def test_hurwitz_axis_with_large_disturbance_needs_feedback(s):
    """A Hurwitz, A_D(inf) ⊄ W (dmax = 1.05 / ratio): feedback is needed and t_off is finite."""
    s = _with_dmax(s, 1.05 / _A_D_infinity_ratio(s))
    d = design(s.model)
    assert d.feedback_needed
    assert 0 < d.t_off_ideal < np.inf


# ----------------------------------------------------------------------------
# Sampled implementation: margins (docs/theory.md section 5)
# ----------------------------------------------------------------------------

DRAG = dict(A=[[0.0, 1.0], [0.0, -0.5]], B=[0.0, 1.0], umax=2.0, dmax=0.6, limits=[0.5, 0.4])
SADDLE = dict(A=[[-1.0, 0.0], [0.0, 2.0]], B=[1.0, 1.0], umax=1.5, dmax=0.4, scales=[0.3, 0.2])


def _robust_excess(model, d, sampling, num: int = 17) -> float:
    """max over s in [0, t_off + (1 + lost_frames) period + 2 latency] and unit eta of h_E(e^{A's} eta) + h_A_D(s)(eta) - h_S*used(eta),
    relative to the size of S*used.

    E = 2 A_D(arrival_horizon) ⊕ ball(arrival_tolerance) is the arrival set of Design: the off-phase test of
    docs/theory.md section 5.7, with the ball's support eps |e^{A's} eta| replaced by the support of E,
    h_E(e^{A's} eta).
    """
    size = max_over_angles(lambda e: support_R(model, e, d.t_max_used))[0]
    worst = -np.inf
    # u = 0 lasts from the arrival until the first command acts: the off-time, then up to (1 + lost_frames)
    # periods to the first good sample (a drone's deadline after its link switches on), then the round trip
    wait = (1 + sampling.lost_frames) * sampling.period + 2 * sampling.latency
    for s in np.linspace(0.0, d.t_off + wait, num):
        Es = expm(model.A * s)

        def excess(eta):
            turned = eta @ Es  # rows e^{A' s} eta
            h_E = support_AD(model, turned, sampling.arrival_horizon, bound=2 * model.dmax)
            h_E = h_E + sampling.arrival_tolerance * np.linalg.norm(turned, axis=-1)
            return h_E + support_AD(model, eta, s) - support_R(model, eta, d.t_max_used)

        worst = max(worst, max_over_angles(excess, count=720, refine=3)[0])
    return worst / size


@pytest.mark.parametrize("params", [dict(PAPER), SADDLE], ids=["paper", "saddle"])
def test_sampled_design_shrinks_and_converges_to_ideal(params):
    """With a sample period > 0: t_max_used <= t_max and t_off <= t_off_ideal, and both approach the
    ideal values (monotonically) as the period goes to 0."""
    model = AxisModel.build(**params)
    ideal = design(model)
    gaps = []
    for period in (1e-2 * ideal.t_max, 1e-3 * ideal.t_max, 1e-5 * ideal.t_max):
        d = design(model, Sampling(period=period))
        assert d.t_max == ideal.t_max and d.t_off_ideal == ideal.t_off_ideal
        assert d.t_max_used <= d.t_max
        assert d.t_off <= d.t_off_ideal
        gaps.append((d.t_max - d.t_max_used, d.t_off_ideal - d.t_off))
    gaps = np.array(gaps)
    assert np.all(np.diff(gaps, axis=0) <= 0)
    assert gaps[-1, 0] <= 1e-3 * ideal.t_max
    assert gaps[-1, 1] <= 1e-3 * ideal.t_off_ideal


@pytest.mark.parametrize("params", [dict(PAPER), DRAG, SADDLE], ids=["paper", "drag", "saddle"])
@pytest.mark.parametrize(
    "sampling",
    [Sampling(period=1e-3), Sampling(period=5e-4, latency=2e-4, arrival_tolerance=2e-3, lost_frames=1),
     Sampling(period=1e-3, lost_frames=2)],
    ids=["period", "all-margins", "lost-frames"],
)
def test_sampled_design_guarantee_holds_on_a_grid(params, sampling):
    """Robust off-time (docs/theory.md section 5.7, with the arrival set E of Design): for every s <= t_off +
    (1 + lost_frames) period + 2 latency (the longest wait for the first command) and unit eta, h_E(e^{A's} eta) + h_A_D(s)(eta) <= h_S*used(eta); S*used ⊕ 2 A_D(horizon)
    stays in W and touches it."""
    model = AxisModel.build(**params)
    d = design(model, sampling)
    assert _robust_excess(model, d, sampling) <= 1e-9
    W = model.region

    def spread(t):
        return lambda e: (support_R(model, e, t) + support_AD(model, e, sampling.horizon, bound=2 * model.dmax)) \
            / W.support(e)

    assert max_over_angles(spread(d.t_max_used))[0] == pytest.approx(1.0, abs=1e-8)
    assert max_over_angles(spread(1.01 * d.t_max_used))[0] > 1.0
    margins = d.summary()["margins"]
    assert margins["t_max_used"] == d.t_max_used and margins["t_off_used"] == d.t_off
    assert 0 < d.duty < 1


@pytest.mark.parametrize("params", [dict(PAPER), DRAG, SADDLE], ids=["paper", "drag", "saddle"])
@pytest.mark.parametrize(
    "sampling",
    [Sampling(period=1e-3, deferred=True),
     Sampling(period=5e-4, latency=2e-4, arrival_tolerance=2e-3, lost_frames=1, deferred=True)],
    ids=["period", "all-margins"],
)
def test_deferred_switch_design_guarantee_holds_on_a_grid(params, sampling):
    """Switches and arrivals at the next sample tick (docs/theory.md section 5.12): the tube
    S*used ⊕ 2 A_D(horizon) ⊕ C((1 + lost_frames) period) stays in W and touches it, and from the
    arrival set E = 2 A_D(arrival_horizon) ⊕ C(period) ⊕ ball(arrival_tolerance), C(s) = (2 umax / dmax) A_D(s),
    the off-phase stays in S*used for t_off plus the wait for the first command. The margins cost
    off-time against the same sampling with exact switches."""
    model = AxisModel.build(**params)
    d = design(model, sampling)
    exact = design(model, replace(sampling, deferred=False))
    assert d.t_max_used < exact.t_max_used and d.t_off < exact.t_off
    span = (1 + sampling.lost_frames) * sampling.period

    def C(eta, s):
        return support_AD(model, eta, s, bound=2 * model.umax)

    size = max_over_angles(lambda e: support_R(model, e, d.t_max_used))[0]
    wait = (1 + sampling.lost_frames) * sampling.period + 2 * sampling.latency
    worst = -np.inf
    for s in np.linspace(0.0, d.t_off + wait, 17):
        Es = expm(model.A * s)

        def excess(eta):
            turned = eta @ Es
            h_E = support_AD(model, turned, sampling.arrival_horizon, bound=2 * model.dmax) + C(turned, sampling.period)
            h_E = h_E + sampling.arrival_tolerance * np.linalg.norm(turned, axis=-1)
            return h_E + support_AD(model, eta, s) - support_R(model, eta, d.t_max_used)

        worst = max(worst, max_over_angles(excess, count=720, refine=3)[0])
    assert worst / size <= 1e-9
    W = model.region

    def spread(t):
        return lambda e: (support_R(model, e, t) + support_AD(model, e, sampling.horizon, bound=2 * model.dmax)
                          + C(e, span)) / W.support(e)

    assert max_over_angles(spread(d.t_max_used))[0] == pytest.approx(1.0, abs=1e-8)
    assert max_over_angles(spread(1.01 * d.t_max_used))[0] > 1.0
    assert d.summary()["margins"]["deferred"] is True


def test_arrival_set_does_not_grow_with_lost_frames(paper):
    """The final plan of an on-phase runs at most period + 2 latency open loop (docs/theory.md Step 5):
    E and the arrival radius are those of lost_frames = 0, the reaction and S*_used still grow with L."""
    model, _ = paper
    base = Sampling(period=1e-3, latency=2e-4)
    lossy = Sampling(period=1e-3, latency=2e-4, lost_frames=2)
    assert lossy.arrival_horizon == base.arrival_horizon == base.horizon
    d0, d2 = design(model, base), design(model, lossy)
    assert d2.arrival_radius == pytest.approx(d0.arrival_radius, rel=1e-12)
    assert d2.t_max_used < d0.t_max_used
    assert d2.t_off < d0.t_off
    # the off-time still ends where the robust margin from E into S*_used crosses zero
    assert _robust_excess(model, d2, lossy, num=33) <= 1e-9
    assert _robust_excess(model, replace(d2, t_off=d2.t_off * 1.02), lossy, num=33) > 0


def test_sampled_design_refuses_hopeless_sampling(paper):
    """A sample period comparable to t_off leaves no off-time: refused with key sample_rate."""
    model, ideal = paper
    with pytest.raises(ModelError) as info:
        design(model, Sampling(period=ideal.t_off_ideal))
    assert info.value.key == "sample_rate"
    assert "sample rate" in info.value.message


@pytest.mark.parametrize("params", [dict(PAPER), DRAG, SADDLE], ids=["paper", "drag", "saddle"])
@pytest.mark.parametrize(
    "sampling",
    [Sampling(period=1e-3, arrival_samples=3),
     Sampling(period=5e-4, latency=2e-4, arrival_tolerance=2e-3, lost_frames=1, arrival_samples=4)],
    ids=["period", "all-margins"],
)
def test_final_plans_of_k_periods_set_the_arrival_set(params, sampling):
    """A plan is final when it arrives within k = arrival_samples periods (docs/theory.md Step 5): the
    arrival set is E = 2 A_D(k period + 2 latency) ⊕ ball(arrival_tolerance), the off-time ends where the
    robust margin from E into S*_used crosses zero, E holds the arrival radius, and the final plan's tube
    R(min(k period, t_max_used)) ⊕ 2 A_D(H_a) stays in W. A larger k costs off-time; k = 1 is the default."""
    model = AxisModel.build(**params)
    k, Ts = sampling.arrival_samples, sampling.period
    assert sampling.arrival_horizon == k * Ts + 2 * sampling.latency
    d = design(model, sampling)
    one = design(model, replace(sampling, arrival_samples=1))
    assert design(model, Sampling(period=Ts)).t_off == design(model, Sampling(period=Ts, arrival_samples=1)).t_off
    assert d.t_off < one.t_off
    assert _robust_excess(model, d, sampling) <= 1e-9
    assert _robust_excess(model, replace(d, t_off=d.t_off * 1.02), sampling, num=33) > 0
    radius = max_over_angles(lambda e: support_AD(model, e, sampling.arrival_horizon, bound=2 * model.dmax)
                             / np.linalg.norm(e, axis=-1))[0]
    assert d.arrival_radius == pytest.approx(radius + sampling.arrival_tolerance, rel=1e-9)
    W = model.region
    t_final = min(k * Ts, d.t_max_used)
    tube = max_over_angles(lambda e: (support_R(model, e, t_final)
                                      + support_AD(model, e, sampling.arrival_horizon, bound=2 * model.dmax))
                           / W.support(e))[0]
    assert tube <= 1 + 1e-9
    margins = d.summary()["margins"]
    assert margins["arrival_samples"] == k and margins["arrival_horizon"] == sampling.arrival_horizon


def test_final_plan_longer_than_the_tube_shrinks_t_max_used():
    """With k periods beyond S*_used's own size (k Ts > t_max_used, k > 1 + lost_frames) the final plan runs
    longer than any other plan: t_max_used drops to where R(t) ⊕ 2 A_D(k Ts) touches W (docs/theory.md
    Step 5, the final plan's tube). And a final plan whose deviation alone leaves W is refused on
    arrival_samples."""
    model = AxisModel.build(**dict(PAPER, dmax=0.02))
    Ts = design(model).t_max / 8
    base, d = design(model, Sampling(period=Ts)), design(model, Sampling(period=Ts, arrival_samples=8))
    assert 8 * Ts > d.t_max_used
    assert d.t_max_used < base.t_max_used
    W = model.region

    def spread(t):
        return max_over_angles(lambda e: (support_R(model, e, t) + support_AD(model, e, 8 * Ts, bound=2 * model.dmax))
                               / W.support(e))[0]

    assert spread(d.t_max_used) == pytest.approx(1.0, abs=1e-8)
    assert spread(1.01 * d.t_max_used) > 1.0
    assert _robust_excess(model, d, Sampling(period=Ts, arrival_samples=8)) <= 1e-9
    with pytest.raises(ModelError) as err:
        design(AxisModel.build(**PAPER), Sampling(period=1e-3, arrival_samples=1000))
    assert err.value.key == "arrival_samples"
