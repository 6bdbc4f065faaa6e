"""Reference trajectories: regularly sampled positions and attitudes in a local NED frame.

A `Trajectory` holds `t (T,)` s, `p (T, 3)` m (north, east, down) and `R (T, 3, 3)` body-to-NED rotation matrices,
all float64. It is validated on construction; every problem raises `TorchinsError` naming the source (file or
`where`), the field, the offending value and what was expected.

Sampling must be regular because the noise-free IMU readings (paper eq. 2) use one `dt`: every timestamp must lie
within `TIME_TOL * dt` (relative 1e-6) of the grid `t_0 + k dt` with `dt = (t_{T-1} - t_0) / (T - 1)`. A timing
error of that size moves a 20 m/s vehicle by 2e-7 m at 100 Hz, i.e. ~2e-3 m/s^2 of finite-difference acceleration.
Timestamps written with ~12 significant digits (as in the shipped files, |error| ~ 1e-13 s) pass easily.
"""
from __future__ import annotations

__all__ = ["MIN_SAMPLES", "QUAT_NORM_TOL", "ROTATION_TOL", "TIME_TOL", "Trajectory", "interpolate", "regular_grid"]

import dataclasses
import math
import pathlib

import numpy as np
import torch

from . import so3
from .errors import TorchinsError, bad_input
from .files import atomic_write

TIME_TOL = 1e-6
"""Largest allowed deviation of a timestamp from the regular grid, relative to dt."""
MIN_SAMPLES = 3
"""Fewest samples of a trajectory: eq. (2) needs three to give one IMU sample."""
ROTATION_TOL = 1e-6
"""Largest `max |R^T R - I| + |det R - 1|` accepted; accepted matrices are projected onto SO(3)."""
QUAT_NORM_TOL = 1e-3
"""Largest accepted `| |q| - 1 |` of an input quaternion (quaternions are normalised after the check)."""

_EULER_COLUMNS = ("t", "north", "east", "down", "roll", "pitch", "yaw")
_QUAT_COLUMNS = ("t", "north", "east", "down", "qw", "qx", "qy", "qz")
# Above this orthonormality error a matrix is replaced by its nearest rotation (below it the matrix already is
# one to rounding, and projecting would only add SVD rounding).
_PROJECT_ABOVE = 1e-13


def _tensor(x, where: str, field: str) -> torch.Tensor:
    try:
        return torch.as_tensor(np.asarray(x, dtype=np.float64) if not isinstance(x, torch.Tensor) else x,
                               dtype=torch.float64)
    except (TypeError, ValueError) as exc:
        raise bad_input(where, field, x, f"numeric array ({exc})") from None


def _check_shape(x: torch.Tensor, where: str, field: str, tail: tuple[int, ...], T: int | None) -> None:
    want = (T if T is not None else "T",) + tail
    if x.dim() != 1 + len(tail) or tuple(x.shape[1:]) != tail or (T is not None and x.shape[0] != T):
        raise bad_input(where, f"{field}.shape", tuple(x.shape), f"({', '.join(map(str, want))})")


def _check_finite(x: torch.Tensor, where: str, field: str) -> None:
    bad = ~torch.isfinite(x)
    if bool(bad.any()):
        idx = tuple(int(i) for i in bad.nonzero()[0])
        raise bad_input(where, f"{field}[{', '.join(map(str, idx))}]", float(x[idx]), "a finite number")


def _check_times(t: torch.Tensor, where: str) -> float:
    """Validate monotonic, regular timestamps `(T,)`; return dt in s."""
    steps = t[1:] - t[:-1]
    if bool((steps <= 0).any()):
        k = int((steps <= 0).nonzero()[0])
        raise bad_input(where, f"t[{k + 1}]", float(t[k + 1]), f"strictly increasing timestamps (t[{k}] = "
                        f"{float(t[k])!r})")
    T = t.shape[0]
    dt = float(t[-1] - t[0]) / (T - 1)
    grid = t[0] + dt * torch.arange(T, dtype=t.dtype)
    dev = (t - grid).abs()
    k = int(dev.argmax())
    if float(dev[k]) > TIME_TOL * dt:
        raise bad_input(where, f"t[{k}]", float(t[k]), f"regular sampling: within {TIME_TOL:g}*dt of "
                        f"t_0 + k*dt = {float(grid[k])!r} (dt = {dt!r} s), off by {float(dev[k]):.3g} s")
    return dt


def _project_rotations(R: torch.Tensor) -> torch.Tensor:
    """Nearest rotation matrices (polar factor) where a matrix is not one to rounding; `(T, 3, 3)`."""
    need = so3.orthonormality_error(R) > _PROJECT_ABOVE
    if not bool(need.any()):
        return R
    U, _, Vh = torch.linalg.svd(R[need])
    fix = torch.ones(U.shape[:-1], dtype=R.dtype)
    fix[..., -1] = torch.sign(torch.linalg.det(U @ Vh))
    out = R.clone()
    out[need] = (U * fix[..., None, :]) @ Vh
    return out


def _unwrap(x: torch.Tensor) -> torch.Tensor:
    """Remove 2*pi jumps along dim 0 of `x (T, ...)`."""
    jumps = torch.round((x[1:] - x[:-1]) / (2 * math.pi))
    return x - 2 * math.pi * torch.cat((torch.zeros_like(x[:1]), torch.cumsum(jumps, 0)))


def _spline_smooth(y: np.ndarray, h: float, cutoff: float) -> np.ndarray:
    """Cubic smoothing spline of uniformly spaced samples `y (T, m)`, evaluated at the samples `(T, m)`.

    Minimises `sum (y_i - f(t_i))^2 + lam * int f''(t)^2 dt` with `lam = 1 / (h (2 pi cutoff)^4)`: away from the
    ends this is the linear filter with gain `1 / (1 + (f / cutoff)^4)` (half gain at `cutoff` Hz). Solved in
    Reinsch form, `(R + lam Q^T Q) gamma = Q^T y`, `f = y - lam Q gamma`, a pentadiagonal SPD system.
    """
    from scipy.linalg import solveh_banded

    lam = 1.0 / (h * (2 * math.pi * cutoff) ** 4)
    n = y.shape[0] - 2
    ab = np.zeros((3, n))
    ab[2] = 2 * h / 3 + 6 * lam / h**2
    ab[1, 1:] = h / 6 - 4 * lam / h**2
    ab[0, 2:] = lam / h**2
    gamma = solveh_banded(ab, (y[2:] - 2 * y[1:-1] + y[:-2]) / h)  # (T-2, m) second derivatives
    gp = np.pad(gamma, ((2, 2), (0, 0)))
    return y - lam * (gp[2:] - 2 * gp[1:-1] + gp[:-2]) / h


def _read_table(lines: list[str], header: list[str], where: str) -> np.ndarray:
    """Data lines after the header as a `(N, len(header))` float array; a bad line is reported by number."""
    body = [ln for ln in lines[1:] if ln.strip()]
    if not body:
        return np.zeros((0, len(header)))
    try:
        return np.loadtxt(body, delimiter=",", ndmin=2, dtype=np.float64).reshape(len(body), len(header))
    except ValueError:
        pass  # find the first offending line for the message
    for lineno, ln in enumerate(lines[1:], start=2):
        if not ln.strip():
            continue
        fields = ln.split(",")
        if len(fields) != len(header):
            raise bad_input(where, f"line {lineno}", ln, f"{len(header)} comma-separated fields (found "
                            f"{len(fields)}; truncated file?)")
        for c, value in zip(header, fields):
            try:
                float(value)
            except ValueError:
                raise bad_input(where, f"line {lineno}, column {c}", value.strip(), "a number") from None
    raise TorchinsError(f"{where}: cannot parse the data lines as numbers")


def regular_grid(t0: float, t1: float, freq: float) -> np.ndarray:
    """Times `t0 + k / freq` (s) inside [t0, t1], the last one clamped to `t1` against rounding."""
    n = math.floor((t1 - t0) * freq * (1 + 1e-12)) + 1
    tn = t0 + np.arange(n) / freq
    tn[-1] = min(tn[-1], t1)
    return tn


def interpolate(t: np.ndarray, p: np.ndarray, R: np.ndarray, tn: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions `(n, 3)` and rotations `(n, 3, 3)` at times `tn (n,)` inside [t_0, t_{T-1}] from samples at
    strictly increasing (not necessarily regular) times `t (T,)`: a not-a-knot cubic spline of `p (T, 3)` and
    scipy's `RotationSpline` of `R (T, 3, 3)` (continuous angular rate and acceleration)."""
    from scipy.interpolate import CubicSpline
    from scipy.spatial.transform import Rotation, RotationSpline

    return CubicSpline(t, p, axis=0)(tn), RotationSpline(t, Rotation.from_matrix(R))(tn).as_matrix()


@dataclasses.dataclass(frozen=True, eq=False)
class Trajectory:
    """Regularly sampled trajectory in a local NED frame (validated; see the module docstring).

    Fields: `t (T,)` s, `p (T, 3)` m (north, east, down), `R (T, 3, 3)` body-to-NED, float64 tensors; `name`;
    `source` (file it was read from, used in error messages). Rotation matrices are checked to `ROTATION_TOL` and
    projected onto SO(3) exactly, so that derived IMU readings and their integration stay consistent.
    """

    t: torch.Tensor
    p: torch.Tensor
    R: torch.Tensor
    name: str = "trajectory"
    source: str | None = None

    def __repr__(self) -> str:
        return (f"Trajectory(name={self.name!r}, T={len(self)}, freq={self.freq:.6g} Hz, "
                f"t=[{float(self.t[0]):.6g}, {float(self.t[-1]):.6g}] s)")

    def __post_init__(self):
        where = self.source or self.name
        t = _tensor(self.t, where, "t")
        _check_shape(t, where, "t", (), None)
        T = t.shape[0]
        if T < MIN_SAMPLES:
            raise bad_input(where, "number of samples", T, f"at least {MIN_SAMPLES}")
        p, R = _tensor(self.p, where, "p"), _tensor(self.R, where, "R")
        _check_shape(p, where, "p", (3,), T)
        _check_shape(R, where, "R", (3, 3), T)
        for field, x in (("t", t), ("p", p), ("R", R)):
            _check_finite(x, where, field)
        _check_times(t, where)
        so3.check_rotations(R, where, "R", tol=ROTATION_TOL)
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "p", p)
        object.__setattr__(self, "R", _project_rotations(R))

    # ----------------------------------------------------------------------------------------- constructors
    @classmethod
    def from_arrays(cls, t, p, R=None, euler=None, quat=None, where: str = "arrays", name: str | None = None
                    ) -> "Trajectory":
        """Build from `t (T,)` s, `p (T, 3)` m NED and exactly one attitude description: `R (T, 3, 3)` body-to-NED,
        `euler (T, 3)` ZYX (roll, pitch, yaw) rad, or `quat (T, 4)` scalar-first unit quaternions."""
        given = [k for k, x in (("R", R), ("euler", euler), ("quat", quat)) if x is not None]
        if len(given) != 1:
            raise bad_input(where, "attitude", given or None, "exactly one of R, euler, quat")
        t_ = _tensor(t, where, "t")
        T = t_.shape[0] if t_.dim() == 1 else None
        if euler is not None:
            e = _tensor(euler, where, "euler")
            _check_shape(e, where, "euler", (3,), T)
            _check_finite(e, where, "euler")
            R = so3.euler_to_matrix(e)
        elif quat is not None:
            q = _tensor(quat, where, "quat")
            _check_shape(q, where, "quat", (4,), T)
            _check_finite(q, where, "quat")
            norm_err = (q.norm(dim=-1) - 1).abs()
            k = int(norm_err.argmax())
            if float(norm_err[k]) > QUAT_NORM_TOL:
                raise bad_input(where, f"|quat[{k}]|", float(q[k].norm()), f"unit norm within {QUAT_NORM_TOL:g}")
            R = so3.quat_to_matrix(q)
        return cls(t_, p, R, name=name or where, source=where)

    @classmethod
    def from_csv(cls, path, name: str | None = None) -> "Trajectory":
        """Read a CSV file with header `t,north,east,down,roll,pitch,yaw` (ZYX Euler angles, rad) or
        `t,north,east,down,qw,qx,qy,qz` (columns in any order; s, m, rad)."""
        path = pathlib.Path(path)
        where = str(path)
        try:
            text = path.read_text()
        except OSError as exc:
            raise TorchinsError(f"{where}: cannot read trajectory file ({exc.strerror or exc})") from None
        if not text.strip():
            raise TorchinsError(f"{where}: file is empty: expected a header line "
                                f"{','.join(_EULER_COLUMNS)} or {','.join(_QUAT_COLUMNS)} and data lines")
        lines = text.splitlines()
        header = [c.strip().lower() for c in lines[0].split(",")]
        schema = next((s for s in (_EULER_COLUMNS, _QUAT_COLUMNS) if sorted(s) == sorted(header)), None)
        if schema is None:
            missing = [c for c in _EULER_COLUMNS[:4] if c not in header]
            raise bad_input(where, "header", lines[0], f"columns {','.join(_EULER_COLUMNS)} or "
                            f"{','.join(_QUAT_COLUMNS)}" + (f" (missing {','.join(missing)})" if missing else ""))
        data = _read_table(lines, header, where)
        col = {c: data[:, header.index(c)] for c in header}
        p = np.stack((col["north"], col["east"], col["down"]), -1)
        if data.shape[0] < MIN_SAMPLES:
            raise bad_input(where, "number of samples", data.shape[0], f"at least {MIN_SAMPLES} data lines")
        for c in header:
            bad = ~np.isfinite(col[c])
            if bad.any():
                k = int(bad.nonzero()[0][0])
                raise bad_input(where, f"{c}[{k}]", float(col[c][k]), "a finite number")
        att = ({"euler": np.stack((col["roll"], col["pitch"], col["yaw"]), -1)} if schema is _EULER_COLUMNS
               else {"quat": np.stack((col["qw"], col["qx"], col["qy"], col["qz"]), -1)})
        return cls.from_arrays(col["t"], p, where=where, name=name or path.stem, **att)

    def to_csv(self, path, attitude: str = "euler") -> None:
        """Write `t,north,east,down,roll,pitch,yaw` (`attitude='euler'`, yaw/roll unwrapped) or
        `t,north,east,down,qw,qx,qy,qz` (`attitude='quat'`) with 17 significant digits."""
        if attitude not in ("euler", "quat"):
            raise bad_input("Trajectory.to_csv", "attitude", attitude, "'euler' or 'quat'")
        att = self.euler if attitude == "euler" else so3.matrix_to_quat(self.R)
        cols = _EULER_COLUMNS if attitude == "euler" else _QUAT_COLUMNS
        data = torch.cat((self.t[:, None], self.p, att), -1).numpy()
        atomic_write(path, lambda f: np.savetxt(f, data, delimiter=",", header=",".join(cols), comments="", fmt="%.17g"))

    # ----------------------------------------------------------------------------------------- properties
    def __len__(self) -> int:
        return self.t.shape[0]

    @property
    def dt(self) -> float:
        """Sampling interval, s: `(t_{T-1} - t_0) / (T - 1)` (the grid the timestamps were checked against)."""
        return float(self.t[-1] - self.t[0]) / (len(self) - 1)

    @property
    def freq(self) -> float:
        """Sampling frequency, Hz."""
        return 1.0 / self.dt

    @property
    def duration(self) -> float:
        """`t_{T-1} - t_0`, s."""
        return float(self.t[-1] - self.t[0])

    @property
    def euler(self) -> torch.Tensor:
        """ZYX Euler angles `(T, 3)` (roll, pitch, yaw) rad; roll and yaw unwrapped (continuous in time)."""
        e = so3.matrix_to_euler(self.R)
        return torch.stack((_unwrap(e[:, 0]), e[:, 1], _unwrap(e[:, 2])), -1)

    @property
    def velocity(self) -> torch.Tensor:
        """Forward-difference NED velocity `(T-1, 3)` m/s, `(p_{k+1} - p_k) / dt` (the v_k of eq. 2)."""
        return (self.p[1:] - self.p[:-1]) / self.dt

    def _with(self, t, p, R, name=None) -> "Trajectory":
        return Trajectory(t, p, R, name=name or self.name, source=self.source)

    # ----------------------------------------------------------------------------------------- operations
    def segment(self, t0: float, t1: float) -> "Trajectory":
        """Samples with `t0 <= t <= t1` (s, absolute times; tolerance `TIME_TOL * dt`); times are kept."""
        tol = TIME_TOL * self.dt
        keep = (self.t >= t0 - tol) & (self.t <= t1 + tol)
        n = int(keep.sum())
        if n < MIN_SAMPLES:
            raise bad_input(self.source or self.name, "segment", (t0, t1), f"an interval holding at least "
                            f"{MIN_SAMPLES} samples within [{float(self.t[0])}, {float(self.t[-1])}] s "
                            f"(it holds {n})")
        return self._with(self.t[keep], self.p[keep], self.R[keep])

    def resample(self, freq: float) -> "Trajectory":
        """Interpolate onto the grid `t_0 + k / freq` (Hz) inside the original time span.

        Positions: not-a-knot cubic spline (C^2, fourth-order accurate). Attitudes: scipy's `RotationSpline`
        (continuous angular rate and acceleration; second-order accurate, ~1e-7 rad between 100 Hz samples of
        the default figure-eight). Interpolation does not remove noise; smooth first when downsampling jittery
        data.
        """
        where = self.source or self.name
        if not (isinstance(freq, (int, float)) and math.isfinite(freq) and freq > 0):
            raise bad_input(where, "freq", freq, "a finite sampling frequency > 0 in Hz")
        t = self.t.numpy()
        tn = regular_grid(t[0], t[-1], freq)
        if tn.size < MIN_SAMPLES:
            raise bad_input(where, "freq", freq, f"a rate giving at least {MIN_SAMPLES} samples over "
                            f"{self.duration} s")
        p, R = interpolate(t, self.p.numpy(), self.R.numpy(), tn)
        return self._with(torch.from_numpy(tn), torch.from_numpy(p), torch.from_numpy(R))

    def smooth(self, cutoff=(5.0, 5.0, 2.0), attitude_cutoff: float | None = 10.0) -> "Trajectory":
        """Smoothed copy on the same timestamps, for deriving physically plausible IMU readings.

        Positions: a cubic smoothing spline per axis whose equivalent filter has gain `1 / (1 + (f/fc)^4)`,
        `cutoff = fc` in Hz, one value or `(north, east, down)`; `None` leaves an axis as is. The default keeps
        horizontal motion to 5 Hz and the vertical to 2 Hz: altitude sources are the noisier ones, and in the
        shipped UAV flight the down channel steps by up to 0.35 m every 0.5 s, which a smooth curve can only
        follow by spreading each step over a few tenths of a second.
        Attitudes: the sign-continuous unit quaternions are smoothed with the same spline (`attitude_cutoff`, Hz)
        and renormalised, which to first order applies that filter to the rotation vector in the local tangent
        space; `None` leaves attitudes as they are.
        """
        where = self.source or self.name
        cut = tuple(cutoff) if isinstance(cutoff, (tuple, list)) else (cutoff,) * 3
        if len(cut) != 3:
            raise bad_input(where, "cutoff", cutoff, "one cutoff frequency or (north, east, down), Hz")
        for field, fc in [("cutoff", c) for c in cut] + [("attitude_cutoff", attitude_cutoff)]:
            if fc is not None and not (isinstance(fc, (int, float)) and math.isfinite(fc) and fc > 0):
                raise bad_input(where, field, fc, "a cutoff frequency > 0 in Hz, or None")
        h = self.dt
        p = self.p.numpy().copy()
        for fc in set(c for c in cut if c is not None):
            axes = [i for i, c in enumerate(cut) if c == fc]
            p[:, axes] = _spline_smooth(p[:, axes], h, fc)
        R = self.R
        if attitude_cutoff is not None:
            q = so3.matrix_to_quat(self.R).numpy()
            flips = np.where(np.sum(q[1:] * q[:-1], -1) < 0, -1.0, 1.0)
            q = q * np.concatenate(([1.0], np.cumprod(flips)))[:, None]
            qs = _spline_smooth(q, h, attitude_cutoff)
            R = so3.quat_to_matrix(torch.from_numpy(qs))
        return self._with(self.t, torch.from_numpy(p), R)
