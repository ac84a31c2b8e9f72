"""Tests for fleet_sim.streams: xoshiro256++ bits, ziggurat normals, per-drone streams."""

from __future__ import annotations

import math

import numpy as np
from scipy import stats

from fleet_sim import wind
from fleet_sim.streams import _LAYERS, _R, _V, ZIG_F, ZIG_K, ZIG_W, DroneStreams, _next

MASK = (1 << 64) - 1


def xoshiro256pp(state, n):
    """The reference algorithm (Blackman & Vigna) on Python integers."""
    s = [int(v) for v in state]
    out = []
    for _ in range(n):
        rotl = lambda x, k: ((x << k) | (x >> (64 - k))) & MASK  # noqa: E731
        out.append((rotl((s[0] + s[3]) & MASK, 23) + s[0]) & MASK)
        t = (s[1] << 17) & MASK
        s[2] ^= s[0]
        s[3] ^= s[1]
        s[1] ^= s[2]
        s[0] ^= s[3]
        s[2] ^= t
        s[3] = rotl(s[3], 45)
    return out


def test_bits_follow_the_reference_algorithm():
    state = [np.uint64(v) for v in (1, 2, 3, 4)]
    expected = xoshiro256pp([1, 2, 3, 4], 500)
    assert expected[0] == 41943041  # rotl(1 + 4, 23) + 1
    got = []
    s = tuple(state)
    for _ in range(500):
        r, *s = _next(*s)
        s = [np.uint64(v) for v in s]  # keep the compiled function on 64-bit unsigned words
        got.append(int(r))
    assert got == expected


def test_ziggurat_layers_have_equal_areas():
    """Marsaglia & Tsang's construction: every layer (the base strip with its tail
    included) has the area v; the top layer ends at the mode."""
    x = ZIG_W * 2.0**52  # right edge of each layer's rectangle
    areas = x[1:] * (ZIG_F[:-1] - ZIG_F[1:])
    np.testing.assert_allclose(areas, _V, rtol=1e-8)
    tail = math.sqrt(math.pi / 2) * math.erfc(_R / math.sqrt(2))
    assert math.isclose(_R * math.exp(-0.5 * _R**2) + tail, _V, rel_tol=1e-8)  # the base strip
    assert x[-1] == _R and ZIG_F[0] == 1.0 and ZIG_K.size == ZIG_W.size == ZIG_F.size == _LAYERS
    assert np.all(np.diff(x[1:]) > 0) and np.all(np.diff(ZIG_F) < 0)


def test_normals_are_standard_normal():
    """Moments, the Kolmogorov-Smirnov distance, a fine-binned chi-square (the wedges)
    and the tail beyond r (its own sampling path), on 5e6 numbers."""
    v = DroneStreams(np.random.default_rng(2024), 100).standard_normal(10_000, 5).ravel()
    n = v.size
    assert abs(v.mean()) < 5 / math.sqrt(n)
    assert abs(v.var() - 1) < 5 * math.sqrt(2 / n)
    assert abs(stats.skew(v)) < 5 * math.sqrt(6 / n)
    assert abs(stats.kurtosis(v)) < 5 * math.sqrt(24 / n)
    ks = stats.kstest(v[:1_000_000], "norm")
    assert ks.pvalue > 1e-3, ks
    edges = np.linspace(-4.5, 4.5, 181)
    counts, _ = np.histogram(v, edges)
    expected = np.diff(stats.norm.cdf(edges)) * n
    chi2 = float(((counts - expected) ** 2 / expected).sum())
    dof = edges.size - 2
    assert chi2 < dof + 5 * math.sqrt(2 * dof), chi2
    for c in (_R, 4.0):
        beyond = int(np.count_nonzero(np.abs(v) > c))
        mean = 2 * stats.norm.sf(c) * n
        assert abs(beyond - mean) < 5 * math.sqrt(mean), (c, beyond, mean)


def test_streams_do_not_depend_on_blocking_and_are_seeded():
    a = DroneStreams(np.random.default_rng(7), 30)
    b = DroneStreams(np.random.default_rng(7), 30)
    one = a.standard_normal(40, 5)
    parts = np.concatenate([b.standard_normal(k, 5) for k in (1, 12, 27)])
    np.testing.assert_array_equal(one, parts)
    np.testing.assert_array_equal(a.state, b.state)
    other = DroneStreams(np.random.default_rng(8), 30).standard_normal(40, 5)
    assert not np.array_equal(one, other)
    # drones' streams are uncorrelated
    c = np.corrcoef(DroneStreams(np.random.default_rng(9), 20).standard_normal(5000, 5)
                    .transpose(1, 0, 2).reshape(20, -1))
    assert np.abs(c[~np.eye(20, dtype=bool)]).max() < 5 / math.sqrt(25_000)


def test_dryden_threads_give_the_serial_numbers():
    """The turbulence filter runs drone by drone in threads: the same numbers as on one."""
    model = wind.make_wind({"model": "dryden", "altitude": 10.0}, drones=64, dt=0.01,
                           rng=np.random.default_rng(3))
    args = [model.streams.state, model._s, model._G, model._lam[:, 0], model._lam_dt[:, 0],
            model._c_z, model.axes, model._mean]
    outs = []
    for kernel in (wind._dryden_serial, wind._dryden_parallel):
        copies = [a.copy() for a in args]
        out = np.empty((50, 64, 3))
        kernel(50, *copies, out, ZIG_K, ZIG_W, ZIG_F)
        outs.append((out, copies[0], copies[1]))
    for serial, threaded in zip(*outs):
        np.testing.assert_array_equal(serial, threaded)
