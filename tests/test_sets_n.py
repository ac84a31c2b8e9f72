"""Tests for policies.sets on axes of order 3 and 4: support functions, design, margins, accuracy.

References: adaptive quadrature and exact arcs (conftest.py), and an independent search over the
sphere (conftest.sphere_max_reference: 20,000 random directions, then Nelder-Mead) for the design's
maxima.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import assume, example, given, settings
from hypothesis import strategies as st
from scipy.integrate import quad
from scipy.linalg import expm

from conftest import (
    arc_integral,
    design_or_reject,
    examples,
    krylov_frame,
    make_system,
    quad_abs,
    quadrotor_axis,
    sign_changes,
    sphere_max_reference,
    systems_n,
)
from policies.model import AxisModel, ModelError
from policies.sets import (
    THINNEST,
    Sampling,
    _Support,
    abs_exp_integral,
    boundary_point_AD,
    boundary_point_R,
    design,
    support_AD,
    support_R,
)
from test_sets import assert_infinite_horizon_supports

orders = st.sampled_from([3, 4])


def unit_vector(seed: int, n: int) -> np.ndarray:
    e = np.random.default_rng(seed).standard_normal(n)
    return e / np.linalg.norm(e)


def horizon(s, rel: float) -> float:
    return rel / np.max(np.abs(s.lam))


# ----------------------------------------------------------------------------
# Support functions, boundary points, Hessians
# ----------------------------------------------------------------------------


@settings(max_examples=examples(30), deadline=None)
@given(orders.flatmap(systems_n), st.integers(0, 2**32 - 1), st.floats(0.02, 3.0))
def test_supports_match_quadrature(s, seed, rel):
    """h_R(t) and h_A_D(t) of order 3 and 4 axes = v_max (dmax) int_0^t |switching function|, by
    adaptive quadrature between its zeros (a 4001-point scan), to 1e-8."""
    eta = unit_vector(seed, s.model.n)
    t = horizon(s, rel)
    assert float(support_R(s.model, eta, t)) == pytest.approx(s.v_max * quad_abs(s.g(eta), t), rel=1e-8)
    assert float(support_AD(s.model, eta, t)) == pytest.approx(s.dmax * quad_abs(s.g_forward(eta), t), rel=1e-8)


@settings(max_examples=examples(10), deadline=None)
@given(systems_n(3, kinds=("unstable", "stable")), st.integers(0, 2**32 - 1))
def test_supports_at_infinite_horizon_match_quadrature(s, seed):
    """h_R(inf) (all modes unstable: X_0) and h_A_D(inf) (Hurwitz A) match quadrature on [0, inf)."""
    assert_infinite_horizon_supports(s, unit_vector(seed, 3))


@settings(max_examples=examples(25), deadline=None)
@given(orders.flatmap(systems_n), st.integers(0, 2**32 - 1), st.floats(0.05, 3.0))
def test_boundary_points_are_the_bang_bang_integrals(s, seed, rel):
    """boundary_point_R/AD = bound * int_0^t e^{-+A tau} B sign(switching function) (exact arcs between
    its zeros), attain the support (eta.x = h(eta)) and lie in the set (zeta.x <= h(zeta))."""
    n = s.model.n
    eta = unit_vector(seed, n)
    t = horizon(s, rel)
    others = np.random.default_rng(seed + 1).standard_normal((200, n))
    for bp, h, g, M, bound in ((boundary_point_R, support_R, s.g(eta), s.A, s.v_max),
                               (boundary_point_AD, support_AD, s.g_forward(eta), -s.A, s.dmax)):
        edges = [0.0, *sign_changes(g, 0.0, t), t]
        ref = bound * sum(np.sign(float(g(0.5 * (a + b)))) * arc_integral(M, s.B, a, b)
                          for a, b in zip(edges[:-1], edges[1:]))
        x = bp(s.model, eta, t)
        np.testing.assert_allclose(x, ref, rtol=1e-8, atol=1e-10 * np.linalg.norm(ref))
        value = float(h(s.model, eta, t))
        assert float(eta @ x) == pytest.approx(value, rel=1e-10)
        assert np.all(others @ x <= h(s.model, others, t) + 1e-10 * value * np.linalg.norm(others, axis=1))


_STEEP_HESSIAN = dict(
    lam=[-3.5625, -2.875, -2.09765625, -1.5],
    V=[[0.7583863404102624, 0.0, -0.2741688855314422, 0.0],
       [0.5623565470407684, 0.9624765369904056, 0.19473486239471952, 0.0],
       [0.32840374132672323, 0.27136491251257266, 0.9417527908639721, 0.8272212333347778],
       [-0.027500097492997037, 0.0, -0.0033817856934347888, 0.5618763486035776]],
    b_tilde=[2.0693665246814446, -0.33060493830446036, -2.5032561226714742, 1.9567752373954315],
    umax=1.0, dmax=0.5, region={"alpha": 1.0})
"""Kept counterexample (seed 256, rel 1, forward): the plain central difference with h = 1e-6 is
3e-5 off the Hessian (456.107 against 456.094; the extrapolated one, 456.0936100, agrees to 1e-8)."""


@settings(max_examples=examples(15), deadline=None)
@given(orders.flatmap(systems_n), st.integers(0, 2**32 - 1), st.floats(0.1, 2.0), st.booleans())
@example(make_system(**_STEEP_HESSIAN), 256, 1.0, True)
def test_support_hessian_is_the_derivative_of_the_boundary_point(s, seed, rel, forward):
    """The closed-form Hessian of a support function (2 bound sum_z v_z v_z' / |g'(tau_z)|, used by the
    design's Newton steps on the sphere) equals the derivative of its gradient, the boundary point,
    to 1e-5: central differences with h and h/2, extrapolated (Richardson: error O(h^4); the plain
    difference's O(h^2) error reached 3e-5 where the gradient turns fast)."""
    n = s.model.n
    eta = unit_vector(seed, n)
    node = _Support(s.model, horizon(s, rel), forward)
    value, grad, H = node.derivs(eta[None], hess=True)
    bp = boundary_point_AD if forward else boundary_point_R
    np.testing.assert_allclose(grad[0], bp(s.model, eta, node.t) * (1 if forward else 1), rtol=1e-12,
                               atol=1e-14 * np.linalg.norm(grad))

    def central(h):
        return np.array([(node.derivs((eta + h * e)[None], False)[1][0]
                          - node.derivs((eta - h * e)[None], False)[1][0]) / (2 * h) for e in np.eye(n)])

    h = 1e-6
    fd = (4 * central(h / 2) - central(h)) / 3
    # a zero of the switching function within h of the horizon's ends or of another makes the
    # difference jump: skip those
    z = sign_changes(s.g_forward(eta) if forward else s.g(eta), 0.0, node.t)
    assume(all(1e-3 * node.t < a < (1 - 1e-3) * node.t for a in z) and np.all(np.diff(z) > 1e-3 * node.t))
    np.testing.assert_allclose(H[0], fd, rtol=1e-5, atol=1e-5 * np.max(np.abs(fd)))


def test_supports_in_directions_normal_to_B_match_quadrature():
    """eta'B = 0: the switching function starts at 0, and in floating point its coefficients sum to
    about eps, a zero made by rounding 1e-17 s after 0. h_R and h_A_D still match quadrature of
    |eta' e^{-A tau} B| and |eta' e^{A tau} B| (regression: the sign read next to 0 flipped every
    piece, h_R came out negative)."""
    m = AxisModel.build([[0.0, 1.0, 0.0], [0.0, -0.4, 1.0], [0.0, 0.0, -8.0]], [0.0, 0.0, 8.0], 4.0, 1.0,
                        scales=[1.0, 1.5, 4.0])
    theta = np.linspace(0.0, 2.0 * np.pi, 37)
    eta = np.stack([np.cos(theta), np.sin(theta), np.zeros_like(theta)], axis=-1)
    assert np.all(eta @ m.B == 0)
    for t in (0.1, 1.0):
        for k in range(0, 37, 4):
            for sign, bound, h in ((-1.0, m.v_max, support_R), (1.0, m.dmax, support_AD)):
                ref = bound * quad(lambda s: abs(eta[k] @ expm(sign * m.A * s) @ m.B), 0.0, t, epsabs=0,
                                   epsrel=1e-11, limit=200)[0]
                assert float(h(m, eta[k], t)) == pytest.approx(ref, rel=1e-8, abs=1e-14)


def test_two_zeros_closer_than_any_grid_are_both_found():
    """A switching function of four exponentials with zeros 1e-7 s apart at 0.4 s (and one at 1.1 s):
    root isolation finds all three (a 1025-point grid over [0, 2] s, 2e-3 s a cell, sees only the far
    one), and the boundary integral J matches the exact arcs between them; the pair is worth
    2e-7 e^{-r_i 0.4} in J, far above the agreement asked. (quad_abs, whose 4001-point scan misses
    the pair too, still integrates |g| right: the pair changes it by O(gap^3).)"""
    r = np.array([-1.0, 0.5, 2.0, 3.0])
    zs = np.array([0.4, 0.4 + 1e-7, 1.1])
    c = np.linalg.svd(np.exp(-np.outer(zs, r)))[2][-1]  # sum c_i e^{-r_i z} = 0 at the three zeros
    g = lambda tau: np.exp(-np.multiply.outer(tau, r)) @ c  # noqa: E731
    grid = np.linspace(0.0, 2.0, 1025)
    assert np.sum(np.sign(g(grid[:-1])) != np.sign(g(grid[1:]))) == 1  # the grid sees only the far zero
    J = abs_exp_integral(c, r, 2.0)
    edges = [0.0, *zs, 2.0]
    sign0 = np.sign(float(g(0.2)))
    ref = sum(sign0 * (-1) ** k * np.array([quad(lambda s, ri=ri: np.exp(-ri * s), a, b, epsabs=0, epsrel=1e-13)[0]
                                            for ri in r]) for k, (a, b) in enumerate(zip(edges[:-1], edges[1:])))
    # the rounded coefficients have their zeros within ~1e-9 s of the prescribed ones: 2e-8 relative
    np.testing.assert_allclose(J, ref, rtol=2e-8)
    assert np.min(np.abs(J - (ref + 2 * sign0 * 1e-7 * np.exp(-r * 0.4)))) > 1e-8
    assert float(c @ J) == pytest.approx(quad_abs(g, 2.0), rel=1e-12)


# ----------------------------------------------------------------------------
# Design: t_max and t_off against the independent sphere search
# ----------------------------------------------------------------------------


def ratio_to_W(model, t):
    W = model.region
    return lambda e: support_R(model, e, t) / W.support(e)


@settings(max_examples=examples(10), deadline=None)
@given(orders.flatmap(systems_n))
def test_R_t_max_is_inside_W_and_touches_it(s):
    """Eq. 12, order 3 and 4: the independent search (for a box W with its face normals added) finds
    max_eta h_R(t_max)/h_W = 1 (to 1e-8: the search's own accuracy on a peak) and never more than
    1 + 1e-9; R(1.01 t_max) leaves W. The design reports the same maximum (its accuracy entry) to
    within its stated value_error, and t_max to 1e-9."""
    d = design_or_reject(s.model)
    ref, _ = sphere_max_reference(ratio_to_W(s.model, d.t_max), s.model.n)
    if s.model.region.kind == "box":  # the maximum of h_R / h_W sits at a face normal, on a kink of h_W
        ref = max(ref, float(np.max(ratio_to_W(s.model, d.t_max)(np.eye(s.model.n)))))
    assert ref == pytest.approx(1.0, abs=1e-8)
    assert ref <= 1.0 + 1e-9
    assert sphere_max_reference(ratio_to_W(s.model, 1.01 * d.t_max), s.model.n, count=4000)[0] > 1.0
    acc = d.summary()["accuracy"]["t_max"]
    assert abs(acc["max"]) <= max(acc.get("value_error", 0.0), 1e-12)
    assert acc["t_error"] <= 1e-9 * d.t_max


def max_gauge_of_R(model, t: float) -> float:
    """max over x in R(t) of the W-gauge of x, independently of the design's search: the gauge of the
    bang-bang boundary points x(eta) (boundary_point_R), maximised by the reference search over
    directions eta uniform on the sphere and over eta = mu / scales (mu uniform: as many samples
    near the directions normal to a long axis of W as near any other)."""
    W = model.region
    scales = getattr(W, "scales", np.ones(model.n))

    def gauge(e):
        return W.gauge(boundary_point_R(model, e, t))

    return max(sphere_max_reference(gauge, model.n, starts=3)[0],
               sphere_max_reference(lambda mu: gauge(mu / scales), model.n, starts=3)[0])


@pytest.mark.parametrize("long", [1e5, 1e8])
def test_R_t_max_stays_in_a_long_W(long):
    """The quadrotor axis with actuator lag (scenarios/quadrotor-actuator-lag.toml) with an acceleration
    scale of 1e5 or 1e8 m/s^2 (W all but a cylinder along the acceleration): every state of R(t_max) has
    W-gauge <= 1 + 1e-9 and one has gauge 1 (to 1e-8), by max_gauge_of_R. Regression: searched over
    unscaled directions, the maximum of h_R / h_W sat in a band (|eta_a| ~ 1e-5) narrower than the
    cover's cells: t_max came out 0.232 s (scale 1e5), with a state of R(t_max) at gauge 8.1."""
    m = AxisModel.build([[0.0, 1.0, 0.0], [0.0, -0.3, 1.0], [0.0, 0.0, -20.0]], [0.0, 0.0, 20.0], 5.0, 1.7,
                        scales=[1.5, 2.0, long])
    d = design(m)
    worst = max_gauge_of_R(m, d.t_max)
    assert worst <= 1.0 + 1e-9
    assert worst == pytest.approx(1.0, abs=1e-8)
    assert max_gauge_of_R(m, 1.01 * d.t_max) > 1.0


@settings(max_examples=examples(8), deadline=None)
@given(orders.flatmap(lambda n: st.tuples(systems_n(n, kinds=("stable", "zero-stable", "mixed"),
                                                    regions=("weighted-ball",)),
                                          st.integers(0, n - 1), st.floats(2.0, 8.0))))
def test_R_t_max_is_inside_a_long_W_and_touches_it(case):
    """Order 3 and 4 with one scale of the weighted ball W stretched by 10^2 to 10^8: by max_gauge_of_R
    every state of R(t_max) lies in W (gauge <= 1 + 1e-9) and one is on its boundary (to 1e-8)."""
    s, axis, digits = case
    scales = np.array(s.region["scales"])
    scales[axis] *= 10.0 ** digits
    m = AxisModel.build(s.A, s.B, s.umax, s.dmax, scales=scales.tolist())
    try:
        d = design_or_reject(m)
    except ModelError as err:  # R(t) may grow along the long axis alone for longer than the design looks
        assert err.key == "alpha"
        assume(False)
    worst = max_gauge_of_R(m, d.t_max)
    assert worst <= 1.0 + 1e-9
    assert worst == pytest.approx(1.0, abs=1e-8)


# Kept counterexample of the exploring profile (README, development notes): a small S*
# (alpha 1e-3) whose t_off maximum is a kink; a refinement stopped there next to the
# converged one was counted as a second estimate, and value_error came out 1.5e-9 of S*.
_SMALL_S_STAR = dict(
    lam=[0.99999, 1.5, 3.21460943],
    V=[[0.75508112, 0.61496692, -0.54653944], [-0.43180938, 0.57534954, 0.0],
       [0.49334893, 0.53924817, 0.83743336]],
    b_tilde=[-1.12898042, -0.3, -2.02716498],
    umax=2.008560819992274, dmax=1.2384282954678487, region={"alpha": 0.0010085046054847154})

# Kept counterexamples of the exploring profile: tiny W (alpha 4e-4 to 7e-4) on fast unstable
# modes (3 to 5 1/s), so t_max is 3e-4 s and S* is a needle 5e-4 long, 2e-8 wide and 1e-12
# thin. Searched over plain directions the peak of h_A_D - h_S* (almost normal to B and AB)
# was missed or not converged: t_off came out 10 % to 40 % long (A_D(t_off) left S* by 1.5e-9
# of its size, eta_star missed the touch by 1.7e-10 of it, value_error 1e10 of it).
_TINY_FAST = dict(
    lam=[2.9570556799383643, 3.9971647982997696, 4.97104768755863],
    b_tilde=[-0.5101929622387229, 2.00001, 2.0357841260627625], umax=0.5, dmax=0.05184001472988492)
_TINY_FAST_CASES = [
    dict(_TINY_FAST, V=[[1.0, 0.0, -0.3665174353523121], [0.0, 0.8798218474220828, 0.0],
                        [0.0, 0.47530360486618783, 0.9304111830705625]], region={"alpha": 0.0004981128172001149}),
    dict(_TINY_FAST, V=[[1.0, 0.0, -0.3665174353523121], [0.0, 0.8514368847544407, 0.0],
                        [0.0, 0.5244570824001269, 0.9304111830705625]], region={"alpha": 0.0006594701494500243}),
    dict(_TINY_FAST, V=[[0.9304111830705625, 0.0, 0.0], [-0.3665174353523121, 0.8514368847544407, 0.0],
                        [0.0, 0.5244570824001269, 1.0]], region={"alpha": 0.0003993030339638975}),
]


# Kept counterexample of the exploring profile, order 4: all modes unstable (0.36 to 2.7 1/s)
# and a ball W of 0.14, so S* is 1.5e-7 of its size thin along A^3 B. Searched over plain
# directions the peak of h_A_D - h_S* was missed: t_off came out 0.339 t_max instead of 0.205,
# A_D(t_off) leaving S* by 70 % of its support there (seen only by the reference search over
# the Krylov frame). With alpha 30 times smaller the same axis is refused (THINNEST).
_THIN_ORDER_4 = dict(
    lam=[0.3605526593746238, 0.5613877997731374, 1.9, 2.7030709105043633],
    V=[[0.9416787692265073, 0.0, -0.33269865741561533, 0.005552643503461389],
       [0.05843244889125964, 0.9963890383258158, -0.4063981294201547, 0.6858096484338845],
       [0.0, 0.005560623462384991, 0.8509713060718593, 0.4708316855940684],
       [0.3314011836198245, 0.08472286451050504, 0.0, 0.5549340664491266]],
    b_tilde=[-2.8948022479343978, -2.828184067972142, -2.41784427579023, 0.7806742815618228],
    umax=2.41784427579023, dmax=0.6655006842202462, region={"alpha": 0.1428131830686076})


@settings(max_examples=examples(10), deadline=None)
@given(orders.flatmap(systems_n))
@example(make_system(**_THIN_ORDER_4))
@example(make_system(**_SMALL_S_STAR))
@example(make_system(**_TINY_FAST_CASES[0]))
@example(make_system(**_TINY_FAST_CASES[1]))
@example(make_system(**_TINY_FAST_CASES[2]))
def test_A_D_t_off_is_inside_S_star_and_touches_it(s):
    """Eq. 14, order 3 and 4: max_eta (h_A_D(t_off) - h_S*)(eta) = 0 (to 1e-8 of the size of S*) by the
    independent search, never above 1e-9 of it; A_D(1.01 t_off) leaves S*; eta_star is a touching
    direction; the same by a reference search over the frame of R(t_max)'s Krylov directions
    (krylov_frame), relative to the support of S* where it looks."""
    d = design_or_reject(s.model)
    if d.t_off is None:
        return
    m = s.model
    size = sphere_max_reference(lambda e: support_R(m, e, d.t_max), m.n, count=4000)[0]

    def gap(t):
        return lambda e: support_AD(m, e, t) - support_R(m, e, d.t_max)

    ref, _ = sphere_max_reference(gap(d.t_off_ideal), m.n)
    assert ref == pytest.approx(0.0, abs=1e-8 * size)
    assert ref <= 1e-9 * size
    K = krylov_frame(m, d.t_max)

    def framed(mu):
        eta = mu @ K
        return eta / np.linalg.norm(eta, axis=-1, keepdims=True)

    ref, mu = sphere_max_reference(lambda mu: gap(d.t_off_ideal)(framed(mu)), m.n, count=8000, starts=4)
    assert ref <= 1e-6 * float(support_R(m, framed(mu[None]), d.t_max)[0]) + 1e-13 * size
    assert sphere_max_reference(gap(1.01 * d.t_off_ideal), m.n, count=4000)[0] > 0
    e_star = d.eta_star / np.linalg.norm(d.eta_star)
    assert float(gap(d.t_off_ideal)(e_star[None])[0]) == pytest.approx(0.0, abs=1e-10 * size)
    acc = d.accuracy["t_off"]
    assert abs(acc["max"]) <= acc["value_error"] <= 1e-10 * size
    # t_error = value_error / (d/dt of the maximum): large where the maximum hardly grows with t, as
    # when the switching function vanishes near t_off in the touching direction (seen: 3e-6 t_off)
    assert acc["t_error"] <= 1e-5 * d.t_off_ideal
    assert acc["peaks_refined"] >= 1 and acc["covering_radius"] < 0.2


# Counterexamples of the exploring profile, order 4 (stable, a box W of 2.5 to 9.7 cm):
# R(t_max) 1.5e-8 and 1.0e-8 of its size thin; over plain directions A_D(t_off) left S*
# by 2.3e-9 of its size, and the maximum at t_off exceeded its value_error 500 times.
# Refused (THINNEST), like the order-4 and order-3 axes with a tiny W next to them.
_STABLE_BOX_4 = dict(lam=[-4.99337836, -2.8745057, -2.08228592, -0.1], umax=2.1199768454099033,
                     dmax=0.5156983367232283,
                     region={"limits": [0.06586728896745422, 0.025, 0.0971004293700606, 0.025]})


@pytest.mark.parametrize("case, key", [
    (dict(_THIN_ORDER_4, region={"alpha": 0.1428131830686076 / 30}), "alpha"),
    (dict(_TINY_FAST_CASES[0], region={"limits": [2e-4, 2e-4, 2e-4]}), "limits"),
    (dict(_STABLE_BOX_4, V=[[0.89207956, 0.31099884, -0.33335561, 0.24167867],
                            [-0.19630863, 0.76316363, 0.31845672, 0.08853518],
                            [0.40700981, -0.30735707, 0.65706052, 0.4943892],
                            [0.0, -0.47580734, 0.59643174, 0.83026035]],
          b_tilde=[-2.28797014, -2.0, -0.58216094, -2.08228592]), "limits"),
    (dict(_STABLE_BOX_4, V=[[0.89207956, 0.37738048, -0.45244527, 0.29271131], [-0.19630863, 0.9260583, 0.0, 0.0],
                            [0.40700981, 0.0, 0.89179217, 0.0], [0.0, 0.0, 0.0, 0.95620086]],
          b_tilde=[2.28797014, -2.0, -0.58216094, -2.08228592]), "limits"),
], ids=["order-4-ball", "order-3-box", "order-4-stable-box", "order-4-stable-box-2"])
def test_a_too_thin_S_star_is_refused(case, key):
    """An axis whose S* = R(t_max) is thinner (least over greatest width along its Krylov directions,
    by quadrature: krylov_frame) than THINNEST allows is refused with a ModelError naming W's key
    (a scenario file: exit status 2); one three times wider in W's size is designed."""
    s = make_system(**case)
    with pytest.raises(ModelError) as err:
        design(s.model)
    assert err.value.key == key and "thinner than the design resolves" in err.value.message
    t_max = float(err.value.message.split("t_max = ")[1].split(" s")[0])
    widths = 1.0 / np.linalg.norm(krylov_frame(s.model, t_max), axis=1)
    assert np.min(widths) / np.max(widths) < THINNEST[s.model.n]
    wider = {k: (np.asarray(v) * 10).tolist() if k == "limits" else v * 30 for k, v in case["region"].items()}
    assert design(make_system(**dict(case, region=wider)).model).t_off is not None


@settings(max_examples=examples(6), deadline=None)
@given(systems_n(3, kinds=("stable",)), st.floats(0.8, 1.2))
def test_hurwitz_axis_needs_feedback_iff_A_D_infinity_leaves_W(s, factor):
    """Hurwitz A, order 3: with dmax scaled so that max_eta h_A_D(inf)/h_W (independent search) is
    `factor`, the design needs feedback exactly when factor > 1 (tested 5 % away from 1)."""
    assume(abs(factor - 1.0) > 0.05)
    unit = make_system(s.lam, s.V, s.b_tilde, 2.0, 1.0, s.region)
    W = unit.model.region
    ratio, _ = sphere_max_reference(lambda e: support_AD(unit.model, e, np.inf) / W.support(e), 3, count=4000)
    dmax = factor / ratio
    scaled = make_system(s.lam, s.V, s.b_tilde, max(2.0, 2 * dmax), dmax, s.region)
    d = design_or_reject(scaled.model)
    assert d.feedback_needed == (factor > 1.0)
    if not d.feedback_needed:
        assert d.t_off is None and d.duty == 0.0


# ----------------------------------------------------------------------------
# Margins of a sampled implementation
# ----------------------------------------------------------------------------


def robust_excess(model, d, sampling, instants: int = 7) -> float:
    """max over s in [0, t_off + reaction] and unit eta of h_E(e^{A's} eta) + h_A_D(s)(eta) - h_S*used(eta)
    (E = A_D(arrival_horizon) ⊕ C(k period) ⊕ ball(arrival_tolerance), C(s) = (2 umax / dmax) A_D(s) for
    deferred arrivals only, k = arrival_samples), by the independent search at a few instants."""
    worst = -np.inf
    for s in np.linspace(0.0, d.t_off + sampling.reaction, instants):
        Es = expm(model.A * s)

        def excess(eta):
            turned = eta @ Es
            h_E = support_AD(model, turned, sampling.arrival_horizon)
            if sampling.deferred:
                h_E = h_E + support_AD(model, turned, sampling.arrival_samples * sampling.period, bound=2 * model.umax)
            h_E = h_E + sampling.arrival_tolerance * np.linalg.norm(turned, axis=-1)
            return h_E + support_AD(model, eta, s) - support_R(model, eta, d.t_max_used)

        worst = max(worst, sphere_max_reference(excess, model.n, count=3000, starts=3)[0])
    return worst


@pytest.mark.parametrize("sampling", [Sampling(period=2e-3), Sampling(period=1e-3, latency=5e-4,
                                                                          arrival_tolerance=1e-3, lost_frames=1),
                                      Sampling(period=5e-4, latency=2e-4, lost_frames=1, deferred=True),
                                      Sampling(period=2e-3, arrival_samples=3)],
                         ids=["period", "all-margins", "deferred", "final-3-periods"])
def test_sampled_design_of_the_quadrotor_axis(sampling):
    """The quadrotor axis with margins: t_max_used <= t_max, t_off_used <= t_off*, the robust guarantee
    (from the arrival set E the state stays in S*used for t_off + reaction) holds by the independent
    search, and S*used ⊕ 2 A_D(horizon) (⊕ C((1 + lost_frames) period) when deferred) stays in W and
    touches it."""
    m = quadrotor_axis()
    ideal = design(m)
    d = design(m, sampling)
    assert d.t_max == ideal.t_max and d.t_off_ideal == ideal.t_off_ideal
    assert d.t_max_used <= d.t_max and d.t_off <= d.t_off_ideal
    size = sphere_max_reference(lambda e: support_R(m, e, d.t_max_used), 3, count=4000)[0]
    assert robust_excess(m, d, sampling) <= 1e-9 * size
    W = m.region

    span = (1 + sampling.lost_frames) * sampling.period if sampling.deferred else 0.0

    def spread(t):
        return lambda e: (support_R(m, e, t) + support_AD(m, e, sampling.horizon, bound=2 * m.dmax)
                          + support_AD(m, e, span, bound=2 * m.umax)) / W.support(e)

    assert sphere_max_reference(spread(d.t_max_used), 3)[0] == pytest.approx(1.0, abs=1e-8)
    assert sphere_max_reference(spread(1.01 * d.t_max_used), 3, count=4000)[0] > 1.0
    # the final stretch: the nominal final plan, R_nom(k period) = (umax / v_max) R(k period), and its drift
    stretch = sphere_max_reference(lambda e: (m.umax / m.v_max * support_R(m, e, sampling.final_span) + support_AD(
        m, e, sampling.arrival_horizon) + sampling.control_deviation(m, e, arrival=True)) / W.support(e), 3,
        count=4000)[0]
    assert stretch <= 1 + 1e-9
    if sampling.arrival_samples > 1:
        assert d.t_off < design(m, replace(sampling, arrival_samples=1)).t_off
    margins = d.summary()["margins"]
    assert margins["t_max_used"] == d.t_max_used and margins["t_off_used"] == d.t_off
    for key in ("t_max", "t_off", "t_max_used", "t_off_used"):
        assert d.accuracy[key]["t_error"] <= 1e-9 * d.t_max


@settings(max_examples=examples(4), deadline=None)
@given(systems_n(3, kinds=("stable", "zero-stable", "mixed")))
def test_sampled_design_sets_are_nested(s):
    """A sampled design (a period of 1 % of t_max) on random third-order axes: t_max_used <= t_max,
    t_off_used <= t_off*, and the robust guarantee holds by the independent search."""
    ideal = design_or_reject(s.model)
    if ideal.t_off is None:
        return
    sampling = Sampling(period=0.01 * ideal.t_max)
    try:
        d = design(s.model, sampling)
    except Exception as err:  # the margins may leave no room: a clear refusal is fine
        assert getattr(err, "key", None) == "sample_rate"
        return
    assert d.t_max_used <= d.t_max and d.t_off <= d.t_off_ideal
    size = sphere_max_reference(lambda e: support_R(s.model, e, d.t_max_used), 3, count=4000)[0]
    assert robust_excess(s.model, d, sampling, instants=5) <= 1e-9 * size


# ----------------------------------------------------------------------------
# The quadrotor axis
# ----------------------------------------------------------------------------


def test_quadrotor_design_is_cross_checked():
    """The quadrotor axis (k = 0.4 1/s, tau = 0.08 s, umax = 5, dmax = 1 m/s^2): R(t_max) touches W and
    A_D(t_off) touches S* by the independent search (to 1e-8), both 1 % later leave; a box W too."""
    for region in ({"scales": [1.0, 1.5, 20.0]}, {"limits": [1.0, 1.5, 20.0]}):
        m = quadrotor_axis(region=region)
        d = design(m)
        assert d.feedback_needed and 0 < d.t_off < d.t_max
        assert sphere_max_reference(ratio_to_W(m, d.t_max), 3)[0] == pytest.approx(1.0, abs=1e-8)
        size = sphere_max_reference(lambda e: support_R(m, e, d.t_max), 3, count=4000)[0]
        gap = sphere_max_reference(lambda e: support_AD(m, e, d.t_off) - support_R(m, e, d.t_max), 3)[0]
        assert gap == pytest.approx(0.0, abs=1e-8 * size)
        assert sphere_max_reference(ratio_to_W(m, 1.01 * d.t_max), 3, count=4000)[0] > 1.0


def test_design_summary_reports_the_accuracy():
    """summary()['accuracy'] holds, for t_max and t_off, the cover used, the refined maximum and the
    estimated errors; a box W is checked on its faces exactly; n = 2 names its method."""
    d = design(quadrotor_axis()).summary()["accuracy"]
    for key in ("t_max", "t_off"):
        entry = d[key]
        assert entry["cover_points"] > 1000 and 0 < entry["covering_radius"] < 0.1
        assert entry["peaks_refined"] >= 1 and entry["cover_best"] <= entry["max"] + 1e-15
        assert entry["value_error"] < 1e-12 and entry["t_error"] < 1e-12
    box = design(quadrotor_axis(region={"limits": [1.0, 1.5, 20.0]})).accuracy["t_max"]
    assert box["exact_directions"] == 3 and box["t_error"] == 0.0
    two = design(AxisModel.build([[1.0, 0.0], [0.0, 10.0]], [1.0, 1.0], 1.0, 0.2, alpha=0.1)).summary()
    assert "directions" in two["accuracy"]
