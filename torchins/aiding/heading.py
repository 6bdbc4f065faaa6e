"""Heading aiding: the yaw of the body frame, as a magnetometer (declination known) or a dual-antenna GNSS
receiver measures it.

yaw = atan2(R[1, 0], R[0, 0]), the ZYX yaw of `torchins.so3.matrix_to_euler`, in (-pi, pi]. Innovations are
wrapped to (-pi, pi], so a measured 179 degrees against a predicted -179 degrees is a 2-degree difference.

Jacobian in the filter's error state R_true = R Exp(dtheta) (dtheta body frame): dR = R [dtheta]x, so with
a = R[1, 0], b = R[0, 0] (a^2 + b^2 = cos^2(pitch)), da = R[1, 1] dtheta_z - R[1, 2] dtheta_y,
db = R[0, 1] dtheta_z - R[0, 2] dtheta_y and d yaw = (b da - a db) / (a^2 + b^2). Yaw is undefined at pitch
+-90 degrees, where this Jacobian is singular. The compiled filter processes only GNSS rows with a constant
Jacobian, so `native_rows()` is None and this source runs in the torch filter.
"""
from __future__ import annotations

__all__ = ["Heading", "wrap_angle", "yaw"]

import math
from dataclasses import dataclass, field

import torch

from .base import NAV, positive
from .grid import GridMeasurement


def wrap_angle(x: torch.Tensor) -> torch.Tensor:
    """Angles x (any shape, rad) mapped to (-pi, pi] (rad), the same shape."""
    return math.pi - torch.remainder(math.pi - x, 2 * math.pi)


def yaw(R: torch.Tensor) -> torch.Tensor:
    """ZYX yaw (..., ) rad in (-pi, pi] of body-to-NED rotations R (..., 3, 3)."""
    return torch.atan2(R[..., 1, 0], R[..., 0, 0])


@dataclass(frozen=True)
class Heading(GridMeasurement):
    """Heading fix: the yaw of the body frame (rad), from a magnetometer or a dual-antenna receiver.

    Args:
        sigma: standard deviation of its white noise (rad).
        rate: fixes per s (Hz), dividing the IMU rate.
        outages: windows (t_start, t_end) s without fixes (a dual-antenna receiver in a tunnel, a magnetometer
            near steel).
        name: key of its noise streams.

    Raises:
        TorchinsError: a non-positive sigma or rate, bad outage windows.

    Example:
        >>> import math
        >>> Heading(sigma=math.radians(1.0), rate=1.0).rows()
        ('yaw',)
    """

    sigma: float = math.radians(1.0)
    rate: float = 1.0
    outages: tuple = field(default=())
    name: str = "heading"
    kind = "heading"

    def __post_init__(self):
        positive("Heading", "sigma", self.sigma)
        self._check_grid_fields("Heading")

    def rows(self) -> tuple:
        """ZYX yaw."""
        return ("yaw",)

    def sigmas(self) -> tuple:
        return (float(self.sigma),)

    def h(self, p: torch.Tensor, v: torch.Tensor, R: torch.Tensor) -> torch.Tensor:
        return yaw(R)[:, None]

    def predict(self, p: torch.Tensor, v: torch.Tensor, R: torch.Tensor) -> tuple:
        a, b = R[:, 1, 0], R[:, 0, 0]
        n2 = a * a + b * b
        H = torch.zeros(R.shape[0], 1, NAV, dtype=R.dtype, device=R.device)
        H[:, 0, 7] = (a * R[:, 0, 2] - b * R[:, 1, 2]) / n2
        H[:, 0, 8] = (b * R[:, 1, 1] - a * R[:, 0, 1]) / n2
        return self.h(p, v, R), H

    def innovation(self, y: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
        return wrap_angle(y - h)

    def config(self) -> dict:
        return dict(sigma=self.sigma, **self.grid_config())
