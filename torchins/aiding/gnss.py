"""GNSS aiding: position (optionally velocity) fixes and barometric altitude, with white noise and outages.

Fixes fall on the IMU grid: with IMU rate f and GNSS rate r, the ratio m = f / r must be an integer and epoch k
(time t[k]) carries a fix when k is a multiple of m and t[k] lies in no outage window [t_start, t_end).
Measurement noise of fix number j = k / m comes from `torchins.rng.NormalStream` keyed by (seed, replicate, j),
so it does not depend on batching, chunking, or the outage windows.
"""
from __future__ import annotations

__all__ = ["GNSS", "as_gnss"]

from dataclasses import dataclass, field

import numpy as np
import torch

from ..errors import bad_input, from_fields
from ..rng import NormalStream
from .base import Measurement, MeasurementPlan, Reference, integer_ratio, positive, validated_outages

# each row: (0 position / 1 velocity, axis, sign of h in that component)
_ROWS = {"pn": (0, 0, 1.0), "pe": (0, 1, 1.0), "pd": (0, 2, 1.0), "vn": (1, 0, 1.0), "ve": (1, 1, 1.0),
         "vd": (1, 2, 1.0), "alt": (0, 2, -1.0)}


@dataclass(frozen=True)
class GNSS(Measurement):
    """GNSS receiver model: position (and optionally velocity) fixes with white noise, outage windows, a barometer.

    Args:
        rate: fixes per s (Hz), dividing the IMU rate.
        sigma_h, sigma_v: standard deviations (m) of the horizontal (north, east) and vertical (down) position noise.
        velocity: also measure NED velocity, with standard deviation `sigma_vel` (m/s).
        sigma_vel: standard deviation (m/s) of the velocity noise per axis.
        outages: windows `(t_start, t_end)` (s) without fixes, kept sorted by start (overlaps refused).
        baro: standard deviation (m) of a barometric altitude (-down) measured at every fix epoch, outages
            included, or None for no barometer.

    Raises:
        TorchinsError: a non-positive rate or sigma, overlapping or reversed outage windows.

    Example:
        >>> g = GNSS(rate=1.0, sigma_h=1.0, sigma_v=2.0, velocity=True, outages=[(60.0, 90.0)])
        >>> g.rows(), g.sigmas()
        (('pn', 'pe', 'pd', 'vn', 've', 'vd'), (1.0, 1.0, 2.0, 0.1, 0.1, 0.1))
    """

    rate: float = 1.0
    sigma_h: float = 1.0
    sigma_v: float = 2.0
    velocity: bool = False
    sigma_vel: float = 0.1
    outages: tuple = field(default=())
    baro: float | None = None

    def __post_init__(self):
        positive("GNSS", "rate", self.rate)
        for k in ("sigma_h", "sigma_v", "sigma_vel"):
            positive("GNSS", k, getattr(self, k))
        if not isinstance(self.velocity, bool):
            raise bad_input("GNSS", "velocity", self.velocity, "True or False")
        if self.baro is not None:
            positive("GNSS", "baro", self.baro)
        object.__setattr__(self, "outages", validated_outages(self.outages))

    # --- what is measured -------------------------------------------------------------------------------
    def rows(self) -> tuple:
        """Measured components: ("pn", "pe", "pd"[, "vn", "ve", "vd"][, "alt"])."""
        r = ("pn", "pe", "pd")
        if self.velocity:
            r += ("vn", "ve", "vd")
        if self.baro is not None:
            r += ("alt",)
        return r

    def sigmas(self) -> tuple:
        """Standard deviation of each row of `rows()` (m, m/s)."""
        s = (self.sigma_h, self.sigma_h, self.sigma_v)
        if self.velocity:
            s += (self.sigma_vel,) * 3
        if self.baro is not None:
            s += (self.baro,)
        return s

    def config(self) -> dict:
        return dict(rate=self.rate, sigma_h=self.sigma_h, sigma_v=self.sigma_v, velocity=self.velocity,
                    sigma_vel=self.sigma_vel, outages=[[o.start, o.end] for o in self.outages], baro=self.baro)

    # --- where the fixes fall -------------------------------------------------------------------------
    name = "gnss"
    constant_jacobian = True

    def plan(self, reference: Reference) -> MeasurementPlan:
        return self.plan_times(reference.t, reference.freq, reference.span)

    def plan_times(self, t: np.ndarray, freq: float, span: tuple | None = None) -> MeasurementPlan:
        """Fix epochs among the IMU epochs with times `t` (K,) s at IMU rate `freq` (Hz); outages must lie in
        `span` = (t_start, t_end) s, the trajectory's time span (default: that of `t`)."""
        t = np.asarray(t, dtype=np.float64)
        lo, hi = (float(t[0]), float(t[-1])) if span is None else (float(span[0]), float(span[1]))
        m = integer_ratio("GNSS", "rate", self.rate, freq)
        for o in self.outages:
            if o.start < lo - 1e-9 or o.end > hi + 1e-9:
                raise bad_input("GNSS", "outages", (o.start, o.end),
                                f"a window inside the trajectory's time span [{lo:g}, {hi:g}] s")
        k = np.arange(0, len(t), m)
        keep = np.ones(len(k), dtype=bool)
        for o in self.outages:
            keep &= ~((t[k] >= o.start) & (t[k] < o.end))
        epochs = k[keep]
        return MeasurementPlan(epochs=epochs, index=epochs // m, rows=self.rows())

    # --- what a fix reads -------------------------------------------------------------------------------
    def truth(self, reference: Reference, epochs: np.ndarray) -> torch.Tensor:
        ep = torch.as_tensor(np.asarray(epochs, dtype=np.int64), device=reference.p.device)
        return self.h(reference.p[ep], reference.v[ep], reference.R[ep])

    def h(self, p: torch.Tensor, v: torch.Tensor, R: torch.Tensor) -> torch.Tensor:
        src = (p, v)
        return torch.stack([s * src[q][:, a] for q, a, s in (_ROWS[r] for r in self.rows())], -1)

    def jacobian(self, dtype=torch.float64, device="cpu") -> torch.Tensor:
        """The constant H (m, 9) of the rows with respect to [dp, dv, dtheta]."""
        H = torch.zeros(len(self.rows()), 9, dtype=dtype, device=device)
        for i, r in enumerate(self.rows()):
            q, a, s = _ROWS[r]
            H[i, 3 * q + a] = s
        return H

    def predict(self, p: torch.Tensor, v: torch.Tensor, R: torch.Tensor) -> tuple:
        H = self.jacobian(p.dtype, p.device)
        return self.h(p, v, R), H.expand(p.shape[0], *H.shape)

    def native_rows(self) -> tuple:
        return self.rows()

    # --- noise ------------------------------------------------------------------------------------------
    def noise(self, seed: int, ids, index: np.ndarray, dtype=torch.float64, device="cpu") -> torch.Tensor:
        """Measurement noise `(B, J, len(rows()))` (m, m/s) of fixes numbered `index` (J,) for replicates `ids`.

        Position, velocity and barometer use separate streams, so adding one leaves the others' noise unchanged.
        """
        index = np.asarray(index, dtype=np.int64)
        B, J = len(ids), len(index)
        parts = [("position", 3)] + [("velocity", 3)] * self.velocity + [("baro", 1)] * (self.baro is not None)
        sig = torch.tensor(self.sigmas(), dtype=dtype, device=device)
        if J == 0:
            return torch.zeros(B, 0, len(sig), dtype=dtype, device=device)
        j0, j1 = int(index[0]), int(index[-1]) + 1
        sel = torch.as_tensor(index - j0, device=device)
        out = []
        for name, ch in parts:
            z = NormalStream(seed, f"aiding/gnss-{name}", ch, block=256).normal(ids, j0, j1 - j0, dtype, device)
            out.append(z[:, sel])
        return torch.cat(out, -1) * sig


def as_gnss(gnss: GNSS | dict) -> GNSS:
    """`gnss` itself, or the `GNSS` of a dict of its fields (unknown keys refused with a `TorchinsError`)."""
    if isinstance(gnss, GNSS):
        return gnss
    if isinstance(gnss, dict):
        return from_fields(GNSS, gnss)
    raise bad_input("monte_carlo", "gnss", gnss, "a GNSS(...) receiver model")
