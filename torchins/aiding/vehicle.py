"""Vehicle aiding of a car: the non-holonomic constraint, an odometer and zero-velocity updates at stops.

A car's wheels neither slip sideways nor leave the road, so its velocity in the body frame, u = R^T v
(x forward, y right, z down), has no lateral (y) or vertical (z) component (`NonHolonomic`); a wheel odometer
measures its forward component u_x (`Odometer`); at a stop v = 0 (`ZeroVelocity`).

Jacobians in the filter's error state (p_true = p + dp, v_true = v + dv, R_true = R Exp(dtheta)): to first order
R_true^T v_true = (I - [dtheta]x) R^T (v + dv) = u + R^T dv + [u]x dtheta, so the rows of u have H = [0, R^T, [u]x].

The truth of each is its value along the reference (`truth` = `h` at the reference states): the reference's
lateral and vertical body velocity are close to, not exactly, zero (its velocity is the forward difference of
positions, its attitude that of the epoch's start), and a filter given the true model then stays exactly
consistent. The compiled filter processes only GNSS rows with a constant Jacobian, so these sources have
`native_rows()` None and run in the torch filter (`ZeroVelocity` has a constant Jacobian but its own plan).
"""
from __future__ import annotations

__all__ = ["NonHolonomic", "Odometer", "ZeroVelocity", "body_velocity", "body_velocity_jacobian"]

from dataclasses import dataclass, field

import numpy as np
import torch

from ..so3 import hat
from .base import NAV, Reference, positive
from .grid import GridMeasurement, reference_speed


def body_velocity(v: torch.Tensor, R: torch.Tensor) -> torch.Tensor:
    """u = R^T v (B, 3) m/s: velocity v (B, 3) m/s NED in the body frame of R (B, 3, 3) body-to-NED."""
    return (R.transpose(-1, -2) @ v[..., None])[..., 0]


def body_velocity_jacobian(v: torch.Tensor, R: torch.Tensor) -> torch.Tensor:
    """H (B, 3, 9) of u = R^T v with respect to [dp, dv, dtheta]: [0, R^T, [u]x]."""
    u = body_velocity(v, R)
    zero = torch.zeros_like(R)
    return torch.cat((zero, R.transpose(-1, -2), hat(u)), -1)


@dataclass(frozen=True)
class NonHolonomic(GridMeasurement):
    """Non-holonomic constraint: the body-frame lateral and vertical velocity of a car are zero.

    Args:
        sigma_lateral, sigma_vertical: standard deviations (m/s) of the constraint's white noise on u_y and u_z
            (how far the car is from the ideal: side slip, suspension, a misaligned IMU).
        rate: constraints per s (Hz), dividing the IMU rate.
        min_speed: apply it only at epochs where the reference speed exceeds this (m/s), or None for every epoch
            (at a stop it says nothing about yaw, since u = 0 there).
        outages: windows (t_start, t_end) s without it.
        name: key of its noise streams (distinct within one list of sources).

    Raises:
        TorchinsError: a non-positive sigma or rate, bad outage windows.

    Example:
        >>> NonHolonomic(sigma_lateral=0.1, sigma_vertical=0.1, rate=10.0, min_speed=0.5).rows()
        ('vy_body', 'vz_body')
    """

    sigma_lateral: float = 0.1
    sigma_vertical: float = 0.1
    rate: float = 10.0
    min_speed: float | None = None
    outages: tuple = field(default=())
    name: str = "nhc"
    kind = "nhc"

    def __post_init__(self):
        positive("NonHolonomic", "sigma_lateral", self.sigma_lateral)
        positive("NonHolonomic", "sigma_vertical", self.sigma_vertical)
        if self.min_speed is not None:
            positive("NonHolonomic", "min_speed", self.min_speed)
        self._check_grid_fields("NonHolonomic")

    def rows(self) -> tuple:
        """Body-frame lateral (right) and vertical (down) velocity."""
        return ("vy_body", "vz_body")

    def sigmas(self) -> tuple:
        return (float(self.sigma_lateral), float(self.sigma_vertical))

    def keep(self, reference: Reference, epochs: np.ndarray) -> np.ndarray:
        if self.min_speed is None:
            return super().keep(reference, epochs)
        return reference_speed(reference, epochs) > self.min_speed

    def h(self, p: torch.Tensor, v: torch.Tensor, R: torch.Tensor) -> torch.Tensor:
        return body_velocity(v, R)[:, 1:]

    def predict(self, p: torch.Tensor, v: torch.Tensor, R: torch.Tensor) -> tuple:
        return self.h(p, v, R), body_velocity_jacobian(v, R)[:, 1:]

    def config(self) -> dict:
        return dict(sigma_lateral=self.sigma_lateral, sigma_vertical=self.sigma_vertical,
                    min_speed=self.min_speed, **self.grid_config())


@dataclass(frozen=True)
class Odometer(GridMeasurement):
    """Wheel odometer: the forward body-frame speed u_x (m/s) of the car.

    A scale-factor error is not modelled: it would be a state of the odometer, and aiding sources add none to the
    filter.

    Args:
        sigma: standard deviation (m/s) of its white noise.
        rate: readings per s (Hz), dividing the IMU rate.
        outages: windows (t_start, t_end) s without readings (e.g. wheel slip).
        name: key of its noise streams.

    Raises:
        TorchinsError: a non-positive sigma or rate, bad outage windows.

    Example:
        >>> Odometer(sigma=0.05, rate=10.0).rows()
        ('vx_body',)
    """

    sigma: float = 0.05
    rate: float = 10.0
    outages: tuple = field(default=())
    name: str = "odometer"
    kind = "odometer"

    def __post_init__(self):
        positive("Odometer", "sigma", self.sigma)
        self._check_grid_fields("Odometer")

    def rows(self) -> tuple:
        """Body-frame forward velocity."""
        return ("vx_body",)

    def sigmas(self) -> tuple:
        return (float(self.sigma),)

    def h(self, p: torch.Tensor, v: torch.Tensor, R: torch.Tensor) -> torch.Tensor:
        return body_velocity(v, R)[:, :1]

    def predict(self, p: torch.Tensor, v: torch.Tensor, R: torch.Tensor) -> tuple:
        return self.h(p, v, R), body_velocity_jacobian(v, R)[:, :1]

    def config(self) -> dict:
        return dict(sigma=self.sigma, **self.grid_config())


@dataclass(frozen=True)
class ZeroVelocity(GridMeasurement):
    """Zero-velocity update: at the car's stops, its NED velocity is zero.

    Args:
        sigma: standard deviation (m/s) of the update's white noise per axis.
        rate: updates per s (Hz) while stopped, dividing the IMU rate.
        speed_threshold: the car counts as stopped at the grid epochs where the reference speed is below this (m/s),
            as a perfect stop detector would tell.
        outages: windows (t_start, t_end) s without updates.
        name: key of its noise streams.

    Raises:
        TorchinsError: a non-positive sigma, rate or threshold, bad outage windows.

    Example:
        >>> ZeroVelocity(sigma=0.01, rate=10.0, speed_threshold=0.05).rows()
        ('vn', 've', 'vd')
    """

    sigma: float = 0.01
    rate: float = 10.0
    speed_threshold: float = 0.05
    outages: tuple = field(default=())
    name: str = "zupt"
    kind = "zupt"
    constant_jacobian = True

    def __post_init__(self):
        positive("ZeroVelocity", "sigma", self.sigma)
        positive("ZeroVelocity", "speed_threshold", self.speed_threshold)
        self._check_grid_fields("ZeroVelocity")

    def rows(self) -> tuple:
        """NED velocity."""
        return ("vn", "ve", "vd")

    def sigmas(self) -> tuple:
        return (float(self.sigma),) * 3

    def keep(self, reference: Reference, epochs: np.ndarray) -> np.ndarray:
        return reference_speed(reference, epochs) < self.speed_threshold

    def h(self, p: torch.Tensor, v: torch.Tensor, R: torch.Tensor) -> torch.Tensor:
        return v

    def jacobian(self, dtype=torch.float64, device="cpu") -> torch.Tensor:
        """The constant H (3, 9) = [0, I, 0]."""
        H = torch.zeros(3, NAV, dtype=dtype, device=device)
        H[:, 3:6] = torch.eye(3, dtype=dtype, device=device)
        return H

    def predict(self, p: torch.Tensor, v: torch.Tensor, R: torch.Tensor) -> tuple:
        H = self.jacobian(p.dtype, p.device)
        return self.h(p, v, R), H.expand(p.shape[0], *H.shape)

    def config(self) -> dict:
        return dict(sigma=self.sigma, speed_threshold=self.speed_threshold, **self.grid_config())

