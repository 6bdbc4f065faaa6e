"""Navigation statistics of a Monte-Carlo result (paper IV-D..F): errors, NEES, average NEES, coverage.

NEES of run i at epoch t: e^T Sigma^-1 e with e = [position_error, orientation_error] (6,) and Sigma the filter's
(6, 6) covariance of e. For a consistent filter it is chi-square with 6 degrees of freedom, so
- the average NEES over N runs, times N, is chi-square with 6N: two-sided bounds chi2_{6N}(alpha/2) / N and
  chi2_{6N}(1 - alpha/2) / N;
- the coverage, the fraction of runs with NEES <= chi2_6(level), is Binomial(N, level) / N: band
  level +- 1.96 sqrt(level (1 - level) / N).
`nees` is a differentiable torch function; the summaries return NumPy arrays.
"""
from __future__ import annotations

from typing import Any

__all__ = ["CoverageSummary", "ErrorSummary", "NeesSummary", "average_nees", "coverage", "fraction_inside",
           "mean_error", "nees", "relative_error"]

import math
from dataclasses import dataclass

import numpy as np
import torch
from scipy.stats import chi2

from .errors import TorchinsError, bad_input
from .results import MonteCarloResult
from .threads import library_call


@library_call  # batched 6x6 Cholesky solves: tiny matrices, one thread
def nees(result: MonteCarloResult) -> torch.Tensor:
    """NEES (N, E) of each run at each output epoch (Cholesky solves; differentiable).

    Where a covariance is singular (a filter started with P0 = 0 knows its initial state exactly), the NEES is
    e^T Sigma^+ e with the pseudo-inverse: 0 for an error in the null space that the filter rightly calls
    impossible, which a consistent filter's error is (it lies in the range of Sigma)."""
    e = torch.cat([result.position_error, result.orientation_error], -1)[..., None]  # (N, E, 6, 1)
    cov = result.covariance
    L, info = torch.linalg.cholesky_ex(cov)
    singular = info != 0
    if not bool(singular.any()):
        z = torch.linalg.solve_triangular(L, e, upper=False)
        return (z * z).sum((-2, -1))
    eye = torch.eye(6, dtype=cov.dtype, device=cov.device)
    L = torch.where(singular[..., None, None], eye, L)
    z = torch.linalg.solve_triangular(L, e, upper=False)
    out = (z * z).sum((-2, -1))
    idx = singular.nonzero(as_tuple=True)
    es = e[idx]
    pinv = torch.linalg.pinv(cov[idx], hermitian=True, rtol=1e-10)
    out = out.index_put(idx, (es.transpose(-1, -2) @ pinv @ es)[..., 0, 0])
    return out


def fraction_inside(values: Any, lower: Any, upper: Any) -> float:
    """Fraction of entries with lower <= value <= upper (arrays broadcast together)."""
    v = np.asarray(values, dtype=np.float64)
    if v.size == 0:
        raise bad_input("fraction_inside", "values", v.shape, "at least one value")
    return float(np.mean((v >= np.asarray(lower)) & (v <= np.asarray(upper))))


@dataclass(frozen=True)
class NeesSummary:
    """times (E,) s; mean (E,) average NEES; lower, upper: the (1 - alpha) two-sided bounds (floats);
    inside (E,) bool; fraction_inside: share of epochs inside the bounds; overconfident / underconfident:
    share of epochs above / below them."""

    times: np.ndarray
    mean: np.ndarray
    lower: float
    upper: float
    alpha: float
    n_runs: int
    inside: np.ndarray
    fraction_inside: float
    overconfident: float
    underconfident: float


def average_nees(result: MonteCarloResult, alpha: float = 0.05) -> NeesSummary:
    """Average NEES over runs per epoch with its two-sided chi-square bounds at level 1 - alpha."""
    if not (isinstance(alpha, (int, float)) and 0 < alpha < 1):
        raise bad_input("average_nees", "alpha", alpha, "a number in (0, 1)")
    N = result.n_runs
    m = nees(result).detach().mean(0).cpu().numpy()
    lo, hi = chi2.ppf(alpha / 2, 6 * N) / N, chi2.ppf(1 - alpha / 2, 6 * N) / N
    inside = (m >= lo) & (m <= hi)
    return NeesSummary(times=result.times.numpy(), mean=m, lower=float(lo), upper=float(hi), alpha=float(alpha),
                       n_runs=N, inside=inside, fraction_inside=float(inside.mean()),
                       overconfident=float((m > hi).mean()), underconfident=float((m < lo).mean()))


@dataclass(frozen=True)
class CoverageSummary:
    """times (E,) s; coverage (E,) fraction of runs with NEES <= threshold = chi2_6(level); lower, upper:
    the binomial band level +- 1.96 sqrt(level (1 - level) / N); inside (E,) bool; fraction_inside;
    overconfident / underconfident: share of epochs below / above the band."""

    times: np.ndarray
    coverage: np.ndarray
    level: float
    threshold: float
    lower: float
    upper: float
    n_runs: int
    inside: np.ndarray
    fraction_inside: float
    overconfident: float
    underconfident: float


def coverage(result: MonteCarloResult, level: float = 0.7) -> CoverageSummary:
    """Coverage of the filter's `level` confidence ellipsoids of [position, orientation], per epoch."""
    if not (isinstance(level, (int, float)) and 0 < level < 1):
        raise bad_input("coverage", "level", level, "a number in (0, 1)")
    N = result.n_runs
    thr = float(chi2.ppf(level, 6))
    c = (nees(result).detach() <= thr).double().mean(0).cpu().numpy()
    half = 1.96 * math.sqrt(level * (1 - level) / N)
    lo, hi = level - half, level + half
    inside = (c >= lo) & (c <= hi)
    return CoverageSummary(times=result.times.numpy(), coverage=c, level=float(level), threshold=thr, lower=lo,
                           upper=hi, n_runs=N, inside=inside, fraction_inside=float(inside.mean()),
                           overconfident=float((c < lo).mean()), underconfident=float((c > hi).mean()))


@dataclass(frozen=True)
class ErrorSummary:
    """Mean errors over runs, per epoch. position_axis (E, 3) mean |error| per axis (m); position_mean (E,)
    that averaged over the 3 axes (the paper's quantity); position_norm (E,) mean error norm; position_rms (E,)
    root mean square norm; the same for orientation (rad)."""

    times: np.ndarray
    position_axis: np.ndarray
    position_mean: np.ndarray
    position_norm: np.ndarray
    position_rms: np.ndarray
    orientation_axis: np.ndarray
    orientation_mean: np.ndarray
    orientation_norm: np.ndarray
    orientation_rms: np.ndarray


def mean_error(result: MonteCarloResult) -> ErrorSummary:
    """Mean absolute position / orientation errors over runs (per axis, axis-averaged, norm, RMS)."""
    out = {}
    for name in ("position", "orientation"):
        e = getattr(result, f"{name}_error").detach().cpu().numpy()
        ax = np.abs(e).mean(0)
        norm = np.linalg.norm(e, axis=-1)
        out.update({f"{name}_axis": ax, f"{name}_mean": ax.mean(-1), f"{name}_norm": norm.mean(0),
                    f"{name}_rms": np.sqrt((norm**2).mean(0))})
    return ErrorSummary(times=result.times.numpy(), **out)


_QUANTITIES = ("position_mean", "position_norm", "position_rms", "orientation_mean", "orientation_norm",
               "orientation_rms")


def relative_error(a: MonteCarloResult, b: MonteCarloResult, quantity: str = "position_mean") -> np.ndarray:
    """Per-epoch ratio (E,) of mean error of `a` to that of `b` (1.1 = A's error is 10% larger).

    quantity: one of the `ErrorSummary` fields position_mean (default), position_norm, position_rms,
    orientation_mean, orientation_norm, orientation_rms.
    """
    if quantity not in _QUANTITIES:
        raise bad_input("relative_error", "quantity", quantity, f"one of {', '.join(_QUANTITIES)}")
    if a.times.shape != b.times.shape or not torch.allclose(a.times.double(), b.times.double()):
        raise TorchinsError("relative_error: the two results have different output epochs: expected the same times")
    return getattr(mean_error(a), quantity) / getattr(mean_error(b), quantity)
