"""The one time loop: B replicates of a `Problem` through a filter, chunk of IMU samples by chunk.

Replicate i (an id) draws everything random from streams keyed by (seed, i): its IMU noise (from the noise
source), its initial estimation error and each measurement's noise. Its outputs are therefore identical whatever
the batch it runs in and the chunk length; only B x time_chunk x 6 IMU noise values are in memory at once.

The loop hands each filter a `Chunk`: the samples t0 .. t0 + T - 1 (taking epoch t0 to t0 + T), the measured
IMU noise, and the fixes (one `Fixes` per measurement) and output numbers of the epochs in [k_lo, k_hi). The
first chunk is epoch 0 alone (T = 0): a fix there updates the prior before the first output. Filters follow the
protocol of `torchins.filters`; `Observer`s (the output `Recorder`, a loss) are called by the torch filters at
output epochs and after each measurement update.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np
import torch

from . import so3
from .ekf import covariance_sqrt
from .problem import Problem
from .rng import NormalStream

__all__ = ["Chunk", "Fixes", "Observer", "Recorder", "initial_errors", "make_chunk", "perturbed_start",
           "run_replicates", "INITIAL_ERROR_TAG"]

INITIAL_ERROR_TAG = "ekf/initial-error"


def initial_errors(seed: int, ids: Sequence[int], P0: np.ndarray, dtype: torch.dtype = torch.float64,
                   device: str | torch.device = "cpu") -> torch.Tensor:
    """Initial estimation errors [dp, dv, dtheta] (B, 9) of replicates `ids`, drawn from N(0, P0) (9, 9)."""
    z = NormalStream(seed, INITIAL_ERROR_TAG, 9).initial(ids, dtype, device)
    L = torch.as_tensor(covariance_sqrt(P0), dtype=dtype, device=device)
    return z @ L.T


def perturbed_start(p: torch.Tensor, v: torch.Tensor, R: torch.Tensor, err: torch.Tensor) -> tuple:
    """Nominal start (B, ...) from true p (3,), v (3,), R (3, 3) and errors err (B, 9): p = p_hat + dp,
    v = v_hat + dv, R = R_hat Exp(dtheta)."""
    R_hat = R @ so3.exp(-err[:, 6:9])
    return p - err[:, 0:3], v - err[:, 3:6], R_hat


@dataclass(frozen=True)
class Fixes:
    """The fixes of one measurement in a chunk: epochs (J,) int64; first: the position of the first one in the
    measurement's plan; truth (J, m) noise-free values; noise (B, J, m) each replicate's noise (the measured
    value of fix j is truth[j] + noise[:, j])."""

    epochs: np.ndarray
    first: int
    truth: torch.Tensor
    noise: torch.Tensor


@dataclass(frozen=True)
class Chunk:
    """One call's worth of the loop (see the module docstring): IMU samples t0 .. t0 + T - 1; imu_noise: (gyro,
    accel) noise, each (B, T, 3) rad/s and m/s^2, or None when T = 0; events at epochs [k_lo, k_hi): fixes (one
    `Fixes` per measurement of the problem, in its order) and outputs numbered [out_lo, out_hi)."""

    t0: int
    T: int
    k_lo: int
    k_hi: int
    imu_noise: tuple | None
    fixes: tuple
    out_lo: int
    out_hi: int

    def due(self) -> dict:
        """epoch -> [(measurement number i, position jj in fixes[i]), ...] in measurement order."""
        out: dict = {}
        for i, f in enumerate(self.fixes):
            for jj, k in enumerate(f.epochs.tolist()):
                out.setdefault(k, []).append((i, jj))
        return out


def make_chunk(problem: Problem, ids, seed: int, t0: int, T: int, imu_noise, k_lo: int | None = None) -> Chunk:
    """The chunk of samples t0 .. t0 + T - 1 for replicates `ids`, its events at epochs [k_lo, t0 + T + 1)
    (k_lo default t0 + 1), measurement noise drawn from each measurement's streams."""
    k_lo = t0 + 1 if k_lo is None else k_lo
    k_hi = t0 + T + 1
    fixes = []
    for i, m in enumerate(problem.aiding):
        lo, hi = problem.fix_window(i, k_lo, k_hi)
        plan = problem.plans[i]
        fixes.append(Fixes(epochs=plan.epochs[lo:hi], first=lo, truth=problem.truths[i][lo:hi],
                           noise=m.noise(seed, ids, plan.index[lo:hi], problem.dtype, problem.device)))
    out_lo, out_hi = problem.output_window(k_lo, k_hi)
    return Chunk(t0=t0, T=T, k_lo=k_lo, k_hi=k_hi, imu_noise=imu_noise, fixes=tuple(fixes), out_lo=out_lo,
                 out_hi=out_hi)


class Observer:
    """Watches a torch filter's run: `output` at each output epoch, `fix` after each measurement update.
    Subclasses override what they need (both do nothing here)."""

    def output(self, filt, state, k: int, e: int) -> None:
        """State `state` at output epoch k, output number e."""

    def fix(self, filt, i: int, k: int, innovation: torch.Tensor, covariance: torch.Tensor) -> None:
        """Measurement i updated the state at epoch k: innovation (B, m), its covariance H P H^T + R (B or 1, m, m)."""


class Recorder(Observer):
    """Collects the filter's outputs (`filt.outputs`, each (B, ...)) at every output epoch of a batch."""

    def __init__(self):
        self.records: list[dict] = []

    def output(self, filt, state, k: int, e: int) -> None:
        self.records.append(filt.outputs(state, k))

    def finite_at(self, b: int, e: int) -> bool:
        """Whether replicate b's position error and covariance at output number e (of this batch) are finite."""
        vals = torch.cat([self.records[e][key][b].flatten() for key in ("position_error", "covariance")])
        return bool(torch.isfinite(vals).all())

    def result(self) -> dict:
        """Outputs stacked over the epochs, each (B, E, ...), on the CPU."""
        return {key: torch.stack([r[key] for r in self.records], 1).cpu() for key in self.records[0]}


def run_replicates(problem: Problem, filt, ids, source, seed: int, *, time_chunk: int = 1000,
                   observers=(), check: Callable | None = None, report: Callable | None = None):
    """Run replicates `ids` of `problem` through `filt` (a filter of `torchins.filters`) and return its final
    state. source: the IMU noise source (`open(ids, seed, n_samples, dtype, device)`); observers: called by the
    filter (see `Observer`); check(state, chunk): after each chunk (e.g. divergence); report(fraction done)."""
    n = problem.n_steps
    ref = problem.reference
    stream = source.open(ids, seed, n, problem.dtype, problem.device)
    err0 = initial_errors(seed, ids, problem.P0, problem.dtype, problem.device)
    state = filt.start(*perturbed_start(ref.p[0], ref.v[0], ref.R[0], err0), ids)
    state = filt.advance(state, make_chunk(problem, ids, seed, 0, 0, None, k_lo=0), observers)
    for t0 in range(0, n, time_chunk):
        T = min(time_chunk, n - t0)
        chunk = make_chunk(problem, ids, seed, t0, T, stream.next(T))
        state = filt.advance(state, chunk, observers)
        if check is not None:
            check(state, chunk)
        if report is not None:
            report((t0 + T) / n)
    return state
