"""What every aiding source shares: the measurement protocol, the plan of its epochs, outage windows.

An aiding source (GNSS, barometer, a vehicle constraint, a heading sensor...) is a `Measurement`. The time loop
only ever asks it four things, so adding one touches one module:

- `plan(reference)`: the IMU epochs at which it measures (`MeasurementPlan`), and the number keying each one's noise;
- `truth(reference, epochs)`: its noise-free value along the reference trajectory at those epochs;
- `predict(p, v, R)`: its prediction h from the filter's nominal state and the Jacobian H of h with respect to the
  navigation error state;
- `noise(seed, ids, index)`: its measurement noise, from counter-based streams keyed by (seed, name, replicate,
  measurement number), so it depends neither on batching nor on the other sources.

Error-state convention (the filter's): the true state is the nominal one corrected by the error
dx = [dp, dv, dtheta], p_true = p + dp, v_true = v + dv, R_true = R Exp(dtheta) (dtheta in the body frame).
So H = d h(p + dp, v + dv, R Exp(dtheta)) / d dx at dx = 0, a (B, m, 9) tensor; sensor-error states never enter h.
"""
from __future__ import annotations

__all__ = ["Measurement", "MeasurementPlan", "NAV", "Outage", "Reference", "check_distinct_names", "integer_ratio", "positive",
           "validated_outages"]

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np
import torch

from ..errors import bad_input
from ..rng import NormalStream

NAV = 9  # navigation error states [dp, dv, dtheta]


@dataclass(frozen=True)
class Outage:
    """No GNSS fix at times `start <= t < end` (s, on the trajectory's time axis)."""

    start: float
    end: float

    def __post_init__(self):
        for k in ("start", "end"):
            v = getattr(self, k)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise bad_input("Outage", k, v, "a finite time in s")
        if not self.end > self.start:
            raise bad_input("Outage", "end", self.end, f"a time after start = {self.start:g} s")


def validated_outages(windows: object, where: str = "GNSS") -> tuple:
    """The outage windows `windows` (`Outage`s or (t_start, t_end) pairs, s) as `Outage`s sorted by start, the
    one list every use (fix plan, window statistics) reads; overlapping windows are refused (their union is
    ambiguous as "the first outage"), touching ones kept. `where` names the source in the error messages."""
    outs = []
    for o in windows or ():
        if isinstance(o, Outage):
            outs.append(o)
        elif isinstance(o, (tuple, list)) and len(o) == 2:
            outs.append(Outage(*o))
        else:
            raise bad_input(where, "outages", o, "a list of (t_start, t_end) pairs in s")
    outs.sort(key=lambda o: (o.start, o.end))
    for a, b in zip(outs, outs[1:]):
        if b.start < a.end:
            raise bad_input(where, "outages", [[a.start, a.end], [b.start, b.end]],
                            f"disjoint windows, but these overlap (one window [{a.start:g}, {max(a.end, b.end):g}] "
                            "covers both)")
    return tuple(outs)


def positive(where: str, name: str, v: object) -> float:
    """`v` as a float when it is a finite number > 0; otherwise a `TorchinsError` naming `where` and `name`."""
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
        raise bad_input(where, name, v, "a finite number > 0")
    return float(v)


def integer_ratio(where: str, field: str, rate: float, freq: float) -> int:
    """freq / rate as an integer m >= 1 (a rate `rate` Hz on the grid of the IMU rate `freq` Hz), or raise."""
    positive(where, field, rate)
    if rate > freq * (1 + 1e-12):
        raise bad_input(where, field, rate, f"at most the IMU rate {freq:g} Hz")
    ratio = freq / rate
    m = int(round(ratio))
    if abs(ratio - m) > 1e-9 * ratio:
        raise bad_input(where, field, rate,
                        f"a rate dividing the IMU rate {freq:g} Hz (IMU rate / rate = {ratio:.6g} is not an integer)")
    return m


@dataclass(frozen=True)
class MeasurementPlan:
    """Where the fixes fall for one trajectory: `epochs` (J,) IMU epoch indices with a fix, increasing;
    `index` (J,) the fix number k / m of each (key of its noise); `rows` the measured quantities in order."""

    epochs: np.ndarray
    index: np.ndarray
    rows: tuple

    def __len__(self):
        return len(self.epochs)


def check_distinct_names(measurements: list[Measurement] | tuple[Measurement, ...], where: str) -> None:
    """Raise unless the `name`s of `measurements` (keys of their noise streams) are distinct."""
    seen = set()
    for m in measurements:
        if m.name in seen:
            raise bad_input(where, "name", m.name, f"a name distinct from those of the other aiding sources "
                            f"(measurements with distinct names: each names its noise streams; two "
                            f"{type(m).__name__}s need a name each)")
        seen.add(m.name)


@dataclass(frozen=True)
class Reference:
    """The reference (true) navigation states at the IMU epochs, which aiding sources measure.

    t (K,) s; p (K, 3) m NED; v (K, 3) m/s NED; R (K, 3, 3) body-to-NED; freq: the IMU rate (Hz); span: the
    trajectory's time span (t_start, t_end) s, within which outage windows must lie.
    """

    t: np.ndarray
    p: torch.Tensor
    v: torch.Tensor
    R: torch.Tensor
    freq: float
    span: tuple


class Measurement(ABC):
    """An aiding source: see the module docstring for the protocol and the error-state convention.

    Subclasses set `name` (a unique key of its noise streams and of its place in outputs) and implement `rows`,
    `sigmas`, `plan`, `truth` and `h`; they override `predict` with an analytic Jacobian where they have one
    (the default differentiates `h` by automatic differentiation) and `innovation` for angles.
    """

    name: str = "measurement"
    #: True when H does not depend on the state (then H = predict(...)[1][0] for every replicate and epoch)
    constant_jacobian: bool = False

    @abstractmethod
    def rows(self) -> tuple:
        """Labels of the measured components, in order (m of them)."""

    @abstractmethod
    def sigmas(self) -> tuple:
        """Standard deviation of each row's white noise, in the row's unit."""

    @abstractmethod
    def plan(self, reference: Reference) -> MeasurementPlan:
        """The IMU epochs (increasing) at which this source measures along `reference`."""

    @abstractmethod
    def truth(self, reference: Reference, epochs: np.ndarray) -> torch.Tensor:
        """Noise-free measurement (J, m) at IMU epochs `epochs` (J,) of `reference`."""

    @abstractmethod
    def h(self, p: torch.Tensor, v: torch.Tensor, R: torch.Tensor) -> torch.Tensor:
        """Predicted measurement (B, m) from nominal states p (B, 3) m, v (B, 3) m/s, R (B, 3, 3)."""

    def predict(self, p: torch.Tensor, v: torch.Tensor, R: torch.Tensor) -> tuple:
        """h (B, m) and its Jacobian H (B, m, 9) with respect to [dp, dv, dtheta] at the nominal state."""
        from .. import so3

        def h_of_error(dx, p1, v1, R1):
            return self.h((p1 + dx[0:3])[None], (v1 + dx[3:6])[None], (R1 @ so3.exp(dx[6:9]))[None])[0]

        zero = torch.zeros(NAV, dtype=p.dtype, device=p.device)
        H = torch.func.vmap(torch.func.jacrev(h_of_error), in_dims=(None, 0, 0, 0))(zero, p, v, R)
        return self.h(p, v, R), H

    def innovation(self, y: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
        """Measured minus predicted (B, m); angles override this to wrap the difference."""
        return y - h

    def noise_covariance(self, dtype=torch.float64, device="cpu") -> torch.Tensor:
        """(m, m) diagonal covariance of the measurement noise."""
        return torch.diag(torch.tensor(self.sigmas(), dtype=dtype, device=device) ** 2)

    def noise(self, seed: int, ids, index: np.ndarray, dtype=torch.float64, device="cpu") -> torch.Tensor:
        """Measurement noise (B, J, m) of measurements numbered `index` (J,) for replicates `ids`."""
        index = np.asarray(index, dtype=np.int64)
        sig = torch.tensor(self.sigmas(), dtype=dtype, device=device)
        B, J = len(ids), len(index)
        if J == 0:
            return torch.zeros(B, 0, len(sig), dtype=dtype, device=device)
        j0, j1 = int(index[0]), int(index[-1]) + 1
        z = NormalStream(seed, f"aiding/{self.name}", len(sig), block=256).normal(ids, j0, j1 - j0, dtype, device)
        return z[:, torch.as_tensor(index - j0, device=device)] * sig

    def native_rows(self) -> tuple | None:
        """The rows in the compiled filter's vocabulary (GNSS position/velocity, barometer), or None when the
        compiled filter cannot process this source (it then says why and the torch filter runs it)."""
        return None
