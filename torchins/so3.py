"""Batched SO(3) maps: hat/vee, exponential and logarithm, ZYX Euler angles and quaternions.

All functions take tensors with arbitrary leading batch dimensions `...`; vectors are `(..., 3)` (rad),
rotation matrices `(..., 3, 3)`, quaternions `(..., 4)` scalar-first `(w, x, y, z)`, Hamilton convention.
A matrix `R` maps body coordinates to navigation (NED) coordinates. Everything is differentiable,
including at the identity: the small-angle branches use Taylor series instead of ratios of small numbers.
"""
from __future__ import annotations

__all__ = ["check_rotations", "euler_to_matrix", "exp", "hat", "log", "matrix_to_euler", "matrix_to_quat",
           "orthonormality_error", "quat_to_matrix", "vee"]

import torch

from .errors import TorchinsError
from .threads import library_call

# Below this angle (rad) the series branches are used; their truncation error is below 1e-20 there.
_SMALL = 1e-4
# Above cos(theta) < -_NEAR_PI_COS the axis is read from the symmetric part of R (sin(theta) is too small).
_NEAR_PI_COS = 0.9


def hat(w: torch.Tensor) -> torch.Tensor:
    """Skew-symmetric matrix `(..., 3, 3)` of `w (..., 3)`, so that `hat(w) @ v = cross(w, v)`."""
    x, y, z = w.unbind(-1)
    o = torch.zeros_like(x)
    return torch.stack(
        (torch.stack((o, -z, y), -1), torch.stack((z, o, -x), -1), torch.stack((-y, x, o), -1)), -2
    )


def vee(K: torch.Tensor) -> torch.Tensor:
    """Inverse of `hat`: `(..., 3, 3) -> (..., 3)`; reads the antisymmetric part, so it is exact for skew input."""
    return 0.5 * torch.stack(
        (K[..., 2, 1] - K[..., 1, 2], K[..., 0, 2] - K[..., 2, 0], K[..., 1, 0] - K[..., 0, 1]), -1
    )


def exp(w: torch.Tensor) -> torch.Tensor:
    """Rotation matrix `Exp(w) = I + A hat(w) + B hat(w)^2` (Rodrigues) for rotation vectors `w (..., 3)` in rad."""
    t2 = (w * w).sum(-1)
    small = t2 < _SMALL**2
    t2s = torch.where(small, torch.ones_like(t2), t2)
    t = t2s.sqrt()
    a = torch.where(small, 1 - t2 / 6 + t2 * t2 / 120, torch.sin(t) / t)
    b = torch.where(small, 0.5 - t2 / 24 + t2 * t2 / 720, (1 - torch.cos(t)) / t2s)
    K = hat(w)
    eye = torch.eye(3, dtype=w.dtype, device=w.device).expand(K.shape)
    return eye + a[..., None, None] * K + b[..., None, None] * (K @ K)


@library_call  # many tiny element-wise operations: one thread, no barriers
def log(R: torch.Tensor) -> torch.Tensor:
    """Rotation vector `(..., 3)` in rad with norm in [0, pi] such that `exp(log(R)) = R`.

    Accurate to machine precision over the whole range: the angle comes from `atan2(|sin|, cos)`, the axis from
    the antisymmetric part, except near pi where it comes from the symmetric part `(1 - cos) a a^T`.
    """
    tr = R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2]
    c = ((tr - 1) / 2).clamp(-1.0, 1.0)
    sv = vee(R)  # sin(theta) * axis
    s2 = (sv * sv).sum(-1)
    small = (s2 < _SMALL**2) & (c > 0)
    near_pi = c < -_NEAR_PI_COS
    s2s = torch.where(small, torch.ones_like(s2), s2)
    s = s2s.sqrt()
    theta = torch.atan2(s, c)
    # generic branch: theta / sin(theta) * (sin(theta) axis); small branch: asin(s)/s series in s^2
    factor = torch.where(small, 1 + s2 / 6 + 3 * s2 * s2 / 40, theta / s)
    w_generic = factor[..., None] * sv

    # near pi: S = (R + R^T)/2 - c I = (1 - c) a a^T; take the column with the largest diagonal entry
    eye = torch.eye(3, dtype=R.dtype, device=R.device)
    S = 0.5 * (R + R.transpose(-1, -2)) - c[..., None, None] * eye
    diag = torch.diagonal(S, dim1=-2, dim2=-1)
    idx = diag.argmax(-1, keepdim=True)
    col = torch.gather(S, -1, idx[..., None, :].expand(*S.shape[:-1], 1)).squeeze(-1)
    col_norm = torch.where(near_pi, (col * col).sum(-1), torch.ones_like(c)).sqrt()
    axis = col / col_norm[..., None]
    sign = torch.where((axis * sv).sum(-1) < 0, -torch.ones_like(c), torch.ones_like(c))
    theta_pi = torch.atan2(torch.where(near_pi, s, torch.zeros_like(s)), c)
    w_pi = (sign * theta_pi)[..., None] * axis
    return torch.where(near_pi[..., None], w_pi, w_generic)


def euler_to_matrix(rpy: torch.Tensor) -> torch.Tensor:
    """ZYX Euler angles `(..., 3)` = (roll, pitch, yaw) in rad -> `R = Rz(yaw) Ry(pitch) Rx(roll)` `(..., 3, 3)`."""
    r, p, y = rpy.unbind(-1)
    cr, sr, cp, sp, cy, sy = r.cos(), r.sin(), p.cos(), p.sin(), y.cos(), y.sin()
    row0 = torch.stack((cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr), -1)
    row1 = torch.stack((sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr), -1)
    row2 = torch.stack((-sp, cp * sr, cp * cr), -1)
    return torch.stack((row0, row1, row2), -2)


def matrix_to_euler(R: torch.Tensor) -> torch.Tensor:
    """Inverse of `euler_to_matrix`: roll, yaw in (-pi, pi], pitch in [-pi/2, pi/2] `(..., 3)` rad."""
    roll = torch.atan2(R[..., 2, 1], R[..., 2, 2])
    pitch = torch.atan2(-R[..., 2, 0], torch.hypot(R[..., 2, 1], R[..., 2, 2]))
    yaw = torch.atan2(R[..., 1, 0], R[..., 0, 0])
    return torch.stack((roll, pitch, yaw), -1)


def quat_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """Unit quaternion `(..., 4)` (w, x, y, z), normalised here, -> rotation matrix `(..., 3, 3)`."""
    q = q / q.norm(dim=-1, keepdim=True)
    w, x, y, z = q.unbind(-1)
    row0 = torch.stack((1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)), -1)
    row1 = torch.stack((2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)), -1)
    row2 = torch.stack((2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)), -1)
    return torch.stack((row0, row1, row2), -2)


def matrix_to_quat(R: torch.Tensor) -> torch.Tensor:
    """Rotation matrix `(..., 3, 3)` -> unit quaternion `(..., 4)` (w, x, y, z) with w >= 0.

    Shepperd's method: each candidate divides by the largest of 4 w^2, 4 x^2, 4 y^2, 4 z^2, so no branch loses
    precision.
    """
    m00, m11, m22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    tr = m00 + m11 + m22
    cands = torch.stack(
        (
            torch.stack((1 + tr, R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]), -1),
            torch.stack((R[..., 2, 1] - R[..., 1, 2], 1 + m00 - m11 - m22, R[..., 0, 1] + R[..., 1, 0], R[..., 0, 2] + R[..., 2, 0]), -1),
            torch.stack((R[..., 0, 2] - R[..., 2, 0], R[..., 0, 1] + R[..., 1, 0], 1 - m00 + m11 - m22, R[..., 1, 2] + R[..., 2, 1]), -1),
            torch.stack((R[..., 1, 0] - R[..., 0, 1], R[..., 0, 2] + R[..., 2, 0], R[..., 1, 2] + R[..., 2, 1], 1 - m00 - m11 + m22), -1),
        ),
        -2,
    )  # (..., 4, 4): row k is 4 q_k q
    pivots = torch.stack((1 + tr, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22), -1)
    k = pivots.argmax(-1)
    best = torch.gather(cands, -2, k[..., None, None].expand(*k.shape, 1, 4)).squeeze(-2)
    q = best / best.norm(dim=-1, keepdim=True)
    return torch.where(q[..., :1] < 0, -q, q)


def orthonormality_error(R: torch.Tensor) -> torch.Tensor:
    """Per-matrix `max |R^T R - I|` plus `|det R - 1|`, `(...)`; zero for an exact rotation."""
    eye = torch.eye(3, dtype=R.dtype, device=R.device)
    ortho = (R.transpose(-1, -2) @ R - eye).abs().amax((-1, -2))
    return ortho + (torch.linalg.det(R) - 1).abs()


def check_rotations(R: torch.Tensor, where: str, field: str = "R", tol: float = 1e-6) -> None:
    """Raise `TorchinsError` naming the first sample whose matrix is not a rotation within `tol`."""
    if R.shape[-2:] != (3, 3):
        raise TorchinsError(f"{where}: {field} has shape {tuple(R.shape)}: expected (..., 3, 3)")
    err = orthonormality_error(R)
    bad = ~(err <= tol)
    if bool(bad.any()):
        i = int(bad.reshape(-1).nonzero()[0])
        raise TorchinsError(
            f"{where}: {field}[{i}] is not a rotation matrix (orthonormality/determinant error "
            f"{float(err.reshape(-1)[i]):.3g}): expected R^T R = I and det R = 1 within {tol:g}"
        )
