"""Local NED positions to latitude, longitude and altitude around a home point.

A fleet flies within a few kilometres of its home point, so a flat-earth (local
tangent plane) conversion is used: a north offset of ``dn`` m is ``dn / M`` rad of
latitude and an east offset ``de`` m is ``de / (N cos(lat0))`` rad of longitude,
where ``M`` and ``N`` are the WGS-84 meridian and prime-vertical radii of curvature
at the home latitude ``lat0``:

    M = a (1 - e^2) / (1 - e^2 sin^2 lat0)^(3/2),    N = a / sqrt(1 - e^2 sin^2 lat0)

(``a`` = 6378137 m, ``e^2 = f (2 - f)``, ``f`` = 1/298.257223563). Altitude is
``alt0 - down``. Within 1 km of home the horizontal error of the flat-earth
conversion is below about 0.1 m (it grows with the square of the distance).

Drones of a fleet each hold their own point: :func:`grid_offsets` places drone ``i``
on a square grid around home, so a fleet at rest appears as a grid on a map.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["WGS84_A", "WGS84_F", "DEFAULT_HOME", "check_home", "radii", "ned_to_geodetic",
           "geodetic_to_ned", "grid_offsets"]

WGS84_A = 6_378_137.0
"""WGS-84 semi-major axis, m."""
WGS84_F = 1.0 / 298.257223563
"""WGS-84 flattening."""
_E2 = WGS84_F * (2.0 - WGS84_F)

DEFAULT_HOME = (-35.363261, 149.165230, 584.0)
"""Default home ``[lat_deg, lon_deg, alt_m]`` (MSL): ArduPilot SITL's default location
(Canberra Model Aircraft Club), where ground stations' maps are usually tested."""


def check_home(home) -> tuple[float, float, float]:
    """``home`` as ``(lat_deg, lon_deg, alt_m)``; ``ValueError`` if it is not a point on Earth
    where a flat-earth conversion holds (``|lat| <= 85``, ``|lon| <= 180``, finite altitude)."""
    values = np.asarray(home, dtype=float)
    if values.shape != (3,) or not np.all(np.isfinite(values)):
        raise ValueError(f"home must be [lat_deg, lon_deg, alt_m], three finite numbers: {home!r}")
    lat, lon, alt = (float(v) for v in values)
    if not -85.0 <= lat <= 85.0:
        raise ValueError(f"home latitude must be in -85..85 degrees: {lat!r}")
    if not -180.0 <= lon <= 180.0:
        raise ValueError(f"home longitude must be in -180..180 degrees: {lon!r}")
    return lat, lon, alt


def radii(lat_deg: float) -> tuple[float, float]:
    """WGS-84 meridian and prime-vertical radii of curvature ``(M, N)`` at ``lat_deg``, m."""
    s = math.sin(math.radians(lat_deg))
    w = 1.0 - _E2 * s * s
    return WGS84_A * (1.0 - _E2) / w ** 1.5, WGS84_A / math.sqrt(w)


def ned_to_geodetic(ned, home=DEFAULT_HOME) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Latitude, longitude (degrees) and altitude (m, as home's) of NED positions.

    Parameters
    ----------
    ned : array_like, shape (..., 3)
        North, east, down from home, m.
    home : sequence of 3 floats
        ``[lat_deg, lon_deg, alt_m]``.

    Returns
    -------
    lat_deg, lon_deg, alt_m : ndarray, shape (...)
    """
    lat0, lon0, alt0 = check_home(home)
    p = np.asarray(ned, dtype=float)
    M, N = radii(lat0)
    lat = lat0 + np.degrees(p[..., 0] / M)
    lon = lon0 + np.degrees(p[..., 1] / (N * math.cos(math.radians(lat0))))
    return lat, (lon + 180.0) % 360.0 - 180.0, alt0 - p[..., 2]


def geodetic_to_ned(lat_deg, lon_deg, alt_m, home=DEFAULT_HOME) -> np.ndarray:
    """NED positions (m) of latitudes, longitudes (degrees) and altitudes (m): the inverse
    of :func:`ned_to_geodetic`. Shape ``(..., 3)``."""
    lat0, lon0, alt0 = check_home(home)
    M, N = radii(lat0)
    dlon = (np.asarray(lon_deg, dtype=float) - lon0 + 180.0) % 360.0 - 180.0
    north = np.radians(np.asarray(lat_deg, dtype=float) - lat0) * M
    east = np.radians(dlon) * N * math.cos(math.radians(lat0))
    return np.stack(np.broadcast_arrays(north, east, alt0 - np.asarray(alt_m, dtype=float)), axis=-1)


def grid_offsets(n: int, spacing: float = 5.0) -> np.ndarray:
    """North and east offsets (m) of ``n`` drones on a square grid centred on home.

    Drone ``i`` is in row ``i // k`` (rows run from north to south) and column ``i % k``
    (west to east) of a ``k x k`` grid, ``k = ceil(sqrt(n))``, ``spacing`` m apart.

    Returns
    -------
    ndarray, shape (n, 2)
    """
    if not spacing >= 0 or not math.isfinite(spacing):
        raise ValueError(f"spacing must be a finite distance >= 0 m: {spacing!r}")
    k = max(1, math.ceil(math.sqrt(n)))
    rows = -(-n // k)
    i = np.arange(n)
    north = ((rows - 1) / 2.0 - i // k) * spacing
    east = (i % k - (k - 1) / 2.0) * spacing
    return np.stack([north, east], axis=-1)
