"""Tests for fleet_sim.wind: conformance of every model, Dryden statistics, gusts, errors.

Reference values are recomputed here from the formulas of MIL-F-8785C and MIL-HDBK-1797
(Dryden low-altitude turbulence, 1-cosine gust; restated in docs/references.md, "Wind and
turbulence"), never copied from the module's output.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import signal

from conftest import examples

from fleet_sim.errors import InputError
from fleet_sim.streams import DroneStreams
from fleet_sim.wind import WIND_MODELS, WindModel, WindStatistics, covering_dmax, make_wind

FT = 0.3048  # m
KT = 1852.0 / 3600.0  # m/s

# One representative table per model; the conformance test insists every model has one.
TABLES = {
    "none": {"model": "none"},
    "constant": {"model": "constant", "velocity": [1.0, -2.0, 0.5]},
    "uniform": {"model": "uniform", "bound": [1.0, 2.0, 0.5], "mean": [3.0, 0.0, 0.0],
                "hold": 0.05},
    "dryden": {"model": "dryden", "mean": [5.0, 2.0, 0.0], "altitude": 20.0,
               "intensity": "moderate"},
    "gust": {"model": "gust", "amplitude": [4.0, -2.0, 1.0], "length": 5.0, "speed": 5.0,
             "start": 0.1, "period": 3.0, "stagger": 0.2},
}
RANDOM_MODELS = {"uniform", "dryden"}


def run(model: WindModel, steps: int, dt: float) -> np.ndarray:
    """Samples at t = k*dt, k = 0..steps-1; shape (steps, drones, 3)."""
    return np.stack([model.sample(k * dt) for k in range(steps)])


def run_blocks(model: WindModel, steps: int, dt: float, block: int) -> np.ndarray:
    """Blocks of ``block`` steps (the last one shorter) at t = k*dt; shape (steps, drones, 3)."""
    return np.concatenate([model.sample_block(k * dt, min(block, steps - k))
                           for k in range(0, steps, block)])


# A mix of blocks and single samples over steps 0..59: (first step, block size or None for
# one sample() call). Covers a block starting at the step just returned (repeated), single
# samples repeated, and gaps (steps 23-27, 48-49 never asked for).
MIXED_PLAN = [(0, 3), (2, None), (2, None), (2, 20), (21, 1), (22, None), (28, 7), (34, 13),
              (47, None), (50, 2), (51, 9)]


def build(table, *, drones=4, dt=0.01, seed=0):
    return make_wind(table, drones=drones, dt=dt, rng=np.random.default_rng(seed))


def dryden_reference(altitude_m: float, w20: float):
    """sigma_u, sigma_v, sigma_w (m/s) and L_u, L_v, L_w (m) from MIL-F-8785C low altitude."""
    h = min(max(altitude_m / FT, 10.0), 1000.0)
    L_w = h
    L_u = L_v = h / (0.177 + 0.000823 * h) ** 1.2
    sigma_w = 0.1 * w20
    sigma_u = sigma_v = sigma_w / (0.177 + 0.000823 * h) ** 0.4
    return (np.array([sigma_u, sigma_v, sigma_w]),
            np.array([L_u, L_v, L_w]) * FT)


def dryden_psd_hz(f, sigma, L, V):
    """One-sided PSD in (m/s)^2/Hz of u, v, w from the spatial spectra Phi(Omega).

    Phi is one-sided in Omega (rad/m); temporal omega = V Omega gives Phi(omega/V)/V per
    rad/s; per Hz multiply by 2 pi (d omega = 2 pi df).
    """
    Omega = 2 * np.pi * np.asarray(f)[:, None] / V
    a = (L * Omega) ** 2
    phi_u = sigma**2 * (2 * L / np.pi) / (1 + a)
    phi_vw = sigma**2 * (L / np.pi) * (1 + 3 * a) / (1 + a) ** 2
    phi = np.where(np.arange(3) == 0, phi_u, phi_vw)
    return 2 * np.pi * phi / V


# --------------------------------------------------------------------------------------
# Conformance


def test_every_model_has_a_conformance_table():
    assert set(TABLES) == set(WIND_MODELS)


@pytest.mark.parametrize("name", WIND_MODELS)
@pytest.mark.parametrize("drones", [1, 7])
def test_conformance(name, drones):
    dt, steps = 0.01, 60
    global_state = np.random.get_state()
    model = build(TABLES[name], drones=drones, dt=dt, seed=1)
    assert isinstance(model, WindModel)
    a = run(model, steps, dt)
    assert a.shape == (steps, drones, 3)
    assert a.dtype == np.float64
    assert np.all(np.isfinite(a))

    # Same seed, same sequence; different seed: different iff the model is random.
    b = run(build(TABLES[name], drones=drones, dt=dt, seed=1), steps, dt)
    np.testing.assert_array_equal(a, b)
    c = run(build(TABLES[name], drones=drones, dt=dt, seed=2), steps, dt)
    assert (not np.array_equal(a, c)) == (name in RANDOM_MODELS)

    # No global random state used.
    after = np.random.get_state()
    assert all(np.array_equal(x, y) for x, y in zip(global_state, after))

    # The caller may scribble on the returned array without changing the model.
    out = model.sample(steps * dt)
    kept = out.copy()
    out[:] = np.nan
    np.testing.assert_array_equal(model.sample(steps * dt), kept)

    # Blocks: the same numbers as single steps, bitwise, for any block size.
    for block in (1, 7, 20, steps):
        blocks = run_blocks(build(TABLES[name], drones=drones, dt=dt, seed=1), steps, dt, block)
        assert blocks.shape == (steps, drones, 3) and blocks.dtype == np.float64
        np.testing.assert_array_equal(blocks, a)
    # ... and any mix of blocks and single samples, with repeats and gaps.
    model = build(TABLES[name], drones=drones, dt=dt, seed=1)
    for k, size in MIXED_PLAN:
        got = model.sample(k * dt)[None] if size is None else model.sample_block(k * dt, size)
        np.testing.assert_array_equal(got, a[k:k + (size or 1)], err_msg=f"step {k}, {size}")
    # A block's array can be scribbled on too; the model stands at the block's last step.
    out = model.sample_block(60 * dt, 5)
    kept = out[-1].copy()
    out[:] = np.nan
    np.testing.assert_array_equal(model.sample(64 * dt), kept)
    np.testing.assert_array_equal(model.sample_block(64 * dt, 2)[0], kept)
    for bad in (0, -1, 2.0, True):
        with pytest.raises(ValueError, match="steps"):
            model.sample_block(70 * dt, bad)
    if name in RANDOM_MODELS:  # stateful: no going back, by a block or a sample
        with pytest.raises(ValueError, match="must not decrease"):
            model.sample_block(50 * dt, 3)
        with pytest.raises(ValueError, match="must not decrease"):
            model.sample(50 * dt)

    # Parameters can be read back, and cannot be changed; they state their statistics.
    assert isinstance(model.config, WindStatistics) and model.config.share_basis
    assert dataclasses.is_dataclass(model.config)
    assert model.config.name == name
    field = next(iter(dataclasses.fields(model.config)), None)
    if field is not None:
        with pytest.raises(dataclasses.FrozenInstanceError):
            setattr(model.config, field.name, 0)


PLAN_STEPS = 80


@st.composite
def plans(draw):
    """Calls over steps < PLAN_STEPS in order: (first step, block size or None for one
    sample()), each starting at the step last returned (a repeat), the next or later."""
    calls = draw(st.lists(st.tuples(st.sampled_from([0, 1, 1, 4]),
                                    st.one_of(st.none(), st.integers(1, 40))),
                          min_size=1, max_size=20))
    plan, k = [], 0  # k: the step the model stands at
    for skip, size in calls:
        first = k + skip
        if first + (size or 1) > PLAN_STEPS:
            break
        plan.append((first, size))
        k = first + (size or 1) - 1
    return plan


_PLAN_REFERENCE = {}


@pytest.mark.parametrize("name", WIND_MODELS)
@settings(max_examples=examples(25), deadline=None)
@given(plan=plans())
def test_any_mix_of_blocks_and_samples_matches_single_steps(name, plan):
    dt, drones = 0.01, 3
    if name not in _PLAN_REFERENCE:
        _PLAN_REFERENCE[name] = run(build(TABLES[name], drones=drones, dt=dt, seed=8),
                                    PLAN_STEPS, dt)
    a = _PLAN_REFERENCE[name]
    model = build(TABLES[name], drones=drones, dt=dt, seed=8)
    for k, size in plan:
        got = model.sample(k * dt)[None] if size is None else model.sample_block(k * dt, size)
        np.testing.assert_array_equal(got, a[k:k + (size or 1)], err_msg=f"step {k}, {size}")


@pytest.mark.parametrize("name", sorted(RANDOM_MODELS))
def test_long_blocks_and_gaps_match_single_steps(name):
    """Blocks and gaps longer than the models' internal chunks (65536 numbers) give the
    same numbers as single steps."""
    dt, drones, steps = 0.01, 7, 8000
    table = {**TABLES[name], "hold": dt} if name == "uniform" else TABLES[name]
    a = run(build(table, drones=drones, dt=dt, seed=5), steps, dt)
    model = build(table, drones=drones, dt=dt, seed=5)
    np.testing.assert_array_equal(model.sample_block(0.0, 3000), a[:3000])
    np.testing.assert_array_equal(model.sample_block(7000 * dt, 1000), a[7000:])  # gap 4000


def test_random_drones_are_independent():
    """Different drones get different wind from the random models."""
    for name in RANDOM_MODELS:
        a = run(build(TABLES[name], drones=3), 20, 0.01)
        assert not np.allclose(a[:, 0], a[:, 1])


def test_constant_and_none_values():
    np.testing.assert_array_equal(build({"model": "none"}, drones=2).sample(0.3), np.zeros((2, 3)))
    v = build({"model": "constant", "velocity": [1, -2, 0.5]}, drones=2).sample(1.7)
    np.testing.assert_array_equal(v, [[1, -2, 0.5], [1, -2, 0.5]])


# --------------------------------------------------------------------------------------
# Dryden


def test_dryden_parameters_follow_mil_f_8785c():
    for altitude, table_extra, w20 in [
        (5.0, {"intensity": "moderate"}, 30 * KT),
        (100.0, {"intensity": "severe"}, 45 * KT),
        (40.0, {"w20": 7.5}, 7.5),
        (1.0, {}, 15 * KT),  # below 10 ft: clamped; default intensity light
        (900.0, {"intensity": "light"}, 15 * KT),  # above 1000 ft: clamped
    ]:
        table = {"model": "dryden", "altitude": altitude, **table_extra}
        model = build(table)
        sigma, L = dryden_reference(altitude, w20)
        np.testing.assert_allclose(model.sigma, sigma, rtol=1e-12)
        np.testing.assert_allclose(model.length_scale, L, rtol=1e-12)
        assert model.config.w20 == pytest.approx(w20)
    # Clamping: everything below 10 ft behaves like 10 ft (L_w = 10 ft).
    assert build({"model": "dryden", "altitude": 0.0}).length_scale[2] == pytest.approx(10 * FT)


def test_dryden_advection_speed():
    assert build({"model": "dryden"}).V == 1.0
    assert build({"model": "dryden", "advection_speed": 2.5}).V == 2.5
    assert build({"model": "dryden", "mean": [3.0, 4.0, 12.0]}).V == pytest.approx(13.0)


@pytest.fixture(scope="module")
def dryden_run():
    """A long run with the mean wind along north (u = N, v = E, w = D)."""
    dt, steps, drones = 0.05, 8192, 250
    table = {"model": "dryden", "mean": [10.0, 0.0, 0.0], "altitude": 5.0,
             "intensity": "moderate"}
    model = build(table, drones=drones, dt=dt, seed=12345)
    return model, run(model, steps, dt), dt


def test_dryden_rms_matches_sigma(dryden_run):
    model, a, dt = dryden_run
    sigma, _ = dryden_reference(5.0, 30 * KT)
    turbulence = a - np.array([10.0, 0.0, 0.0])
    rms = np.sqrt(np.mean(turbulence**2, axis=(0, 1)))
    ratio = rms / sigma
    print(f"Dryden RMS / sigma (u, v, w): {np.round(ratio, 4)}")
    np.testing.assert_allclose(ratio, 1.0, atol=0.025)
    assert np.all(np.abs(np.mean(turbulence, axis=(0, 1))) < 0.05 * sigma)


def test_dryden_welch_spectrum_matches_analytic_psd(dryden_run):
    model, a, dt = dryden_run
    sigma, L = dryden_reference(5.0, 30 * KT)
    fs = 1.0 / dt
    f, S = signal.welch(a, fs=fs, nperseg=2048, axis=0)  # one-sided, (m/s)^2/Hz
    S = S.mean(axis=1)  # (freq, drones, 3) -> average over drones -> (freq, 3)
    expected = dryden_psd_hz(f, sigma, L, 10.0)
    np.testing.assert_allclose(model.psd(f), expected, rtol=1e-12)
    np.testing.assert_allclose(model.psd_rad(2 * np.pi * f) * 2 * np.pi, expected, rtol=1e-12)

    # Bands from 5 frequency bins up to fs/10 (aliasing of the sampled process is a
    # few % there), compared as band-averaged levels.
    edges = np.geomspace(5 * f[1], fs / 10, 9)
    errors = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        band = (f >= lo) & (f < hi)
        errors.append(np.log(S[band].mean(axis=0) / expected[band].mean(axis=0)))
    errors = np.array(errors)
    print(f"Dryden Welch vs analytic, max |log ratio| per component (u, v, w): "
          f"{np.round(np.abs(errors).max(axis=0), 4)}; per band:\n{np.round(errors, 3)}")
    assert np.all(np.abs(errors) < 0.15)


def test_dryden_psd_integrates_to_variance():
    model = build({"model": "dryden", "altitude": 30.0, "mean": [2.0, 0.0, 0.0]})
    f = np.geomspace(1e-7, 1e5, 400_001)
    integral = np.trapezoid(model.psd(f), f, axis=0)
    np.testing.assert_allclose(integral, model.sigma**2, rtol=1e-3)


def test_dryden_axes_follow_mean_wind():
    """u along the mean wind, v across it: told apart by their autocorrelation at lag T_u,
    exp(-1) for u (first order) and (1 - 1/2) exp(-1) for v (Dryden lateral)."""
    mean = np.array([6.0, 8.0, 0.0])  # V = 10 m/s, heading atan2(8, 6)
    dt, steps, drones = 0.2, 1000, 400
    model = build({"model": "dryden", "mean": mean.tolist(), "altitude": 5.0},
                  drones=drones, dt=dt, seed=7)
    a = run(model, steps, dt) - mean
    along = a @ np.array([0.6, 0.8, 0.0])
    across = a @ np.array([-0.8, 0.6, 0.0])
    T_u = model.length_scale[0] / model.V
    lag = round(T_u / dt)
    tau = lag * dt / T_u

    def rho(x):
        return np.mean(x[lag:] * x[:-lag]) / np.mean(x**2)

    assert rho(along) == pytest.approx(math.exp(-tau), abs=0.05)
    assert rho(across) == pytest.approx((1 - tau / 2) * math.exp(-tau), abs=0.05)
    assert np.abs(a.mean(axis=(0, 1))).max() < 0.1


@pytest.mark.parametrize("dt", [1e-4, 0.05, 2.0])
def test_dryden_stationary_at_any_step(dt):
    """Started stationary and discretised exactly: the RMS across drones is sigma at every
    step, for steps much shorter and much longer than the time constants."""
    drones, steps = 20_000, 20
    model = build({"model": "dryden", "altitude": 5.0, "mean": [0.0, 3.0, 0.0]},
                  drones=drones, dt=dt, seed=3)
    a = run(model, steps, dt) - np.array([0.0, 3.0, 0.0])
    sigma_ned = model.sigma[[1, 0, 2]]  # mean wind east: u = E, v = -N, w = D
    for k in (0, steps - 1):
        np.testing.assert_allclose(np.sqrt(np.mean(a[k] ** 2, axis=0)) / sigma_ned, 1.0,
                                   atol=0.03)


W20 = {"light": 15 * KT, "moderate": 30 * KT, "severe": 45 * KT}


def dryden_state_space_reference(table, drones, dt, steps, seed):
    """The textbook recurrence, drawing like the model (initial states from the
    generator, then five normals per step from each drone's stream): x_{k+1} = A_d x_k + G_d xi_k with
    A_d = expm(A dt), G_d = chol(Q_d) (Van Loan), x_0 = chol(P) xi_0, for u (first order)
    and v, w (H(s) = sigma sqrt(L/(pi V)) (1 + sqrt3 T s)/(1 + T s)^2 in controllable
    canonical form, noise intensity pi); NED wind, shape (steps, drones, 3)."""
    mean = np.array(table["mean"])
    sigma, L = dryden_reference(table["altitude"], W20[table["intensity"]])
    V = max(np.linalg.norm(mean), 1.0)
    c, s = mean[:2] / np.linalg.norm(mean[:2])
    axes = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    A, G, C, x = [], [], [], []
    rng = np.random.default_rng(seed)
    xi = rng.standard_normal((drones, 5))
    streams = DroneStreams(rng, drones)
    for i, cols in enumerate([[0], [1, 2], [3, 4]]):
        T, K = L[i] / V, sigma[i] * math.sqrt(L[i] / (math.pi * V))
        if i == 0:  # u: x' = -x/T + white noise of intensity 1, y = sigma sqrt(2/T) x
            a_c, b_c = np.array([[-1 / T]]), np.array([[1.0]])
            c_c = np.array([sigma[0] * math.sqrt(2 / T)])
        else:
            a_c = np.array([[0.0, 1.0], [-1 / T**2, -2 / T]])
            b_c = np.array([[0.0], [1.0]])
            c_c = np.array([K / T**2, K * math.sqrt(3) / T])
        n = a_c.shape[0]
        BQB = (math.pi if i else 1.0) * b_c @ b_c.T
        F = scipy.linalg.expm(np.block([[-a_c, BQB], [np.zeros((n, n)), a_c.T]]) * dt)
        Q_d = F[n:, n:].T @ F[:n, n:]
        P = scipy.linalg.solve_continuous_lyapunov(a_c, -BQB)
        A.append(scipy.linalg.expm(a_c * dt))
        G.append(np.linalg.cholesky(0.5 * (Q_d + Q_d.T)))
        C.append(c_c)
        x.append(xi[:, cols] @ np.linalg.cholesky(P).T)
    out = []
    for _ in range(steps):
        turbulence = np.column_stack([x[i] @ C[i] for i in range(3)])
        out.append(mean + turbulence @ axes.T)
        xi = streams.standard_normal(1, 5)[0]
        x = [x[i] @ A[i].T + xi[:, cols] @ G[i].T
             for i, cols in enumerate([[0], [1, 2], [3, 4]])]
    return np.stack(out)


def test_dryden_matches_the_state_space_recurrence():
    """Driven by the same normal numbers, the blocks follow the exact discretisation of the
    MIL-F-8785C filters step by step (to rounding)."""
    dt, drones, steps = 0.02, 5, 400
    table = TABLES["dryden"]
    expected = dryden_state_space_reference(table, drones, dt, steps, seed=9)
    got = run_blocks(build(table, drones=drones, dt=dt, seed=9), steps, dt, 37)
    scale = np.abs(expected - table["mean"]).max()
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12 * scale)


def test_uniform_draw_order():
    """The value of hold interval j is the j-th (drones, 3) uniform draw of the generator."""
    dt, drones, hold = 0.01, 3, 0.05
    bound, mean = np.array([1.0, 2.0, 0.5]), np.array([3.0, 0.0, 0.0])
    model = build(TABLES["uniform"], drones=drones, dt=dt, seed=4)
    rng = np.random.default_rng(4)
    draws = np.stack([mean + rng.uniform(-bound, bound, (drones, 3)) for _ in range(12)])
    got = model.sample_block(0.0, 60)
    np.testing.assert_array_equal(got, draws[np.arange(60) // round(hold / dt)])


def test_dryden_rejects_going_back_in_time():
    model = build({"model": "dryden"}, dt=0.1)
    model.sample(0.0)
    first = model.sample(0.5)
    np.testing.assert_array_equal(model.sample(0.5), first)
    with pytest.raises(ValueError):
        model.sample(0.2)


# --------------------------------------------------------------------------------------
# Uniform


def test_uniform_bounds_and_hold():
    bound, mean = np.array([1.0, 2.0, 0.5]), np.array([3.0, -1.0, 0.0])
    dt, hold, steps = 0.01, 0.1, 1000
    model = build({"model": "uniform", "bound": bound.tolist(), "mean": mean.tolist(),
                   "hold": hold}, drones=50, dt=dt)
    a = run(model, steps, dt) - mean
    assert np.all(np.abs(a) <= bound)
    assert np.all(np.abs(a).max(axis=(0, 1)) > 0.95 * bound)  # the range is used
    blocks = a.reshape(steps // 10, 10, 50, 3)  # hold = 10 steps
    assert np.all(blocks == blocks[:, :1])  # constant within a hold interval
    assert np.all(np.diff(blocks[:, 0], axis=0) != 0)  # redrawn at each multiple of hold


def test_uniform_hold_not_a_multiple_of_dt():
    dt, hold = 0.01, 0.025
    a = run(build({"model": "uniform", "hold": hold, "bound": 1.0}, drones=3, dt=dt), 200, dt)
    changed = np.any(a[1:] != a[:-1], axis=(1, 2))
    k = np.arange(1, 200)
    expected = (k * 10) // 25 != ((k - 1) * 10) // 25  # floor(k dt / hold) changes
    np.testing.assert_array_equal(changed, expected)


def test_uniform_scalar_bound():
    a = run(build({"model": "uniform", "bound": 0.5}, drones=20), 100, 0.01)
    assert np.all(np.abs(a) <= 0.5) and np.abs(a).max() > 0.45


# --------------------------------------------------------------------------------------
# Gust


def one_cosine(amplitude, x, d):
    return np.asarray(amplitude) / 2 * (1 - math.cos(math.pi * x / d))


def test_gust_profile_is_one_cosine():
    V_m, d, U, t0, mean = [4.0, -2.0, 1.0], 30.0, 5.0, 1.0, np.array([1.0, 0.0, 0.0])
    model = build({"model": "gust", "amplitude": V_m, "length": d, "speed": U, "start": t0,
                   "mean": mean.tolist()}, drones=1)
    np.testing.assert_allclose(model.sample(0.5)[0], mean)  # before the gust
    for t in (1.0, 1.7, 2.5, 4.0, 6.2, 7.0):  # x = U (t - t0) in [0, d]
        x = U * (t - t0)
        np.testing.assert_allclose(model.sample(t)[0], mean + one_cosine(V_m, x, d), atol=1e-12)
    np.testing.assert_allclose(model.sample(4.0)[0], mean + np.array(V_m) / 2)  # half way
    for t in (7.5, 100.0):  # past d_m: stays at V_m
        np.testing.assert_allclose(model.sample(t)[0], mean + V_m)


def test_gust_repeats_up_and_down():
    V_m, d, U, t0, P, hold = [0.0, 3.0, 0.0], 10.0, 5.0, 0.5, 10.0, 1.0
    model = build({"model": "gust", "amplitude": V_m, "length": d, "speed": U, "start": t0,
                   "period": P, "hold": hold}, drones=1)
    rise = d / U  # 2 s
    for s in (0.3, 1.0, 1.9):
        up = one_cosine(V_m, U * s, d)
        np.testing.assert_allclose(model.sample(t0 + s)[0], up, atol=1e-12)
        np.testing.assert_allclose(model.sample(t0 + 3 * P + s)[0], up, atol=1e-12)
        # Ramp down: (V_m/2)(1 - cos(pi x'/d)) with x' = x - U hold in [d, 2d].
        t = t0 + rise + hold + s
        x_prime = U * (t - t0) - U * hold
        np.testing.assert_allclose(model.sample(t)[0], one_cosine(V_m, x_prime, d), atol=1e-12)
    np.testing.assert_allclose(model.sample(t0 + rise + 0.5 * hold)[0], V_m)  # holding
    for s in (2 * rise + hold + 0.1, P - 0.1):  # between gusts
        np.testing.assert_allclose(model.sample(t0 + s)[0], 0.0, atol=1e-12)


def test_gust_stagger():
    stagger, drones = 0.7, 4
    table = {"model": "gust", "amplitude": [2.0, 0.0, -1.0], "length": 10.0, "speed": 4.0,
             "start": 0.2, "stagger": stagger}
    fleet = build(table, drones=drones)
    single = build(table, drones=1)
    for t in np.arange(0.0, 6.0, 0.13):
        v = fleet.sample(t)
        for i in range(drones):
            np.testing.assert_allclose(v[i], single.sample(t - i * stagger)[0], atol=1e-12)
    v = fleet.sample(0.2 + 0.5 * stagger)  # drone 0 has started, the others not yet
    assert v[0, 0] > 0 and np.all(v[1:] == 0)


# --------------------------------------------------------------------------------------
# Share of time beyond dmax: each model's own statistic against a long simulated sample


# Per model: (table, dt (s), drones, steps, checks (component, gain 1/s, dmax m/s^2)).
# The dmax values are picked so that the stated shares are neither 0 nor 1, except for
# the models that can only say 0 or 1.
SHARE_CASES = {
    "none": ({"model": "none"}, 0.01, 2, 100, [(0, 0.4, 0.0), (2, 0.5, 1.0)]),
    "constant": ({"model": "constant", "velocity": [3.0, -2.0, 0.5]}, 0.01, 2, 100,
                 [(0, 0.4, 1.0), (0, 0.4, 1.3), (1, 0.4, 0.5), (2, 0.5, 0.3)]),
    "uniform": ({"model": "uniform", "bound": [1.0, 2.0, 0.5], "mean": [3.0, 0.0, 0.0], "hold": 0.05},
                0.01, 100, 20_000, [(0, 1.0, 3.5), (1, 0.4, 0.4), (2, 1.0, 0.2), (0, -0.5, 1.2)]),
    "dryden": ({"model": "dryden", "mean": [6.0, 8.0, 0.0], "altitude": 5.0, "intensity": "moderate"},
               0.05, 200, 8_000, [(0, 0.4, 3.2), (1, 0.4, 4.0), (2, 0.5, 1.0), (1, 0.3, 1.5)]),
    "gust": ({"model": "gust", "amplitude": [4.0, -2.0, 1.0], "length": 5.0, "speed": 5.0,
              "start": 0.1, "period": 3.0, "hold": 0.4, "stagger": 0.2, "mean": [0.5, 0.0, 0.0]},
             0.002, 3, 300_000, [(0, 0.4, 0.8), (0, 0.4, 1.5), (1, 0.4, 0.3), (2, 1.0, 0.1)]),
}
SHARE_CASES["one-gust"] = ({"model": "gust", "amplitude": [3.0, 0.0, -2.0], "length": 10.0, "speed": 5.0,
                            "start": 1.0, "stagger": 0.5, "mean": [0.5, 0.0, 0.0]}, 0.01, 4, 20_000,
                           [(0, 0.4, 1.3), (0, 0.4, 1.5), (2, 0.5, 0.9), (1, 0.4, 0.0)])
_SHARE_SAMPLES: dict = {}


def test_every_model_states_its_share_beyond_dmax():
    assert set(WIND_MODELS) <= set(SHARE_CASES)


def simulated_share(name):
    """The model of ``SHARE_CASES[name]``, its sample (steps, drones, 3) and the tolerance on a share
    ``p`` measured from it: 0 for the constant models; a few standard errors for the random
    ones (independent draws per hold interval, or per two correlation times L_u/V for
    Dryden); for the gusts the error of a finite, sampled run (partial periods, the time
    before each drone's first gust, one step per crossing of dmax)."""
    if name in _SHARE_SAMPLES:
        return _SHARE_SAMPLES[name]
    table, dt, drones, steps, _ = SHARE_CASES[name]
    model = build(table, drones=drones, dt=dt, seed=21)
    sample = model.sample_block(0.0, steps)
    config = model.config
    if config.name in ("none", "constant"):
        tol = lambda p: 0.0  # noqa: E731
    elif config.name == "uniform":
        n = drones * steps * dt / config.hold
        tol = lambda p: 5 * math.sqrt(p * (1 - p) / n) + 1e-12  # noqa: E731
    elif config.name == "dryden":
        n = drones * steps * dt / (2 * model.length_scale.max() / model.V)
        tol = lambda p: 4 * math.sqrt(p * (1 - p) / n) + 1e-12  # noqa: E731
    else:
        T = steps * dt
        edge = (config.start + config.stagger * (drones - 1) + (config.period or config.rise_time)) / T
        crossings = 4 * dt / config.period if config.period else 0.0
        tol = lambda p: edge + crossings  # noqa: E731
    _SHARE_SAMPLES[name] = model, sample, tol
    return model, sample, tol


@pytest.mark.parametrize("name", list(SHARE_CASES))
def test_share_beyond_dmax_matches_a_long_sample(name):
    """Each config's stated share of time with |drag * w| > dmax equals the frequency in a
    long simulated sample of its model, within the sample's error."""
    model, sample, tol = simulated_share(name)
    for component, gain, dmax in SHARE_CASES[name][4]:
        p = model.config.share_beyond(component, gain, dmax)
        freq = float(np.mean(np.abs(gain * sample[:, :, component]) > dmax))
        print(f"{model.config.name}: component {component}, gain {gain}, dmax {dmax}: stated {p:.5f}, "
              f"simulated {freq:.5f} (tolerance {tol(p):.5f})")
        assert 0.0 <= p <= 1.0
        assert abs(freq - p) <= tol(p), (component, gain, dmax, p, freq)
        if model.config.name in ("uniform", "dryden") or getattr(model.config, "period", None):
            assert 0.02 < p < 0.98  # a real test of the distribution, not of 0 or 1


@pytest.mark.parametrize("name", list(SHARE_CASES))
@pytest.mark.parametrize("level", [0.9, 0.995])
def test_covering_dmax_is_the_quantile_of_d(name, level):
    """covering_dmax is the smallest dmax whose share beyond is at most 1 - level; for the
    random models the sample's |d| exceeds it about 1 - level of the time."""
    model, sample, tol = simulated_share(name)
    config = model.config
    for component, gain, _ in SHARE_CASES[name][4]:
        cover = covering_dmax(config, component, gain, level)
        assert config.share_beyond(component, gain, cover) <= 1 - level
        if cover > 0:
            assert config.share_beyond(component, gain, cover * (1 - 1e-9)) > 1 - level
        if config.name in ("uniform", "dryden"):
            freq = float(np.mean(np.abs(gain * sample[:, :, component]) > cover))
            assert abs(freq - (1 - level)) <= tol(1 - level), (component, gain, cover, freq)
        else:  # deterministic: the largest |d| of a long sample is within reach of it
            assert np.abs(gain * sample[:, :, component]).max() >= cover - 1e-9
    with pytest.raises(ValueError, match="level"):
        covering_dmax(config, 0, 0.4, 1.0)


def test_dryden_share_uses_the_ned_sigma_and_mean():
    """The NED component of Dryden wind is N(mean, s^2), s from the sigmas through the wind
    axes: the stated share is the Gaussian tail P(|N(drag m, (drag s)^2)| > dmax)."""
    from scipy.stats import norm

    config = build({"model": "dryden", "mean": [3.0, -4.0, 0.5], "w20": 9.0, "altitude": 30.0}).config
    sigma, _ = dryden_reference(30.0, 9.0)
    c, s = 3.0 / 5.0, -4.0 / 5.0  # u along the horizontal mean, v across it
    ned_sigma = [math.hypot(c * sigma[0], s * sigma[1]), math.hypot(s * sigma[0], c * sigma[1]), sigma[2]]
    for component, mean in enumerate([3.0, -4.0, 0.5]):
        assert config.component_sigma(component) == pytest.approx(ned_sigma[component], rel=1e-12)
        drag, dmax = 0.35, 1.1
        m, sd = drag * mean, drag * ned_sigma[component]
        expected = norm.sf(dmax, m, sd) + norm.cdf(-dmax, m, sd)
        assert config.share_beyond(component, drag, dmax) == pytest.approx(expected, rel=1e-9)


# --------------------------------------------------------------------------------------
# Errors


GUST = {"model": "gust", "amplitude": [1.0, 0.0, 0.0]}


@pytest.mark.parametrize("table, key, words", [
    ({"model": "dryden", "altitud": 5.0}, "wind.altitud", ["unknown key", "altitude"]),
    ({"model": "none", "velocity": [1, 2, 3]}, "wind.velocity", ["unknown key", "none"]),
    ({"model": "constant", "velocity": [1.0, 2.0]}, "wind.velocity", ["3", "2 items"]),
    ({"model": "constant", "velocity": 4.0}, "wind.velocity", ["list of 3"]),
    ({"model": "dryden", "mean": [1.0, "x", 0.0]}, "wind.mean", ["numbers"]),
    ({"model": "dryden", "mean": [1.0, math.inf, 0.0]}, "wind.mean", ["finite"]),
    ({**GUST, "length": -3.0}, "wind.length", ["> 0", "-3"]),
    ({**GUST, "speed": True}, "wind.speed", ["number"]),
    ({**GUST, "period": 5.0}, "wind.period", ["duration", "12"]),
    ({**GUST, "hold": 1.0}, "wind.hold", ["period"]),
    ({"model": "gust"}, "wind.amplitude", ["missing"]),
    ({"model": "dryden", "intensity": "light", "w20": 5.0}, "wind.w20", ["not both"]),
    ({"model": "dryden", "intensity": "strong"}, "wind.intensity", ["strong", "moderate"]),
    ({"model": "dryden", "altitude": math.nan}, "wind.altitude", ["finite"]),
    ({"model": "dryden", "advection_speed": 0.0}, "wind.advection_speed", ["> 0"]),
    ({"model": "uniform", "hold": "0.1"}, "wind.hold", ["number"]),
    ({"model": "uniform", "hold": 0.001}, "wind.hold", ["dt", "0.01"]),
    ({"model": "uniform", "bound": [1.0, -1.0, 0.0]}, "wind.bound", [">= 0"]),
    ({"model": "uniform", "bound": -1.0}, "wind.bound", [">= 0", "m/s"]),
    ({"model": "uniform", "bound": "x"}, "wind.bound", ["a number or a list of 3", "m/s"]),
    ({**GUST, "start": -1.0}, "wind.start", [">= 0", "(s)"]),
    ({**GUST, "amplitude": [1.0, 0.0, 0.0, 2.0]}, "wind.amplitude", ["4 items", "north"]),
    ({"model": "dryden", "w20": 5.0, "altitud": 5.0}, "wind.altitud",
     ["unknown key", "'dryden'", "intensity", "advection_speed"]),
    ({"model": "tornado"}, "wind.model", ["tornado", "dryden", "gust", "worst-case"]),
    ({"model": "worst-case"}, "wind.model", ["caller"]),
    ({"model": ["dryden"]}, "wind.model", ["dryden"]),
    ({"velocity": [0, 0, 0]}, "wind.model", ["missing", "constant"]),
    ({"model": "none", "beyond_dmax": "apply"}, "wind.beyond_dmax", ["no effect", "'none'"]),
    ({"model": "dryden", "beyond_dmax": "cut"}, "wind.beyond_dmax", ["apply", "clip", "'cut'"]),
    ({"model": "gust", "amplitude": [1.0, 0.0, 0.0], "beyond_dmax": True}, "wind.beyond_dmax", ["apply"]),
])
def test_bad_tables_raise_input_error(table, key, words):
    with pytest.raises(InputError) as info:
        build(table, dt=0.01)
    assert info.value.key == key
    assert str(info.value).startswith(f"{key}: ")
    for word in words:
        assert word in info.value.message, (word, info.value.message)


def test_config_reads_back_the_table():
    model = build({"model": "dryden", "w20": 7.5, "mean": [1, 2, 0], "altitude": 12})
    assert model.config.intensity is None
    assert model.config.w20 == 7.5
    assert model.config.mean == (1.0, 2.0, 0.0)
    assert model.config.altitude == 12.0
    assert build({"model": "dryden", "intensity": "severe"}).config.w20 == pytest.approx(45 * KT)
    gust = build({**GUST, "period": 20.0, "hold": 2.0}).config
    assert (gust.period, gust.hold, gust.amplitude) == (20.0, 2.0, (1.0, 0.0, 0.0))


def test_config_accepts_numpy_vectors():
    config = build({"model": "uniform", "bound": np.array([1, 2, 3]),
                    "mean": np.zeros(3)}).config
    assert (config.bound, config.mean) == ((1.0, 2.0, 3.0), (0.0, 0.0, 0.0))
    assert build({"model": "uniform", "bound": 0.5}).config.bound == (0.5, 0.5, 0.5)
