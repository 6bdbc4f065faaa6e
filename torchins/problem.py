"""The problem a filter run solves, built once: the reference flight, its noise-free IMU, the aiding and P0.

A `Problem` holds everything that depends on the trajectory and the aiding but on neither the filter's sensor
model nor the IMU noise: the same one serves Monte-Carlo runs of any filter model and the tuning of a model.

Epochs: the trajectory's T samples give K = T - 1 reference epochs 0..K-1 (times `t` (K,) s); IMU sample k
(row k of `imu`) takes epoch k to k + 1, so there are K - 1 samples.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import torch

from .aiding import Measurement, MeasurementPlan, Reference, as_gnss, check_distinct_names, integer_ratio
from .ekf import initial_covariance
from .errors import TorchinsError, bad_input

if TYPE_CHECKING:
    from .ekf import InitialError
    from .trajectory import Trajectory

__all__ = ["Problem", "as_aiding", "build_problem"]


@dataclass(frozen=True, eq=False)
class Problem:
    """A trajectory with its aiding, prepared for filter runs (all tensors in `dtype` on `device`).

    reference: the true states at the epochs (`torchins.aiding.Reference`: t (K,) s, p (K, 3) m NED,
        v (K, 3) m/s NED, R (K, 3, 3) body-to-NED, freq (Hz), span (t_start, t_end) s).
    imu: (K - 1, 6) noise-free IMU samples [gyro rad/s, accel m/s^2] (body frame) that reproduce the reference.
    aiding: the measurements, in the order in which they are applied at an epoch where several are due.
    plans: each measurement's `MeasurementPlan` (its epochs (J_i,) and fix numbers (J_i,)).
    truths: each measurement's noise-free values (J_i, m_i) at its epochs, in its rows' units.
    jacobians: each measurement's constant H (m_i, 9) with respect to [dp, dv, dtheta], or None where H depends
        on the state (`Measurement.constant_jacobian` False).
    noise_covariances: each measurement's (m_i, m_i) noise covariance.
    P0: (9, 9) float64 initial covariance of [dp, dv, dtheta] (m^2, m^2/s^2, rad^2).
    gravity: g (m/s^2, down). dt: IMU period (s). output_rate: output epochs per s.
    output_epochs: (E,) int64 epochs at which outputs are recorded (0 first).
    in_outage: (K,) bool, epochs inside an outage window of an aiding source.
    trajectory_length: the trajectory's sample count T (K + 1).
    """

    reference: Reference
    imu: torch.Tensor
    aiding: tuple
    plans: tuple
    truths: tuple
    jacobians: tuple
    noise_covariances: tuple
    P0: np.ndarray
    gravity: float
    dt: float
    output_rate: float
    output_epochs: np.ndarray
    in_outage: np.ndarray
    trajectory_length: int
    dtype: torch.dtype
    device: torch.device

    @property
    def K(self) -> int:
        """Number of epochs."""
        return int(self.reference.p.shape[0])

    @property
    def n_steps(self) -> int:
        """Number of IMU samples (K - 1), each one propagation step."""
        return self.K - 1

    @property
    def t(self) -> np.ndarray:
        """(K,) epoch times (s)."""
        return self.reference.t

    @property
    def freq(self) -> float:
        """IMU rate (Hz)."""
        return self.reference.freq

    @property
    def output_times(self) -> np.ndarray:
        """(E,) times of the output epochs (s)."""
        return self.reference.t[self.output_epochs]

    def fix_window(self, i: int, k_lo: int, k_hi: int) -> tuple[int, int]:
        """Positions [lo, hi) in plan i of its fixes at epochs k_lo <= k < k_hi."""
        lo, hi = np.searchsorted(self.plans[i].epochs, [k_lo, k_hi])
        return int(lo), int(hi)

    def output_window(self, k_lo: int, k_hi: int) -> tuple[int, int]:
        """Output numbers [lo, hi) of the output epochs k_lo <= k < k_hi."""
        lo, hi = np.searchsorted(self.output_epochs, [k_lo, k_hi])
        return int(lo), int(hi)


def as_aiding(aiding: Measurement | dict | list | tuple, where: str = "monte_carlo") -> tuple:
    """The measurements of `aiding`: a `GNSS`, a dict of GNSS fields, a `Measurement`, or a list of those (applied
    in list order where several are due at one epoch). Names must differ: they key the noise streams."""
    items = list(aiding) if isinstance(aiding, (list, tuple)) else [aiding]
    out = []
    for a in items:
        if isinstance(a, dict):
            a = as_gnss(a)
        if not isinstance(a, Measurement):
            raise bad_input(where, "aiding", a, "a GNSS(...) receiver model, a torchins.aiding.Measurement or a "
                            "list of them")
        out.append(a)
    if not out:
        raise bad_input(where, "aiding", aiding, "at least one measurement")
    check_distinct_names(out, where)
    return tuple(out)


def build_problem(trajectory: "Trajectory", *, aiding: Measurement | dict | list | tuple,
                  p0: "InitialError | dict | torch.Tensor | None" = None, gravity: float | None = None, output_rate: float = 1.0,
                  dtype: torch.dtype = torch.float64, device: str | torch.device = "cpu", where: str = "monte_carlo") -> Problem:
    """The `Problem` of `trajectory` aided by `aiding`: noise-free IMU, reference states, plans and P0, built once.

    Args:
        trajectory: a `torchins.Trajectory` of T samples (its rate is the IMU rate, Hz).
        aiding: a `GNSS`, a dict of GNSS fields, a `Measurement`, or a list of those (see `as_aiding`).
        p0: initial navigation uncertainty: `InitialError`, a dict of its fields or a (9, 9) covariance of
            [dp, dv, dtheta] (m^2, (m/s)^2, rad^2); default `InitialError()`.
        gravity: gravity magnitude (m/s^2), default `torchins.imu.GRAVITY`.
        output_rate: output epochs per s (Hz, dividing the IMU rate; epoch 0 is an output).
        dtype, device: of the problem's tensors.
        where: names the caller in error messages.

    Returns:
        `Problem`: imu (T-1, 6) noise-free [gyro rad/s, accel m/s^2], the reference states, one plan per
        measurement (its epochs), P0 (9, 9), output_epochs (E,) sample indices.

    Raises:
        TorchinsError: an aiding rate or output rate that does not divide the IMU rate, a bad P0, clashing names.

    Example:
        >>> from torchins import GNSS
        >>> from torchins.generators import figure_eight
        >>> pb = build_problem(figure_eight(duration=2.0, freq=100.0), aiding=GNSS(rate=1.0))
        >>> pb.imu.shape, pb.output_epochs.tolist(), pb.plans[0].epochs.tolist()
        (torch.Size([199, 6]), [0, 100], [0, 100])
    """
    from . import imu

    if dtype not in (torch.float64, torch.float32):
        raise bad_input(where, "dtype", dtype, "torch.float64 or torch.float32")
    device = torch.device(device)
    measurements = as_aiding(aiding, where)
    g = float(imu.GRAVITY if gravity is None else gravity)
    freq, dt = float(trajectory.freq), float(trajectory.dt)
    gyro, accel = imu.imu_from_trajectory(trajectory, g)
    kw = dict(dtype=dtype, device=device)
    p_ref, v_ref, R_ref = (torch.as_tensor(a).to(**kw) for a in imu.reference_states(trajectory))
    t_all = np.asarray(torch.as_tensor(trajectory.t).detach().cpu(), dtype=np.float64)
    K = p_ref.shape[0]
    ref = Reference(t=t_all[:K], p=p_ref, v=v_ref, R=R_ref, freq=freq, span=(float(t_all[0]), float(t_all[-1])))
    m_out = integer_ratio(where, "output_rate", output_rate, freq)
    out_epochs = np.arange(0, K, m_out)
    if not len(out_epochs):
        raise TorchinsError(f"{where}: no output epoch: expected output_rate to give at least one epoch")
    plans = tuple(m.plan(ref) for m in measurements)
    for m, plan in zip(measurements, plans):
        if not isinstance(plan, MeasurementPlan) or (len(plan) and (plan.epochs[0] < 0 or plan.epochs[-1] >= K
                                                                    or np.any(np.diff(plan.epochs) <= 0))):
            raise TorchinsError(f"{where}: aiding '{m.name}': expected a plan of increasing epochs in [0, {K})")
    in_outage = np.zeros(K, dtype=bool)
    for m in measurements:
        for o in getattr(m, "outages", ()):
            in_outage |= (ref.t >= o.start) & (ref.t < o.end)
    return Problem(
        reference=ref,
        imu=torch.cat([torch.as_tensor(gyro), torch.as_tensor(accel)], 1).to(**kw),
        aiding=measurements,
        plans=plans,
        truths=tuple(m.truth(ref, plan.epochs) for m, plan in zip(measurements, plans)),
        jacobians=tuple(m.predict(p_ref[:1], v_ref[:1], R_ref[:1])[1][0] if m.constant_jacobian else None
                        for m in measurements),
        noise_covariances=tuple(m.noise_covariance(dtype, device) for m in measurements),
        P0=initial_covariance(p0),
        gravity=g,
        dt=dt,
        output_rate=float(output_rate),
        output_epochs=out_epochs,
        in_outage=in_outage,
        trajectory_length=int(len(t_all)),
        dtype=dtype,
        device=device,
    )

