"""One random stream per drone, compiled: xoshiro256++ bits and ziggurat normals.

The Dryden turbulence needs five standard normal numbers per drone and step, the
largest share of a simulation step for big fleets. Drawn inside the compiled
filter loop, from a stream that belongs to the drone, they need no temporary
arrays and can be made on all cores, and the numbers a drone gets do not depend
on how drones are split over threads or steps over blocks.

* Bits: xoshiro256++ (Blackman & Vigna, "Scrambled linear pseudorandom number
  generators", ACM TOMS 47(4), 2021), a 256-bit state per drone, seeded from the
  caller's ``numpy.random.Generator``.
* Normals: the ziggurat method of Marsaglia & Tsang ("The ziggurat method for
  generating random variables", J. Stat. Softw. 5(8), 2000) with 256 layers and
  52-bit abscissae, as in NumPy's ``standard_normal``: one 64-bit draw gives the
  layer (8 bits), the sign (1 bit) and the abscissa (52 bits); about 1.5 % of draws
  go on to the wedge or tail tests.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from policies._kernels import INNER

__all__ = ["DroneStreams", "next_normal", "ZIG_K", "ZIG_W", "ZIG_F"]

_LAYERS = 256
_R = 3.6541528853610088  # start of the tail, for 256 layers
_V = 0.00492867323399  # area of every layer (base strip with the tail included)


def _ziggurat_tables():
    """Layer tables ``k`` (int64), ``w``, ``f`` of Marsaglia & Tsang for f(x) = exp(-x^2/2).

    Layer 0 is the base strip (``x < v / f(r)``, with the tail beyond ``r``); layer
    ``i`` spans ``0 <= x < x_i`` between the heights ``f[i]`` and ``f[i - 1]``, and
    ``k[i] = 2^52 x_{i-1} / x_i`` marks the part wholly under the curve.
    """
    m = 2.0**52
    k = np.zeros(_LAYERS, dtype=np.int64)
    w = np.zeros(_LAYERS)
    f = np.zeros(_LAYERS)
    dn = tn = _R
    q = _V / math.exp(-0.5 * dn * dn)
    k[0] = int(dn / q * m)
    w[0], w[-1] = q / m, dn / m
    f[0], f[-1] = 1.0, math.exp(-0.5 * dn * dn)
    for i in range(_LAYERS - 2, 0, -1):
        dn = math.sqrt(-2.0 * math.log(_V / dn + math.exp(-0.5 * dn * dn)))
        k[i + 1] = int(dn / tn * m)
        tn = dn
        f[i] = math.exp(-0.5 * dn * dn)
        w[i] = dn / m
    return k, w, f


ZIG_K, ZIG_W, ZIG_F = _ziggurat_tables()


@njit(cache=True, inline="always")
def _rotl(x, k):
    return (x << np.uint64(k)) | (x >> np.uint64(64 - k))


@njit(cache=True, inline="always")
def _next(s0, s1, s2, s3):
    """One xoshiro256++ output and the next state."""
    out = _rotl(s0 + s3, 23) + s0
    t = s1 << np.uint64(17)
    s2 ^= s0
    s3 ^= s1
    s1 ^= s2
    s0 ^= s3
    s2 ^= t
    s3 = _rotl(s3, 45)
    return out, s0, s1, s2, s3


@njit(cache=True, inline="always")
def _uniform(s0, s1, s2, s3):
    """A uniform number in (0, 1) (53 bits) and the next state."""
    r, s0, s1, s2, s3 = _next(s0, s1, s2, s3)
    return (float(r >> np.uint64(11)) + 0.5) * (1.0 / 9007199254740992.0), s0, s1, s2, s3


@njit(cache=True, error_model="numpy", inline="always")
def next_normal(s0, s1, s2, s3, K, W, F):
    """One standard normal number and the next state (``K, W, F``: the ziggurat tables).

    Inlined where it is called, but only the first draw: the rest (:func:`_normal_rest`,
    about 1 % of the draws) is a call, so a kernel that draws five normals a step does
    not compile the tail and the wedge five times."""
    x, idx, inside, s0, s1, s2, s3 = _draw(s0, s1, s2, s3, K, W)
    if inside:
        return x, s0, s1, s2, s3
    return _normal_rest(x, idx, s0, s1, s2, s3)


@njit(cache=True, error_model="numpy", inline="always")
def _draw(s0, s1, s2, s3, K, W):
    """One ziggurat draw: ``x``, its layer ``idx``, whether it lies inside the layer's
    rectangle (about 99 % of draws; ``x`` is then the normal number), and the next state."""
    r, s0, s1, s2, s3 = _next(s0, s1, s2, s3)
    idx = np.int64(r & np.uint64(0xFF))
    rabs = np.int64(r >> np.uint64(12))
    x = float(rabs) * W[idx]
    if (r >> np.uint64(8)) & np.uint64(1):
        x = -x
    return x, idx, rabs < K[idx], s0, s1, s2, s3


@njit(cache=True, error_model="numpy", **INNER)
def _normal_rest(x, idx, s0, s1, s2, s3):
    """:func:`next_normal` after a draw ``x`` of layer ``idx`` outside the layer's
    rectangle (the tables are the module's: scalars only cross the call)."""
    K, W, F = ZIG_K, ZIG_W, ZIG_F
    while True:
        if idx == 0:  # the tail beyond r (Marsaglia 1964), on the side of x
            while True:
                u1, s0, s1, s2, s3 = _uniform(s0, s1, s2, s3)
                u2, s0, s1, s2, s3 = _uniform(s0, s1, s2, s3)
                xx = -math.log(u1) / _R
                yy = -math.log(u2)
                if yy + yy > xx * xx:
                    return (-(_R + xx) if x < 0.0 else _R + xx), s0, s1, s2, s3
        u, s0, s1, s2, s3 = _uniform(s0, s1, s2, s3)
        if F[idx] + u * (F[idx - 1] - F[idx]) < math.exp(-0.5 * x * x):  # the wedge
            return x, s0, s1, s2, s3
        x, idx, inside, s0, s1, s2, s3 = _draw(s0, s1, s2, s3, K, W)  # a new draw
        if inside:
            return x, s0, s1, s2, s3


@njit(cache=True, error_model="numpy")
def _fill(state, out, K, W, F):
    """Stream ``d`` fills ``out[:, d, :]`` step by step (row-major within a step)."""
    n, drones, width = out.shape
    for d in range(drones):
        s0, s1, s2, s3 = state[d, 0], state[d, 1], state[d, 2], state[d, 3]
        for k in range(n):
            for c in range(width):
                out[k, d, c], s0, s1, s2, s3 = next_normal(s0, s1, s2, s3, K, W, F)
        state[d, 0], state[d, 1], state[d, 2], state[d, 3] = s0, s1, s2, s3


class DroneStreams:
    """One xoshiro256++ stream per drone (its state: four 64-bit words).

    Parameters
    ----------
    rng : numpy.random.Generator
        Seeds the streams (draws ``(drones, 4)`` 64-bit integers once).
    drones : int
        Number of streams.

    Attributes
    ----------
    state : ndarray of uint64, shape (drones, 4)
        Advanced in place by :meth:`standard_normal` and by compiled code that
        draws with :func:`next_normal`.
    """

    def __init__(self, rng: np.random.Generator, drones: int):
        state = rng.integers(0, np.iinfo(np.uint64).max, size=(drones, 4), dtype=np.uint64, endpoint=True)
        state[~state.any(axis=1), 0] = 1  # the all-zero state is the one xoshiro cannot leave
        self.state = state

    def standard_normal(self, steps: int, width: int) -> np.ndarray:
        """The next ``steps`` x ``width`` normal numbers of every stream, shape (steps, drones, width)."""
        out = np.empty((steps, self.state.shape[0], width))
        _fill(self.state, out, ZIG_K, ZIG_W, ZIG_F)
        return out
