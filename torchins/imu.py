"""Noise-free IMU readings from a trajectory, and the strapdown (Euler) mechanisation that integrates them back.

Conventions (paper eq. 2, DESIGN.md): local non-rotating NED frame, gravity `g_n = (0, 0, +g)`, attitude `R`
body-to-NED. With `dt` the trajectory's sampling interval and `k = 0..T-3`:

    v_k = (p_{k+1} - p_k) / dt,         a_k = (v_{k+1} - v_k) / dt,
    w_k = Log(R_k^T R_{k+1}) / dt,      f_k = R_k^T (a_k - g_n),

and the mechanisation that the filter runs is the matching forward Euler scheme

    R_{k+1} = R_k Exp(w_k dt),   v_{k+1} = v_k + (R_k f_k + g_n) dt,   p_{k+1} = p_k + v_k dt,

which, in exact arithmetic, reproduces `(p_k, v_k, R_k)` exactly. In floating point two things decide whether it
does so to ~1e-9 m over tens of thousands of steps, and both are handled here:

* the readings are formed without cancellation: `R_k^T R_{k+1}` is evaluated as `I + R_k^T (R_{k+1} - R_k)`
  (the difference of neighbouring samples is exact), so `w_k` carries a relative, not an absolute, rounding error;
* `mechanize` integrates with compensated (error-free two-sum) accumulation: the attitude is advanced as
  `R + R (Exp(w dt) - I)` with `Exp(w dt) - I` computed without the leading identity, and velocity and position
  are compensated prefix sums. A plain Euler loop (`mechanize_step` repeated) accumulates a random walk of
  rounding errors in the attitude that gravity turns into a few 1e-9 m over 600 s at 100 Hz.
"""
from __future__ import annotations

__all__ = ["GRAVITY", "gravity_vector", "imu_from_trajectory", "mechanize", "mechanize_step", "reference_states"]

from typing import TYPE_CHECKING

import torch

from . import so3
from ._renamed import renamed_keywords
from .errors import TorchinsError, bad_input

if TYPE_CHECKING:
    from .trajectory import Trajectory

GRAVITY = 9.80665
"""Default gravity magnitude, m/s^2 (standard gravity); the NED gravity vector is (0, 0, +g)."""

# Below this squared angle (rad^2) the Taylor branches of `_exp_minus_identity` are used (truncation < 1e-28).
_SMALL2 = 1e-8


@renamed_keywords(g="gravity")
def gravity_vector(gravity: float = GRAVITY, like: torch.Tensor | None = None) -> torch.Tensor:
    """NED gravity `(3,)` m/s^2, `(0, 0, +gravity)` (`gravity` the magnitude in m/s^2), with the dtype/device
    of `like` when given."""
    kw = {} if like is None else {"dtype": like.dtype, "device": like.device}
    return torch.tensor([0.0, 0.0, float(gravity)], **kw)


def _exp_minus_identity(phi: torch.Tensor) -> torch.Tensor:
    """`Exp(phi) - I` `(..., 3, 3)` for rotation vectors `phi (..., 3)` rad, accurate relative to its own size.

    Uses `(1 - cos t) / t^2 = sinc(t/2)^2 / 2` so that the second-order term keeps full relative precision
    (forming `1 - cos t` loses ~1e-12 of it at t ~ 1e-2 rad, which is an absolute 1e-16 per step).
    """
    t2 = (phi * phi).sum(-1)
    small = t2 < _SMALL2
    t = torch.where(small, torch.ones_like(t2), t2).sqrt()
    half_sinc = torch.sin(t / 2) / (t / 2)
    a = torch.where(small, 1 - t2 / 6 + t2 * t2 / 120, torch.sin(t) / t)
    b = torch.where(small, 0.5 - t2 / 24 + t2 * t2 / 720, 0.5 * half_sinc * half_sinc)
    K = so3.hat(phi)
    return a[..., None, None] * K + b[..., None, None] * (K @ K)


def _two_sum(a: torch.Tensor, b: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Knuth's error-free sum: `a + b = s + e` exactly, with `s = fl(a + b)`."""
    s = a + b
    bb = s - a
    return s, (a - (s - bb)) + (b - bb)


def _compensated_cumsum(x: torch.Tensor, dim: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Prefix sums of `x` along `dim` as an unevaluated pair `hi + lo`, accurate to ~1 ulp of the sum.

    `hi` is the ordinary cumulative sum; each step's rounding error `(hi_{k-1} + x_k) - hi_k` is recovered exactly
    with a two-sum (whatever order the cumulative sum used internally) and the errors are summed in `lo`.
    """
    hi = torch.cumsum(x, dim)
    prev = torch.cat((torch.zeros_like(hi.narrow(dim, 0, 1)), hi.narrow(dim, 0, hi.shape[dim] - 1)), dim)
    u, r = _two_sum(prev, x)
    return hi, torch.cumsum((u - hi) + r, dim)


def _add_gravity(x: torch.Tensor, g: float) -> torch.Tensor:
    """`x + (0, 0, g)` for `x (..., 3)`, without creating a host tensor (keeps the filter loop on the device)."""
    return torch.cat((x[..., :2], x[..., 2:] + g), -1)


def _matvec(M: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    return (M @ x[..., None])[..., 0]


def _dt_value(dt, where: str) -> float:
    value = float(dt)
    if not value > 0 or value == float("inf"):
        raise bad_input(where, "dt", dt, "a finite sampling interval > 0 in s")
    return value


@renamed_keywords(traj="trajectory", g="gravity")
def imu_from_trajectory(trajectory: "Trajectory", gravity: float = GRAVITY) -> tuple[torch.Tensor, torch.Tensor]:
    """Noise-free gyro and accelerometer readings of `trajectory` (a `Trajectory`) by the paper's eq. (2).

    Returns `gyro (T-2, 3)` rad/s (body angular rate w_k) and `accel (T-2, 3)` m/s^2 (body specific force f_k),
    for epochs k = 0..T-3, with `dt = trajectory.dt`. Integrate them with `mechanize(..., dt=trajectory.dt)` from
    `reference_states(trajectory)`'s first state to recover the trajectory.
    """
    p, R, dt = trajectory.p, trajectory.R, _dt_value(trajectory.dt, "imu_from_trajectory")
    if p.shape[0] < 3:
        raise bad_input("imu_from_trajectory", "len(trajectory)", p.shape[0], "at least 3 samples")
    v = (p[1:] - p[:-1]) / dt  # (T-1, 3) m/s
    a = (v[1:] - v[:-1]) / dt  # (T-2, 3) m/s^2
    Rt = R[:-2].transpose(-1, -2)
    eye = torch.eye(3, dtype=R.dtype, device=R.device)
    gyro = so3.log(eye + Rt @ (R[1:-1] - R[:-2])) / dt  # (T-2, 3) rad/s
    accel = _matvec(Rt, a - gravity_vector(gravity, like=a))  # (T-2, 3) m/s^2
    return gyro, accel


@renamed_keywords(traj="trajectory")
def reference_states(trajectory: "Trajectory") -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Navigation states that the mechanisation of `imu_from_trajectory(trajectory)` reproduces, epochs k = 0..T-2.

    Returns `p (T-1, 3)` m (NED), `v (T-1, 3)` m/s (forward difference `(p_{k+1} - p_k)/dt`, as in eq. 2) and
    `R (T-1, 3, 3)` body-to-NED.
    """
    p, R = trajectory.p, trajectory.R
    v = (p[1:] - p[:-1]) / _dt_value(trajectory.dt, "reference_states")
    return p[:-1], v, R[:-1]


@renamed_keywords(g="gravity")
def mechanize_step(p: torch.Tensor, v: torch.Tensor, R: torch.Tensor, w: torch.Tensor, f: torch.Tensor,
                   dt: float, gravity: float = GRAVITY) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """One forward-Euler strapdown step, batched over leading dimensions, differentiable.

    `p (..., 3)` m, `v (..., 3)` m/s, `R (..., 3, 3)` body-to-NED, `w (..., 3)` rad/s, `f (..., 3)` m/s^2 ->
    `(p + v dt, v + (R f + g_n) dt, R Exp(w dt))`. Plain float arithmetic: repeating it over very long runs
    accumulates rounding errors that `mechanize` compensates.
    """
    return p + v * dt, v + _add_gravity(_matvec(R, f), gravity) * dt, R @ so3.exp(w * dt)


def _broadcast_inputs(p0, v0, R0, gyro, accel):
    where = "mechanize"
    for name, x, tail in (("p0", p0, (3,)), ("v0", v0, (3,)), ("R0", R0, (3, 3)), ("gyro", gyro, (3,)),
                          ("accel", accel, (3,))):
        if not isinstance(x, torch.Tensor) or tuple(x.shape[x.dim() - len(tail):]) != tail:
            shape = tuple(x.shape) if isinstance(x, torch.Tensor) else type(x).__name__
            raise bad_input(where, f"{name}.shape", shape, f"a tensor of shape (..., {', '.join(map(str, tail))})")
    if gyro.dim() < 2 or accel.dim() < 2 or gyro.shape[-2] != accel.shape[-2]:
        raise bad_input(where, "gyro/accel shapes", (tuple(gyro.shape), tuple(accel.shape)),
                        "(..., K, 3) each with the same number K of samples")
    try:
        batch = torch.broadcast_shapes(p0.shape[:-1], v0.shape[:-1], R0.shape[:-2], gyro.shape[:-2],
                                       accel.shape[:-2])
    except RuntimeError as exc:
        raise TorchinsError(f"{where}: batch dimensions do not broadcast: {exc}") from None
    K = gyro.shape[-2]
    return (p0.expand(*batch, 3), v0.expand(*batch, 3), R0.expand(*batch, 3, 3), gyro.expand(*batch, K, 3),
            accel.expand(*batch, K, 3))


@renamed_keywords(g="gravity")
def mechanize(p0: torch.Tensor, v0: torch.Tensor, R0: torch.Tensor, gyro: torch.Tensor, accel: torch.Tensor,
              dt: float, gravity: float = GRAVITY, compensated: bool = True
              ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Integrate IMU readings with the forward Euler strapdown scheme, batched over leading dimensions.

    Inputs: initial `p0 (..., 3)` m, `v0 (..., 3)` m/s, `R0 (..., 3, 3)` body-to-NED; `gyro (..., K, 3)` rad/s,
    `accel (..., K, 3)` m/s^2 specific force; `dt` s; leading dimensions broadcast. Returns the states at epochs
    0..K: `p (..., K+1, 3)`, `v (..., K+1, 3)`, `R (..., K+1, 3, 3)`.

    `compensated=True` (default) evaluates the same recursion with error-free accumulation (see the module
    docstring): noise-free readings from `imu_from_trajectory` then reproduce a 600 s, 100 Hz flight to ~1e-10 m
    (plain Euler: ~3e-9 m).
    `compensated=False` simply repeats `mechanize_step` (the filter's arithmetic). The attitude recursion is
    sequential in K (a Python loop of ~10 small tensor operations per step); memory is O(batch * K).
    """
    dt = _dt_value(dt, "mechanize")
    p0, v0, R0, gyro, accel = _broadcast_inputs(p0, v0, R0, gyro, accel)
    if not compensated:
        return _mechanize_plain(p0, v0, R0, gyro, accel, dt, gravity)
    D = _exp_minus_identity(gyro * dt)  # (..., K, 3, 3)
    hi, lo = R0, torch.zeros_like(R0)
    his, los = [hi], [lo]
    for Dk in D.unbind(-3):
        hi, err = _two_sum(hi, hi @ Dk + lo @ Dk)
        lo = lo + err
        his.append(hi)
        los.append(lo)
    R_hi, R_lo = torch.stack(his, -3), torch.stack(los, -3)  # (..., K+1, 3, 3)
    acc = _add_gravity(_matvec(R_hi[..., :-1, :, :], accel) + _matvec(R_lo[..., :-1, :, :], accel), gravity)
    v_hi, v_lo = _compensated_cumsum(torch.cat((v0[..., None, :], acc * dt), -2), -2)
    steps = v_hi[..., :-1, :] * dt + v_lo[..., :-1, :] * dt
    p_hi, p_lo = _compensated_cumsum(torch.cat((p0[..., None, :], steps), -2), -2)
    return p_hi + p_lo, v_hi + v_lo, R_hi + R_lo


def _mechanize_plain(p0, v0, R0, gyro, accel, dt, g):
    p, v, R = p0, v0, R0
    ps, vs, Rs = [p], [v], [R]
    for k in range(gyro.shape[-2]):
        p, v, R = mechanize_step(p, v, R, gyro[..., k, :], accel[..., k, :], dt, g)
        ps.append(p)
        vs.append(v)
        Rs.append(R)
    return torch.stack(ps, -2), torch.stack(vs, -2), torch.stack(Rs, -3)
