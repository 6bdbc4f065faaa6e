"""Summary windows and Monte-Carlo intervals of a study's conclusions.

A study concludes from window means: the error of a filter averaged over the epochs of a window and over the
runs, the ratio of two filters' such means (on the same noise realisations), a coverage error averaged over a
window. Each is a function of per-run window values, which are independent across runs (a run is one
replicate; epochs within a run are not independent), so its Monte-Carlo interval comes from the spread of those
per-run values:

- a mean m = mean_r x_r: m +- z sd(x) / sqrt(N);
- a ratio R = mean_r a_r / mean_r b_r of paired runs (common random numbers): the delta method on log R,
  var(log R) ~ [var(a) / ma^2 + var(b) / mb^2 - 2 cov(a, b) / (ma mb)] / N, interval R exp(+- z se), which
  stays positive and is accurate for the N of a study (tests check its coverage on simulated pairs).

Windows, from the GNSS outages [a_k, b_k) and `converge`/`after` (s): "before" = [t_0 + converge, a_1) (the
whole flight after convergence outside the outages when there is none), "outage" = the union of the outages,
"after" = the union of [b_k, b_k + after) outside any outage. An empty window is left out.
"""
from __future__ import annotations

import math

import numpy as np
from scipy.stats import norm

__all__ = ["WINDOWS", "window_masks", "run_window_means", "mean_interval", "ratio_interval", "Estimate"]

WINDOWS = ("before", "outage", "after")


def window_masks(times, outages, converge: float = 60.0, after: float = 60.0) -> dict:
    """Boolean masks (E,) of the summary windows (module docstring) over output epochs `times` (E,) s;
    outages: [(start, end)] s, sorted. Only non-empty windows are returned, in the order of WINDOWS."""
    t = np.asarray(times, dtype=np.float64)
    outs = sorted((float(a), float(b)) for a, b in outages or [])
    in_out = np.zeros(t.shape, bool)
    for a, b in outs:
        in_out |= (t >= a) & (t < b)
    start = t[0] + converge if t.size else 0.0
    before = (t >= start) & ~in_out
    if outs:
        before &= t < outs[0][0]
    aft = np.zeros(t.shape, bool)
    for _, b in outs:
        aft |= (t >= b) & (t < b + after)
    aft &= ~in_out
    masks = {"before": before, "outage": in_out, "after": aft}
    return {k: m for k, m in masks.items() if m.any()}


def run_window_means(values: np.ndarray, masks: dict) -> np.ndarray:
    """(W, N) mean over each window's epochs of per-run values (N, E), windows in the order of `masks`."""
    v = np.asarray(values, dtype=np.float64)
    return np.stack([v[:, m].mean(1) for m in masks.values()]) if masks else np.zeros((0, v.shape[0]))


class Estimate(tuple):
    """(value, low, high): a statistic and its two-sided Monte-Carlo interval."""

    __slots__ = ()

    def __new__(cls, value, low, high):
        return super().__new__(cls, (float(value), float(low), float(high)))

    value = property(lambda self: self[0])
    low = property(lambda self: self[1])
    high = property(lambda self: self[2])

    def scaled(self, k: float, shift: float = 0.0) -> "Estimate":
        return Estimate(self[0] * k + shift, self[1] * k + shift, self[2] * k + shift)

    def contains(self, x: float) -> bool:
        return self[1] <= x <= self[2]


def _z(level: float) -> float:
    return float(norm.ppf(0.5 + level / 2))


def mean_interval(x, level: float = 0.95) -> Estimate:
    """Mean of independent per-run values x (N,) (non-finite ones left out) with its normal-approximation
    interval (`torchins.navigation_errors.mean_interval`)."""
    from ..navigation_errors import mean_interval as vectorised

    return Estimate(*vectorised(np.asarray(x, dtype=np.float64).reshape(-1), level))


def ratio_interval(a, b, level: float = 0.95) -> Estimate:
    """mean(a) / mean(b) of paired per-run values a, b (N,) (same runs, e.g. two filters on common random
    numbers) with its delta-method interval on the log scale (module docstring)."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    ok = np.isfinite(a) & np.isfinite(b)
    a, b = a[ok], b[ok]
    n = a.size
    if n == 0:
        return Estimate(math.nan, math.nan, math.nan)
    ma, mb = a.mean(), b.mean()
    r = ma / mb
    if n < 2 or ma <= 0 or mb <= 0:
        return Estimate(r, math.nan, math.nan)
    c = np.cov(a, b, ddof=1)
    var = (c[0, 0] / ma**2 + c[1, 1] / mb**2 - 2 * c[0, 1] / (ma * mb)) / n
    se = math.sqrt(max(var, 0.0))
    k = math.exp(_z(level) * se)
    return Estimate(r, r / k, r * k)
