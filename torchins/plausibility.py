"""Model parameters that make a noise model meaningless in float64, refused before any work.

An AR1 (Gauss-Markov) term with phi within `PHI_MARGIN` of 1 has a correlation time beyond 1e12 samples and a
stationary variance sigma2 / (1 - phi^2) set by the rounding of phi: `AR1(phi=1-1e-16, sigma2=1e-10)` claims a
stationary sd of 670 rad/s, which the filter would take as its initial uncertainty. A bias that does not
decorrelate over the flight is a random walk (RW) or a constant; the message says so.
"""
from __future__ import annotations

__all__ = ["PHI_MARGIN", "model_problem"]

import math

PHI_MARGIN = 1e-12


def model_problem(model, freq: float) -> str | None:
    """Why the `SensorModel` `model` (per-sample parameters at `freq` Hz) is meaningless, or None."""
    for axis, terms in enumerate(model.axes):
        for t in terms:
            if t.name == "AR1" and 1.0 - float(t.phi) < PHI_MARGIN:
                phi, s2 = float(t.phi), float(t.sigma2)
                gap = 1.0 - phi
                sd = math.sqrt(s2 / (gap * (1.0 + phi))) if gap > 0 else math.inf
                where = "" if model.axes[0] == model.axes[1] == model.axes[2] else f" (axis {axis})"
                return (f"AR1(phi={phi!r}){where} is within {PHI_MARGIN:g} of 1: its correlation time "
                        f"({1 / (freq * gap) if gap > 0 else math.inf:.3g} s) and stationary sd ({sd:.3g}) come "
                        f"from the rounding of phi: expected phi <= 1 - {PHI_MARGIN:g} (a bias that does not "
                        "decorrelate is a random walk RW)")
    return None
