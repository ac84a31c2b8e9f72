"""Tests for policies.model: validation of axis models and the safe regions W.

Refused inputs must raise ``ModelError`` whose ``key`` names the offending
parameter and whose message says what is wrong (paper, Section II-A assumptions).
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from conftest import examples

from policies.model import AxisModel, Box, Ellipsoid, ModelError, ball, box, weighted_ball

PAPER = dict(A=[[1.0, 0.0], [0.0, 10.0]], B=[1.0, 1.0], umax=1.0, dmax=0.2)


def refused(**changes) -> ModelError:
    """Build the paper's model with ``changes`` and return the ModelError it raises."""
    kwargs = dict(PAPER, alpha=0.1)
    kwargs.update(changes)
    A, B, umax, dmax = (kwargs.pop(k) for k in ("A", "B", "umax", "dmax"))
    with pytest.raises(ModelError) as info:
        AxisModel.build(A, B, umax, dmax, **kwargs)
    return info.value


# ----------------------------------------------------------------------------
# A valid model
# ----------------------------------------------------------------------------


def test_paper_model_is_accepted_and_consistent():
    """The paper's example builds; eigen-coordinates satisfy P^-1 B = 1 and A = P diag(lam) P^-1."""
    m = AxisModel.build(**PAPER, alpha=0.1)
    assert m.n == 2
    assert m.v_max == pytest.approx(0.8, abs=1e-15)
    np.testing.assert_allclose(m.lam, [1.0, 10.0])
    np.testing.assert_allclose(m.P_inv @ m.B, [1.0, 1.0], rtol=1e-14)
    np.testing.assert_allclose(m.P @ np.diag(m.lam) @ m.P_inv, m.A, atol=1e-13)
    np.testing.assert_allclose(m.P @ m.P_inv, np.eye(2), atol=1e-14)
    assert not m.hurwitz
    assert m.unstable_modes.tolist() == [0, 1]
    x = np.array([[-0.14, 0.01], [0.3, -2.0]])
    np.testing.assert_allclose(m.from_eigen(m.to_eigen(x)), x, rtol=1e-14)
    assert m.describe()["region"] == {"kind": "ball", "alpha": 0.1}


def test_model_arrays_are_read_only():
    """Arrays of a built model cannot be modified in place (the model is shared by all drones)."""
    m = AxisModel.build(**PAPER, alpha=0.1)
    for arr in (m.A, m.B, m.lam, m.P, m.P_inv):
        with pytest.raises(ValueError):
            arr[0] = 0.0


def test_model_copies_its_inputs():
    """Changing the caller's lists or arrays after build does not change the model."""
    A = np.array([[1.0, 0.0], [0.0, 10.0]])
    B = np.array([1.0, 1.0])
    m = AxisModel.build(A, B, 1.0, 0.2, alpha=0.1)
    A[0, 0] = 99.0
    B[0] = 99.0
    assert m.A[0, 0] == 1.0 and m.B[0] == 1.0


def test_column_B_is_accepted():
    """B given as a column [[1], [1]] means the same as [1, 1]."""
    m = AxisModel.build(PAPER["A"], [[1.0], [1.0]], 1.0, 0.2, alpha=0.1)
    assert m.B.shape == (2,)


def test_eigenvalues_are_ascending_and_hurwitz_flag():
    """lam is sorted ascending; hurwitz iff all eigenvalues are negative; unstable_modes lists lam > 0."""
    m = AxisModel.build([[-1.0, 0.0], [0.0, -3.0]], [1.0, 2.0], 1.0, 0.5, alpha=1.0)
    np.testing.assert_allclose(m.lam, [-3.0, -1.0])
    assert m.hurwitz and m.unstable_modes.size == 0
    drag = AxisModel.build([[0.0, 1.0], [0.0, -0.3]], [0.0, 1.0], 1.0, 0.5, alpha=1.0)
    assert not drag.hurwitz
    assert drag.unstable_modes.size == 0
    np.testing.assert_allclose(drag.P_inv @ drag.B, [1.0, 1.0], rtol=1e-14)


# ----------------------------------------------------------------------------
# Refused inputs
# ----------------------------------------------------------------------------


@pytest.mark.parametrize(
    "A, fragment",
    [
        ([[1.0, 0.0, 0.0], [0.0, 10.0, 0.0]], "square"),
        ([1.0, 10.0], "square"),
        ([[[1.0]]], "square"),
        ([], "square"),
        ([[1.0, "x"], [0.0, 10.0]], "matrix of numbers"),
    ],
)
def test_A_of_wrong_shape_is_refused(A, fragment):
    """A must be a square matrix of numbers."""
    err = refused(A=A)
    assert err.key == "A"
    assert fragment in err.message


@pytest.mark.parametrize("B", [[1.0, 1.0, 1.0], [1.0], [[1.0, 1.0], [1.0, 1.0]]])
def test_B_of_wrong_shape_is_refused(B):
    """B must have one entry per row of A."""
    err = refused(B=B)
    assert err.key == "B"
    assert "2 numbers" in err.message


@pytest.mark.parametrize(
    "changes, key",
    [
        ({"A": [[np.nan, 0.0], [0.0, 10.0]]}, "A"),
        ({"A": [[1.0, np.inf], [0.0, 10.0]]}, "A"),
        ({"B": [1.0, np.nan]}, "B"),
        ({"B": [-np.inf, 1.0]}, "B"),
        ({"umax": np.inf}, "umax"),
        ({"umax": np.nan}, "umax"),
        ({"dmax": np.nan}, "dmax"),
        ({"dmax": np.inf}, "dmax"),
    ],
)
def test_non_finite_numbers_are_refused(changes, key):
    """NaN and infinity are refused with the key of the parameter that holds them."""
    err = refused(**changes)
    assert err.key == key
    assert "finite" in err.message


@pytest.mark.parametrize("key, value", [("umax", "1"), ("umax", True), ("dmax", None), ("dmax", [0.2])])
def test_non_numbers_are_refused(key, value):
    """umax and dmax must be plain numbers (not strings, booleans, lists or missing)."""
    kwargs = dict(PAPER, alpha=0.1)
    kwargs[key] = value
    with pytest.raises(ModelError) as info:
        AxisModel.build(**kwargs)
    assert info.value.key == key
    assert "must be a number" in info.value.message


@pytest.mark.parametrize("dmax", [1.0, 1.5])
def test_dmax_not_below_umax_is_refused(dmax):
    """dmax >= umax: the control could not out-push the worst disturbance."""
    err = refused(dmax=dmax)
    assert err.key == "dmax"
    assert "must be < umax" in err.message
    assert f"dmax={dmax:g}" in err.message


@pytest.mark.parametrize("dmax", [0.0, -0.2])
def test_dmax_not_positive_is_refused(dmax):
    """dmax <= 0 is refused (the theory needs 0 < dmax)."""
    err = refused(dmax=dmax)
    assert err.key == "dmax"
    assert "must be > 0" in err.message


@pytest.mark.parametrize("umax", [0.0, -1.0])
def test_umax_not_positive_is_refused(umax):
    """umax <= 0 is refused, and reported as umax (not as a dmax >= umax problem)."""
    err = refused(umax=umax)
    assert err.key == "umax"
    assert "must be > 0" in err.message


@pytest.mark.parametrize(
    "A, B",
    [
        ([[1.0, 0.0], [0.0, 10.0]], [1.0, 0.0]),  # the second mode gets no input
        ([[-1.0, 0.0], [0.0, 2.0]], [0.0, 3.0]),
        ([[0.0, 1.0], [0.0, -0.3]], [1.0, 0.0]),  # drag axis pushed on position only
        ([[2.0, 0.0], [0.0, 2.0]], [1.0, 1.0]),  # A = 2 I is never controllable with one input
    ],
)
def test_uncontrollable_pair_is_refused(A, B):
    """(A, B) must be controllable (paper, assumption 1)."""
    err = refused(A=A, B=B)
    assert err.key == "A"
    assert "not controllable" in err.message


@pytest.mark.parametrize("A", [[[0.0, 1.0], [-1.0, 0.0]], [[-0.5, 2.0], [-2.0, -0.5]]])
def test_complex_eigenvalues_are_refused(A):
    """Oscillatory axes (complex eigenvalues) are outside the theory (assumption 2)."""
    err = refused(A=A, B=[0.0, 1.0])
    assert err.key == "A"
    assert "complex eigenvalues" in err.message
    assert "distinct real" in err.message


@pytest.mark.parametrize("A", [[[1.0, 1.0], [0.0, 1.0]], [[-2.0, 1.0], [0.0, -2.0]]])
def test_repeated_eigenvalues_are_refused(A):
    """A controllable Jordan block has a repeated eigenvalue: refused (assumption 2)."""
    err = refused(A=A, B=[0.0, 1.0])
    assert err.key == "A"
    assert "repeated eigenvalues" in err.message
    assert "drag" not in err.message  # the drag hint is for the double integrator only


def test_double_integrator_is_refused_with_a_drag_hint():
    """The double integrator (repeated eigenvalue 0) is refused with a hint to add drag A[1][1] = -k."""
    err = refused(A=[[0.0, 1.0], [0.0, 0.0]], B=[0.0, 1.0])
    assert err.key == "A"
    assert "repeated eigenvalue" in err.message
    assert "drag" in err.message
    assert "-k" in err.message
    # ... and the suggested model is accepted.
    AxisModel.build([[0.0, 1.0], [0.0, -0.3]], [0.0, 1.0], 1.0, 0.2, alpha=0.1)


def test_nearly_repeated_eigenvalues_are_refused():
    """Eigenvalues 1 and 1 + 1e-9: no reliable eigen-basis, refused."""
    err = refused(A=[[1.0, 1.0], [0.0, 1.0 + 1e-9]], B=[0.0, 1.0])
    assert err.key == "A"
    assert "eigenvalues" in err.message


@pytest.mark.parametrize(
    "regions",
    [
        {"alpha": 0.1, "limits": [0.1, 0.2]},
        {"alpha": 0.1, "scales": [0.1, 0.2]},
        {"scales": [0.1, 0.2], "limits": [0.1, 0.2]},
    ],
)
def test_two_regions_at_once_are_refused(regions):
    """Exactly one of alpha, scales, limits: two at once is refused, naming both."""
    kwargs = dict(PAPER)
    with pytest.raises(ModelError) as info:
        AxisModel.build(**kwargs, **regions)
    err = info.value
    assert err.key in regions
    assert "only one safe region" in err.message
    for name in regions:
        assert name in err.message


def test_no_region_is_refused():
    """Without a safe region there is no design: refused, suggesting the three forms."""
    with pytest.raises(ModelError) as info:
        AxisModel.build(**PAPER)
    assert info.value.key == "alpha"
    assert "safe region is required" in info.value.message
    for name in ("alpha", "scales", "limits"):
        assert name in info.value.message


@pytest.mark.parametrize(
    "region",
    [
        {"alpha": -0.1},
        {"alpha": 0.0},
        {"alpha": np.inf},
        {"scales": [0.1, -0.2]},
        {"scales": [0.0, 0.2]},
        {"limits": [-0.1, 0.2]},
        {"limits": [0.1, 0.0]},
        {"limits": [0.1, np.nan]},
    ],
)
def test_non_positive_region_sizes_are_refused(region):
    """alpha, scales and limits must be finite and > 0."""
    with pytest.raises(ModelError) as info:
        AxisModel.build(**PAPER, **region)
    (key,) = region
    assert info.value.key == key
    assert "> 0" in info.value.message


@pytest.mark.parametrize("region", [{"scales": [0.1, 0.2, 0.3]}, {"limits": [0.1]}, {"limits": [[0.1, 0.2]]}])
def test_region_of_wrong_length_is_refused(region):
    """scales and limits need one entry per state."""
    with pytest.raises(ModelError) as info:
        AxisModel.build(**PAPER, **region)
    (key,) = region
    assert info.value.key == key
    assert "list of 2 numbers" in info.value.message


def test_alpha_must_be_a_single_number():
    """alpha is the radius of a ball: a list is refused (use scales for per-state sizes)."""
    err = refused(alpha=[0.1, 0.2])
    assert err.key == "alpha"
    assert "single number" in err.message


def test_scalar_scales_and_limits_apply_to_every_state():
    """A single number for scales/limits is broadcast to all states."""
    m = AxisModel.build(**PAPER, scales=0.3)
    np.testing.assert_array_equal(m.region.scales, [0.3, 0.3])
    m = AxisModel.build(**PAPER, limits=0.4)
    np.testing.assert_array_equal(m.region.limits, [0.4, 0.4])


def test_model_error_is_a_value_error_with_key():
    """ModelError is a ValueError, so generic handlers catch it; str() is the message."""
    err = refused(dmax=-1.0)
    assert isinstance(err, ValueError)
    assert str(err) == err.message


# ----------------------------------------------------------------------------
# Safe regions
# ----------------------------------------------------------------------------

finite = st.floats(-10.0, 10.0).map(lambda v: 0.0 if abs(v) < 1e-100 else v)  # no subnormal squares
vectors = st.lists(finite, min_size=2, max_size=2).map(np.array)
sizes = st.lists(st.floats(0.01, 5.0), min_size=2, max_size=2).map(np.array)


def test_ball_support_and_gauge():
    """Ball: h_W(eta) = alpha |eta|, gauge(x) = |x| / alpha, vectorised over (..., n)."""
    W = ball(0.1, 2)
    assert isinstance(W, Ellipsoid) and W.kind == "ball"
    eta = np.array([[3.0, 4.0], [1.0, 0.0], [0.0, -2.0]])
    np.testing.assert_allclose(W.support(eta), [0.5, 0.1, 0.2], rtol=1e-15)
    np.testing.assert_allclose(W.gauge(eta), [50.0, 10.0, 20.0], rtol=1e-15)
    assert W.support(eta[None]).shape == (1, 3)
    assert W.directions() is None
    assert W.describe() == {"kind": "ball", "alpha": 0.1}


def test_box_support_and_gauge():
    """Box: h_W(eta) = sum |eta_i| l_i, gauge(x) = max |x_i| / l_i; coordinate directions suffice."""
    W = box([0.5, 2.0], 2)
    assert isinstance(W, Box)
    eta = np.array([[1.0, -1.0], [-3.0, 0.5]])
    np.testing.assert_allclose(W.support(eta), [2.5, 2.5], rtol=1e-15)
    np.testing.assert_allclose(W.gauge(np.array([[0.25, -3.0], [-0.5, 1.0]])), [1.5, 1.0], rtol=1e-15)
    np.testing.assert_array_equal(W.directions(), np.eye(2))
    assert W.describe() == {"kind": "box", "limits": [0.5, 2.0]}


def test_weighted_ball_support_and_gauge():
    """Weighted ball: h_W(eta) = |eta * scales|, gauge(x) = |x / scales|."""
    W = weighted_ball([0.5, 2.0], 2)
    np.testing.assert_allclose(W.support(np.array([3.0, 2.0])), np.hypot(1.5, 4.0), rtol=1e-15)
    np.testing.assert_allclose(W.gauge(np.array([1.5, -8.0])), 5.0, rtol=1e-15)
    assert W.describe() == {"kind": "weighted-ball", "scales": [0.5, 2.0]}


@settings(max_examples=examples(60), deadline=None)
@given(st.sampled_from(["ball", "weighted-ball", "box"]), sizes, vectors, vectors)
def test_region_support_is_the_max_of_eta_x_over_W(kind, size, eta, x):
    """For every region: the support is attained at a boundary point (gauge 1), bounds eta.x on W,
    the gauge is positively homogeneous, and eta.x <= gauge(x) h_W(eta) (duality)."""
    if kind == "ball":
        W = ball(float(size[0]), 2)
        s = np.full(2, size[0])
    elif kind == "weighted-ball":
        W = weighted_ball(size, 2)
        s = size
    else:
        W = box(size, 2)
    if np.linalg.norm(eta) < 1e-6:
        eta = np.array([1.0, 0.0])
    h = float(W.support(eta))
    # The maximiser of eta.x over W, derived independently.
    if kind == "box":
        x_star = np.where(eta >= 0, 1.0, -1.0) * size
    else:
        x_star = s**2 * eta / np.linalg.norm(s * eta)
    assert float(W.gauge(x_star)) == pytest.approx(1.0, rel=1e-12)
    assert float(eta @ x_star) == pytest.approx(h, rel=1e-12)
    # Duality: eta.x <= gauge(x) h(eta) for every x; equality at x_star.
    gx = float(W.gauge(x))
    assert float(eta @ x) <= gx * h * (1 + 1e-12) + 1e-12
    # Positive homogeneity and symmetry.
    assert float(W.gauge(-2.5 * x)) == pytest.approx(2.5 * gx, rel=1e-12, abs=1e-300)
    assert float(W.support(-3.0 * eta)) == pytest.approx(3.0 * h, rel=1e-12)


def test_zero_eigenvalue_from_rounding_is_not_stable():
    """An axis built with eigenvalues {-1, 0} is neutral, not Hurwitz: its zero eigenvalue stays 0."""
    A = [[-1.0538153440786824, 0.5363583989475796], [-0.10573421698675084, 0.05381534407868266]]
    B = [1.4486002867036032, 0.9910407767082636]
    assert abs(np.trace(A) + 1.0) < 1e-15 and abs(np.linalg.det(A)) < 1e-15  # eigenvalues -1 and 0
    m = AxisModel.build(A, B, 1.0, 0.5, alpha=1.0)
    assert not m.hurwitz
    assert m.unstable_modes.size == 0
