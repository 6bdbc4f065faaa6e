"""Reference trajectories from CSV files in local NED or WGS-84 geodetic coordinates.

    traj = read_trajectory_csv("flight.csv", angles="deg")                 # t,lat,lon,height,roll,pitch,yaw
    traj = read_trajectory_csv("flight.csv", angles="deg", origin=[46.5, 6.6, 400], resample=100)

Header (names in any order, case-insensitive): `t` (or `time`, s); the position either `north,east,down` (m,
local NED) or `lat,lon,height` (also `latitude`, `longitude`, `h`, `alt`, `altitude`; WGS-84, height above the
ellipsoid in m); the attitude `roll,pitch,yaw` (ZYX Euler angles, body to the local NED frame at each sample)
or `qw,qx,qy,qz`. Geodetic positions become NED positions in the tangent frame at `origin` (default: the
first sample) and attitudes are rotated into that frame (`torchins.geodetic`).

`angles`: the unit of latitude, longitude and Euler angles, "rad" or "deg". Left out, they are read as radians
and refused with the hint "angles in degrees?" when the attitude is evidently in degrees: a pitch beyond
+-pi/2, or a peak angular rate between samples above `MAX_RATE`; declare `angles: rad` for a vehicle that truly
turns faster.

Time stamps must be regular (within `torchins.trajectory.TIME_TOL` of the grid; every offending row is named),
unless `resample` is given: True (the mean rate) or a rate in Hz, onto which positions and attitudes are
interpolated (`torchins.trajectory.interpolate`).
"""
from __future__ import annotations

__all__ = ["ANGLE_UNITS", "FRAMES", "MAX_RATE", "MAX_SPEED", "MIN_FREQ", "check_angle_units",
           "check_time_and_position_units", "options", "read_trajectory_csv", "write_geodetic_csv"]

import math
import pathlib

import numpy as np
import torch

from . import geodetic, so3
from .errors import TorchinsError, bad_input, one_of
from .recordings import check_times, csv_lines
from .trajectory import MIN_SAMPLES, TIME_TOL, Trajectory, _read_table, interpolate, regular_grid

MAX_RATE = 10.0
"""Peak angular rate (rad/s, about 570 deg/s) above which undeclared angles are taken for degrees."""
MAX_SPEED = 3000.0
"""Peak speed (m/s, about Mach 9) above which positions are taken for another unit than metres."""
MIN_FREQ = 1.0
"""Sample rate (Hz) below which time stamps are taken for another unit than seconds (an IMU runs faster)."""
FRAMES = ("ned", "geodetic")
ANGLE_UNITS = {"rad": 1.0, "deg": math.pi / 180.0}
_ALIASES = {"time": "t", "latitude": "lat", "longitude": "lon", "h": "height", "alt": "height",
            "altitude": "height"}
_POSITION = {"ned": ("north", "east", "down"), "geodetic": ("lat", "lon", "height")}
_ATTITUDE = {"euler": ("roll", "pitch", "yaw"), "quat": ("qw", "qx", "qy", "qz")}


def _columns(header: list[str], where: str, line: str):
    """(frame, attitude kind) the header gives, or a message naming what it lacks."""
    names = set(header)
    frames = [f for f, cols in _POSITION.items() if set(cols) <= names]
    kinds = [k for k, cols in _ATTITUDE.items() if set(cols) <= names]
    if "t" not in names or len(frames) != 1 or len(kinds) != 1:
        raise bad_input(where, "header", line, "columns t,north,east,down,roll,pitch,yaw or t,north,east,down,qw,"
                                               "qx,qy,qz (geodetic: lat,lon,height for north,east,down)")
    return frames[0], kinds[0]


def check_angle_units(R: np.ndarray, t: np.ndarray, pitch: np.ndarray | None, where: str) -> None:
    """Refuse attitudes read as radians that are evidently degrees (module docstring); `R (T, 3, 3)`,
    `t (T,)` s, `pitch (T,)` rad or None."""
    if pitch is not None:
        k = int(np.argmax(np.abs(pitch)))
        if abs(pitch[k]) > math.pi / 2 + 1e-9:
            raise TorchinsError(f"{where}: pitch[{k}] = {pitch[k]:.6g} rad lies beyond +-pi/2: angles in degrees? "
                                "expected the unit given (angles: deg)")
    Rt = torch.from_numpy(np.ascontiguousarray(R))
    rate = so3.log(Rt[:-1].mT @ Rt[1:]).norm(dim=-1).numpy() / np.diff(t)
    k = int(np.argmax(rate))
    if rate[k] > MAX_RATE:
        raise TorchinsError(f"{where}: angular rate {rate[k]:.3g} rad/s between rows {k} and {k + 1} (above "
                            f"{MAX_RATE:g} rad/s): angles in degrees? expected the unit given (angles: deg, or "
                            "angles: rad for a vehicle that turns this fast)")


def check_time_and_position_units(t: np.ndarray, p: np.ndarray | None, where: str) -> None:
    """Refuse time stamps that are evidently not seconds (a rate below `MIN_FREQ`: "times in ms?") and NED
    positions that are evidently not metres (a speed above `MAX_SPEED`); `t (T,)`, `p (T, 3)` or None."""
    rate = (t.size - 1) / (t[-1] - t[0])
    if rate < MIN_FREQ:
        raise TorchinsError(f"{where}: t: {rate:.3g} samples per unit of t, an IMU rate below {MIN_FREQ:g} Hz if "
                            "t is in s: time stamps in ms? expected seconds")
    if p is not None:
        speed = np.linalg.norm(np.diff(p, axis=0), axis=-1) / np.diff(t)
        k = int(np.argmax(speed))
        if speed[k] > MAX_SPEED:
            raise TorchinsError(f"{where}: speed {speed[k]:.3g} m/s between rows {k} and {k + 1} (above "
                                f"{MAX_SPEED:g} m/s): positions in mm or another unit? expected metres")


def read_trajectory_csv(path, angles: str | None = None, origin=None, resample=None, name: str | None = None,
                        frame: str | None = None) -> Trajectory:
    """Read a trajectory CSV in NED or geodetic coordinates (module docstring) as a `Trajectory` in local NED.

    angles: "rad", "deg" or None (radians, checked). origin: (lat, lon, height) of the NED origin, lat/lon in
    the `angles` unit, height m; None: the first sample (geodetic files only). resample: None/False (regular
    stamps required), True (the mean rate) or a rate in Hz. frame: "ned" or "geodetic" to insist on one
    (default: what the header gives).
    """
    path = pathlib.Path(path)
    where = str(path)
    if angles is not None and angles not in ANGLE_UNITS:
        raise bad_input(where, "angles", angles, one_of(ANGLE_UNITS))
    lines = csv_lines(path, where, "t,north,east,down,roll,pitch,yaw or t,lat,lon,height,roll,pitch,yaw")
    raw = [c.strip().lower() for c in lines[0].split(",")]
    header = [_ALIASES.get(c, c) for c in raw]
    found, kind = _columns(header, where, lines[0])
    if frame is not None and frame != found:
        raise bad_input(where, "frame", frame, f"the header's {found} columns ({','.join(_POSITION[found])})")
    data = _read_table(lines, header, where)
    if data.shape[0] < MIN_SAMPLES:
        raise bad_input(where, "number of samples", data.shape[0], f"at least {MIN_SAMPLES} data lines")
    col = {c: data[:, header.index(c)] for c in header}
    for c in ("t",) + _POSITION[found] + _ATTITUDE[kind]:
        bad = np.flatnonzero(~np.isfinite(col[c]))
        if bad.size:
            raise bad_input(where, f"{c}[{int(bad[0])}] (line {int(bad[0]) + 2})", float(col[c][bad[0]]), "a finite number")
    unit = ANGLE_UNITS[angles or "rad"]
    t = col["t"]
    check_times(t, where, line0=2, regular=not resample, tol=TIME_TOL,
                remedy="resample: true (or a rate in Hz) interpolates onto a regular grid")
    if kind == "euler":
        euler = np.stack([col[c] * unit for c in _ATTITUDE["euler"]], -1)
        R = so3.euler_to_matrix(torch.from_numpy(euler)).numpy()
        pitch = euler[:, 1]
    else:
        q = np.stack([col[c] for c in _ATTITUDE["quat"]], -1)
        norm = np.linalg.norm(q, axis=-1)
        k = int(np.argmax(np.abs(norm - 1)))
        if abs(norm[k] - 1) > 1e-3:
            raise bad_input(where, f"|quat[{k}]| (line {k + 2})", float(norm[k]), "unit norm within 0.001")
        R = so3.quat_to_matrix(torch.from_numpy(q / norm[:, None])).numpy()
        pitch = None
    if angles is None:
        check_angle_units(R, t, pitch, where)
    check_time_and_position_units(t, None if found == "geodetic" else np.stack([col[c] for c in _POSITION["ned"]], -1),
                                  where)
    if found == "geodetic":
        lat, lon, h = col["lat"] * unit, col["lon"] * unit, col["height"]
        o = _origin(origin, (lat[0], lon[0], h[0]), unit, where)
        p = geodetic.geodetic_to_ned(lat, lon, h, o)
        R = geodetic.attitude_to_origin(R, lat, lon, o)
    else:
        if origin is not None:
            raise bad_input(where, "origin", origin, "none for a NED file (its positions are already local)")
        p = np.stack([col[c] for c in _POSITION["ned"]], -1)
    if resample:
        rate = (t.size - 1) / (t[-1] - t[0]) if resample is True else resample
        if not (isinstance(rate, (int, float)) and math.isfinite(rate) and rate > 0):
            raise bad_input(where, "resample", resample, "true (the mean rate) or a rate in Hz > 0")
        tn = regular_grid(t[0], t[-1], rate)
        p, R = interpolate(t, p, R, tn)
        t = tn
    return Trajectory.from_arrays(t, p, R=R, where=where, name=name or path.stem)


def _origin(origin, first, unit: float, where: str) -> tuple[float, float, float]:
    """The NED origin (lat rad, lon rad, height m): `origin` in the file's angle unit, or the first sample."""
    if origin is None or origin == "first":
        return tuple(float(v) for v in first)
    if not (isinstance(origin, (list, tuple)) and len(origin) == 3 and
            all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in origin)):
        raise bad_input(where, "origin", origin, "[lat, lon, height] (lat/lon in the angles unit, height in m) "
                                                 "or 'first'")
    if abs(origin[0] * unit) > math.pi / 2:
        raise bad_input(where, "origin latitude", origin[0], "a latitude within +-90 deg")
    return origin[0] * unit, origin[1] * unit, float(origin[2])


def write_geodetic_csv(path, traj: Trajectory, origin, angles: str = "deg") -> None:
    """Write `traj` (local NED at `origin` = (lat, lon, height), lat/lon in `angles`) as
    `t,lat,lon,height,roll,pitch,yaw` in WGS-84, attitudes against the local NED frame at each sample; the
    inverse of `read_trajectory_csv` (17 significant digits)."""
    from .files import atomic_write

    unit = ANGLE_UNITS[angles]
    o = (origin[0] * unit, origin[1] * unit, float(origin[2]))
    lat, lon, h = geodetic.ned_to_geodetic(traj.p.numpy(), o)
    R = geodetic.attitude_from_origin(traj.R.numpy(), lat, lon, o)
    e = so3.matrix_to_euler(torch.from_numpy(R)).numpy()
    rows = np.column_stack([traj.t.numpy(), lat / unit, lon / unit, h, e / unit])
    atomic_write(path, lambda f: np.savetxt(f, rows, delimiter=",", header="t,lat,lon,height,roll,pitch,yaw",
                                            comments="", fmt="%.17g"))


def options(sec) -> dict:
    """`read_trajectory_csv` keyword arguments from the `angles`, `origin` and `resample` keys of a config
    file's trajectory section (`torchins.config.Section`)."""
    out = {}
    if sec.get("angles") is not None:
        out["angles"] = sec.string("angles", choices=list(ANGLE_UNITS))
    if sec.get("origin") is not None:
        out["origin"] = sec.get("origin")
    r = sec.get("resample")
    if r is not None and r is not False:
        out["resample"] = True if r is True else sec.number("resample", lo=0, lo_open=True)
    return out
