"""WGS-84 geodetic coordinates to the local NED frame of torchins, and back.

Reference trajectories from post-processed GNSS/INS come as latitude, longitude and ellipsoidal height. The
navigation frame of torchins is a local, Cartesian, non-rotating NED frame; here it is the tangent frame at an
origin (`geodetic_to_ned`): positions are the ECEF differences to the origin, rotated into its north, east and
down axes (exact, no flat-Earth approximation), and attitudes given against the local NED frame at each sample
are rotated into the origin's (`attitude_to_origin`), the two frames differing by the angle the Earth's
curvature turns between them (about 1.6e-4 rad per km).

All functions take and return NumPy float64 arrays; angles in radians, lengths in metres.
"""
from __future__ import annotations

__all__ = ["WGS84_A", "WGS84_B", "WGS84_E2", "WGS84_F", "attitude_from_origin", "attitude_to_origin",
           "ecef_to_geodetic", "ecef_to_ned_matrix", "geodetic_to_ecef", "geodetic_to_ned", "ned_to_geodetic"]

import numpy as np

WGS84_A = 6378137.0
"""WGS-84 semi-major axis, m (NIMA TR8350.2, Table 3.1)."""
WGS84_F = 1.0 / 298.257223563
"""WGS-84 flattening."""
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)
"""First eccentricity squared."""
WGS84_B = WGS84_A * (1.0 - WGS84_F)
"""Semi-minor axis, m (6356752.314245...)."""


def geodetic_to_ecef(lat, lon, h) -> np.ndarray:
    """ECEF position `(..., 3)` m of geodetic latitude `lat`, longitude `lon` (rad) and height `h` above the
    WGS-84 ellipsoid (m), arrays of one shape `(...)`."""
    lat, lon, h = (np.asarray(v, dtype=np.float64) for v in (lat, lon, h))
    s, c = np.sin(lat), np.cos(lat)
    n = WGS84_A / np.sqrt(1.0 - WGS84_E2 * s * s)  # prime-vertical radius of curvature
    return np.stack(((n + h) * c * np.cos(lon), (n + h) * c * np.sin(lon), (n * (1.0 - WGS84_E2) + h) * s), -1)


def ecef_to_geodetic(xyz) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(lat rad, lon rad, h m) of ECEF positions `(..., 3)` m; iterated to convergence (below 1e-12 rad and
    1e-6 m for heights within +-1000 km of the ellipsoid)."""
    xyz = np.asarray(xyz, dtype=np.float64)
    x, y, z = xyz[..., 0], xyz[..., 1], xyz[..., 2]
    lon = np.arctan2(y, x)
    p = np.hypot(x, y)
    lat = np.arctan2(z, p * (1.0 - WGS84_E2))
    for _ in range(8):
        lat = _update(lat, p, z)[0]
    return lat, lon, _update(lat, p, z)[1]


def _update(lat, p, z):
    """One fixed-point step: the height along the normal at `lat` (well conditioned at every latitude, the
    poles included), then the latitude of the point at that height."""
    s = np.sin(lat)
    w = np.sqrt(1.0 - WGS84_E2 * s * s)
    h = p * np.cos(lat) + z * s - WGS84_A * w
    n = WGS84_A / w
    return np.arctan2(z, p * (1.0 - WGS84_E2 * n / (n + h))), h


def ecef_to_ned_matrix(lat, lon) -> np.ndarray:
    """Rotation `(..., 3, 3)` from ECEF to the local NED axes at (`lat`, `lon`) rad: rows north, east, down."""
    lat, lon = np.asarray(lat, dtype=np.float64), np.asarray(lon, dtype=np.float64)
    sl, cl, so, co = np.sin(lat), np.cos(lat), np.sin(lon), np.cos(lon)
    z = np.zeros_like(sl)
    return np.stack((np.stack((-sl * co, -sl * so, cl), -1),
                     np.stack((-so, co, z), -1),
                     np.stack((-cl * co, -cl * so, -sl), -1)), -2)


def geodetic_to_ned(lat, lon, h, origin) -> np.ndarray:
    """NED positions `(..., 3)` m of geodetic points (rad, rad, m) in the tangent frame at `origin` =
    (lat0 rad, lon0 rad, h0 m)."""
    lat0, lon0, h0 = (float(v) for v in origin)
    d = geodetic_to_ecef(lat, lon, h) - geodetic_to_ecef(lat0, lon0, h0)
    return d @ ecef_to_ned_matrix(lat0, lon0).T


def ned_to_geodetic(p, origin) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Inverse of `geodetic_to_ned`: (lat rad, lon rad, h m) of NED positions `p (..., 3)` m at `origin`."""
    lat0, lon0, h0 = (float(v) for v in origin)
    xyz = np.asarray(p, dtype=np.float64) @ ecef_to_ned_matrix(lat0, lon0) + geodetic_to_ecef(lat0, lon0, h0)
    return ecef_to_geodetic(xyz)


def attitude_to_origin(R, lat, lon, origin) -> np.ndarray:
    """Body-to-NED rotations `R (T, 3, 3)`, each against the local NED frame at its own (lat, lon) rad, as
    body-to-NED of the origin's frame: `C_0 C_k^T R_k` with `C` = `ecef_to_ned_matrix`."""
    c0 = ecef_to_ned_matrix(float(origin[0]), float(origin[1]))
    ck = ecef_to_ned_matrix(lat, lon)
    return c0 @ np.swapaxes(ck, -1, -2) @ np.asarray(R, dtype=np.float64)


def attitude_from_origin(R, lat, lon, origin) -> np.ndarray:
    """Inverse of `attitude_to_origin`: body-to-local-NED at each sample from body-to-NED of the origin."""
    c0 = ecef_to_ned_matrix(float(origin[0]), float(origin[1]))
    ck = ecef_to_ned_matrix(lat, lon)
    return ck @ c0.T @ np.asarray(R, dtype=np.float64)
