"""What aiding sources measuring on a fixed rate share: their plan on the IMU grid, outages, names, truth.

A source with rate r on an IMU at rate f measures at epochs k that are multiples of m = f / r (an integer), whose
time lies in none of its outage windows [t_start, t_end) and which pass the source's own rule (`keep`: e.g.
"the car is moving" or "the car stands still", read from the reference). Measurement number k / m keys its noise,
so the noise of a measurement does not depend on which other epochs the rules kept.
"""
from __future__ import annotations

__all__ = ["GridMeasurement", "check_name", "reference_speed"]

import re

import numpy as np
import torch

from ..errors import bad_input
from .base import Measurement, MeasurementPlan, Reference, integer_ratio, positive, validated_outages

_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]*\Z")


def check_name(where: str, name) -> str:
    """`name` if it is a valid stream name (a letter, then letters, digits or underscores), else raise."""
    if not isinstance(name, str) or not _NAME.match(name):
        raise bad_input(where, "name", name, "a name of letters, digits and underscores, starting with a letter")
    return name


def reference_speed(reference: Reference, epochs: np.ndarray) -> np.ndarray:
    """Speed |v| (J,) m/s of the reference at IMU epochs `epochs` (J,)."""
    ep = torch.as_tensor(np.asarray(epochs, dtype=np.int64), device=reference.v.device)
    return torch.linalg.vector_norm(reference.v[ep], dim=-1).detach().cpu().numpy().astype(np.float64)


class GridMeasurement(Measurement):
    """A `Measurement` on the grid of its `rate` (Hz) with `outages` and a `name`, fields of the subclass (a frozen
    dataclass). Subclasses may override `keep` to drop grid epochs by a rule on the reference."""

    rate: float
    outages: tuple
    name: str

    def _check_grid_fields(self, where: str) -> None:
        """Validate rate, name and outages; store the outages sorted (called by the subclass's __post_init__)."""
        positive(where, "rate", self.rate)
        check_name(where, self.name)
        object.__setattr__(self, "outages", validated_outages(self.outages, where))

    def keep(self, reference: Reference, epochs: np.ndarray) -> np.ndarray:
        """Boolean mask (J,) of the grid epochs `epochs` (J,) at which the source measures (default: all)."""
        return np.ones(len(epochs), dtype=bool)

    def plan(self, reference: Reference) -> MeasurementPlan:
        where = type(self).__name__
        m = integer_ratio(where, "rate", self.rate, reference.freq)
        lo, hi = float(reference.span[0]), float(reference.span[1])
        for o in self.outages:
            if o.start < lo - 1e-9 or o.end > hi + 1e-9:
                raise bad_input(where, "outages", (o.start, o.end),
                                f"a window inside the trajectory's time span [{lo:g}, {hi:g}] s")
        t = np.asarray(reference.t, dtype=np.float64)
        k = np.arange(0, len(t), m)
        on = np.ones(len(k), dtype=bool)
        for o in self.outages:
            on &= (t[k] < o.start) | (t[k] >= o.end)
        k = k[on]
        epochs = k[self.keep(reference, k)]
        return MeasurementPlan(epochs=epochs, index=epochs // m, rows=self.rows())

    def truth(self, reference: Reference, epochs: np.ndarray) -> torch.Tensor:
        ep = torch.as_tensor(np.asarray(epochs, dtype=np.int64), device=reference.p.device)
        return self.h(reference.p[ep], reference.v[ep], reference.R[ep])

    def grid_config(self) -> dict:
        """Rate and outages as plain YAML values (the `name` is not a setting of the source, so, as for GNSS, it
        is not in `config()`)."""
        return dict(rate=self.rate, outages=[[o.start, o.end] for o in self.outages])
