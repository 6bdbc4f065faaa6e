"""Empirical Haar wavelet variance (MODWT) and maximal-overlap Allan variance of time series.

Definitions (the conventions of the R packages wv and avar):

* Haar MODWT coefficient at scale tau = 2^j samples, for a window ending at sample t,
  ``W_t = (sum of the latest tau/2 samples - sum of the previous tau/2 samples) / tau``, over the
  ``M_j = T - tau + 1`` full windows (no boundary coefficients). The wavelet variance is ``mean(W_t^2)``:
  no mean is removed, since the Haar filter already cancels constants. Scales j = 1 .. J with
  ``J = floor(log2 T) - 1`` by default.
* 100(1 - alpha)% confidence interval from ``eta nu_hat / nu ~ chi2(eta)`` with Percival's
  ``eta3 = max(M_j / tau_j, 1)`` equivalent degrees of freedom. eta3 approximates the degrees of freedom of a
  process with a locally flat spectrum in each octave band. For white noise, random walk and AR1 the
  interval is conservative: the exact coverage of the nominal 95% interval (from the law of the quadratic
  form, checked by simulation in the tests) is ~97.7% at tau = 2 for white noise and above 99% at larger
  scales, where the true degrees of freedom approach ``3 M_j / tau_j``.
* Allan variance at cluster size m: ``AVAR(m) = 0.5 mean((abar_{t+m} - abar_t)^2)`` over the
  ``T - 2m + 1`` fully overlapping pairs of adjacent cluster means, hence ``AVAR(m) = 2 WV(2m)`` exactly.

Computation: block sums of length h are built in a pyramid, ``B_2h[t] = B_h[t] + B_h[t + h]``, so each
octave costs O(T) and never forms a long cumulative sum (whose rounding grows with T and with the mean).
Arbitrary (non power-of-two) cluster sizes use a cumulative sum of the de-meaned series instead.

One module, a little over 500 lines, because the wavelet and Allan variances share the block-sum pyramid, the
chi-square intervals and the readers of published values, and each is defined through the other.
"""
from __future__ import annotations

import os

__all__ = ["AllanVariance", "WaveletVariance", "allan_variance", "as_series", "biweight_constants", "check_freq",
           "load_av_json", "load_wv_json", "robust_scale", "wavelet_variance"]

import functools
import json
import math
import pathlib
from dataclasses import dataclass, field, replace
from typing import Any, Callable, Sequence

import numpy as np
import torch

from ..errors import TorchinsError, bad_input
from ..threads import intra_op, policy

_WHERE_WV = "wavelet_variance"
_WHERE_AV = "allan_variance"


# --------------------------------------------------------------------------------------------- inputs

def as_series(x, where: str, min_length: int = 4) -> torch.Tensor:
    """Validate a batch of series `(..., T)` and return it as a float64 tensor (a copy only if needed)."""
    if isinstance(x, torch.Tensor):
        t = x.detach().to(torch.float64)
    else:
        try:
            t = torch.as_tensor(np.asarray(x, dtype=np.float64))
        except (TypeError, ValueError):
            raise bad_input(where, "x", x, "an array of numbers of shape (..., T)") from None
    if t.ndim == 0:
        raise bad_input(where, "x", float(t), "an array of shape (..., T), not a scalar")
    T = t.shape[-1]
    if T < min_length:
        raise bad_input(where, "x (number of samples T)", T, f"at least {min_length} samples")
    if t.numel() == 0:
        raise bad_input(where, "x", tuple(t.shape), "a non-empty batch of series")
    flat = t.reshape(-1, T)
    bad = ~torch.isfinite(flat).all(-1)
    if bad.any():
        i = int(bad.nonzero()[0, 0])
        raise bad_input(where, f"x (series {_index(t.shape[:-1], i)})", "non-finite samples",
                        "finite numbers (remove or interpolate NaN/inf before calibration)")
    const = flat.amax(-1) == flat.amin(-1)
    if const.any():
        i = int(const.nonzero()[0, 0])
        raise bad_input(where, f"x (series {_index(t.shape[:-1], i)})", f"constant value {float(flat[i, 0]):g}",
                        "a series that varies (a constant series has zero variance at every scale)")
    return t


def _index(batch_shape, flat_i: int):
    return tuple(int(v) for v in np.unravel_index(flat_i, tuple(batch_shape))) if len(batch_shape) else ()


def check_freq(freq, where: str) -> float:
    try:
        f = float(freq)
    except (TypeError, ValueError):
        raise bad_input(where, "freq", freq, "the sampling frequency in Hz (a positive number)") from None
    if not (math.isfinite(f) and f > 0):
        raise bad_input(where, "freq", freq, "the sampling frequency in Hz (a positive number)")
    return f


def _check_alpha(alpha, where: str) -> float:
    a = float(alpha)
    if not 0 < a < 1:
        raise bad_input(where, "alpha", alpha, "a level in (0, 1), e.g. 0.05 for 95% intervals")
    return a


# --------------------------------------------------------------------------------------------- core

# Rows are processed in chunks of about this many samples, through two reused buffers: fresh allocations of
# large tensors at every scale cost more (page faults) than the arithmetic itself.
_CHUNK = 1 << 22


def _haar_reduce(x: torch.Tensor, halves: Sequence[int], reduce: Callable, threads: int) -> torch.Tensor:
    """Apply `reduce(h, D) -> (rows,)` to the differences of adjacent block sums for each half-width h.

    `x (..., T)`; `D[r, t] = B_h[r, t + h] - B_h[r, t]`, shape `(rows, T - 2h + 1)`, where `B_h[r, t]` is the sum
    of the h samples of row r starting at t; `halves` increasing. Powers of two use the pyramid
    ``B_2h[t] = B_h[t] + B_h[t + h]``, other sizes a cumulative sum. Returns `(..., len(halves))`.
    The series are de-meaned first: constants cancel in D, and small values keep the block sums exact.
    Runs on `threads` intra-op threads: each operation is one pass over memory, and more threads mostly wait
    for each other at the barriers (on a busy machine, for the slowest core).
    """
    with intra_op(threads):
        return _haar_blocks(x, halves, reduce)


def _haar_blocks(x: torch.Tensor, halves: Sequence[int], reduce: Callable) -> torch.Tensor:
    T = x.shape[-1]
    flat = x.reshape(-1, T)
    out = torch.empty(flat.shape[0], len(halves), dtype=torch.float64)
    pow2 = all(h > 0 and h & (h - 1) == 0 for h in halves)
    rows = max(1, _CHUNK // T)
    for r0 in range(0, flat.shape[0], rows):
        xc = flat[r0] if rows == 1 else flat[r0:r0 + rows]  # one long row: 1-D views are faster
        xc = xc - xc.mean(-1, keepdim=True)
        res = out[r0:r0 + rows]
        dbuf = torch.empty_like(xc)
        if pow2:
            B, nb, h, L = xc, torch.empty_like(xc), 1, T
            for k, target in enumerate(halves):
                while h < target:
                    torch.add(B[..., : L - h], B[..., h:L], out=nb[..., : L - h])
                    B, nb = nb, B
                    L, h = L - h, 2 * h
                res[:, k] = reduce(h, torch.sub(B[..., h:L], B[..., : L - h], out=dbuf[..., : L - h]))
        else:
            S = torch.nn.functional.pad(torch.cumsum(xc, -1), (1, 0))
            for k, h in enumerate(halves):
                B = S[..., h:] - S[..., :-h]
                res[:, k] = reduce(h, torch.sub(B[..., h:], B[..., :-h], out=dbuf[..., : T - 2 * h + 1]))
    return out.reshape(x.shape[:-1] + (len(halves),))


def _sum_squares(h: int, D: torch.Tensor) -> torch.Tensor:
    return torch.linalg.vecdot(D, D)


def _chi2_interval(nu: torch.Tensor, dof: np.ndarray, alpha: float) -> tuple[torch.Tensor, torch.Tensor]:
    """`nu (..., J)`, `dof (J,)` -> the chi-square interval `dof nu / q(1 - alpha/2), dof nu / q(alpha/2)`."""
    from scipy.stats import chi2

    lo = torch.as_tensor(dof / chi2.ppf(1 - alpha / 2, dof), dtype=nu.dtype)
    hi = torch.as_tensor(dof / chi2.ppf(alpha / 2, dof), dtype=nu.dtype)
    return nu * lo, nu * hi


# ----------------------------------------------------------------------------------- robust scale

@functools.lru_cache(maxsize=16)
def biweight_constants(eff: float) -> tuple[float, float]:
    """Tuning constant c and consistency constant a of the Tukey-biweight M-estimator of scale.

    The estimator solves ``mean(psi(W / sigma)^2) = a`` with ``psi(r) = r (1 - r^2/c^2)^2`` for ``|r| < c``
    (0 beyond), ``a = E psi(Z)^2`` for standard normal Z (consistency at the Gaussian). Its asymptotic
    efficiency relative to the mean of squares at the Gaussian is ``E[Z chi'(Z)]^2 / (2 Var chi(Z))`` with
    ``chi = psi^2 - a``; c is the root of ``efficiency(c) = eff`` on the branch c >= 3, where efficiency
    increases to 1 (eff = 0.6 gives c = 4.4003, as in wv's robust option).
    """
    from scipy import integrate, optimize
    from scipy.stats import norm

    if not 0.2 < eff < 0.999:
        raise bad_input("robust wavelet variance", "eff", eff, "an efficiency in (0.2, 0.999), e.g. 0.6")

    def moments(c):
        psi2 = lambda z: z * z * (1 - z * z / (c * c)) ** 4  # noqa: E731
        quad = lambda f: 2 * integrate.quad(lambda z: f(z) * norm.pdf(z), 0, c, epsabs=0, epsrel=1e-13)[0]  # noqa: E731
        a = quad(psi2)
        var_chi = quad(lambda z: psi2(z) ** 2) - a * a
        # E[Z chi'(Z)] = E[(Z^2 - 1) chi(Z)] by Stein's identity (chi is continuous and vanishes beyond c)
        m = quad(lambda z: z * z * psi2(z)) - a
        return a, m * m / (2 * var_chi)

    c = optimize.brentq(lambda c: moments(c)[1] - eff, 3.0, 60.0, xtol=1e-13)
    return float(c), float(moments(c)[0])


def robust_scale(W: torch.Tensor, eff: float = 0.6, tol: float = 1e-12, max_iter: int = 200) -> torch.Tensor:
    """Tukey-biweight M-estimate of ``E W^2`` for Gaussian zero-mean coefficients `W (..., M)` -> `(...,)`.

    Root of ``s = G(s) := s mean(psi(W/sqrt s)^2) / a``, started at ``mean(W^2) / a``. G is increasing and the
    start lies above every root, so the fixed-point iterates decrease monotonically to the largest root: the
    one that keeps the bulk of the data (the equation also has a spurious small root where most coefficients
    are rejected). Once the iterates move by less than 1%, Newton steps on ``G(s) - s`` finish quadratically.
    Converged to `tol` relative, unlike a golden-section search of the squared residual (wv, ~1e-4).
    """
    c, a = biweight_constants(float(eff))
    W2 = W * W
    s = W2.mean(-1) / a
    for _ in range(max_iter):
        u = W2 / (s.unsqueeze(-1) * c * c)
        w = torch.clamp(1 - u, min=0)
        G = (W2 * w**4).mean(-1) / a
        dG = 4 * (W2 * u * w**3).mean(-1) / (a * s)  # dG/ds
        newton = s - (G - s) / (dG - 1)
        close = (torch.abs(G - s) < 1e-2 * s) & (dG < 0.95) & (newton > 0)
        new = torch.where(close, newton, G)
        done = bool((torch.abs(new - s) <= tol * s).all())
        s = new
        if done:
            break
    return s


# -------------------------------------------------------------------------------------------- results

class _Batched:
    """Selection of series (not scales) in a variance result: `res[0]` is the first channel."""

    @property
    def batch_shape(self) -> torch.Size:
        return self.variance.shape[:-1]

    def __len__(self):
        return self.variance.shape[-1]

    def __getitem__(self, idx):
        if not self.batch_shape:
            raise TorchinsError(f"{type(self).__name__}: a single series has no batch dimension to index")
        names = None
        if self.channels is not None:
            sel = np.arange(len(self.channels))[idx]
            names = tuple(self.channels[i] for i in np.atleast_1d(sel))
        return replace(self, variance=self.variance[idx], ci_low=self.ci_low[idx], ci_high=self.ci_high[idx],
                       channels=names)


@dataclass(frozen=True)
class WaveletVariance(_Batched):
    """Empirical Haar wavelet variance of a batch of series.

    Attributes (J scales; `...` is the batch shape of the input series, e.g. channels):
        tau:      `(J,)` int64, scales in samples (2, 4, ..., 2^J).
        scales:   `(J,)` float64, scales in seconds, tau / freq.
        variance: `(..., J)` float64, wavelet variance in (unit of x)^2.
        ci_low, ci_high: `(..., J)` float64, the 100(1 - alpha)% chi-square interval (see `dof`).
        n_coef:   `(J,)` int64, number of coefficients M_j = T - tau_j + 1.
        dof:      `(J,)` float64, equivalent degrees of freedom of the interval: eta3 = max(M_j / tau_j, 1),
                  times `eff` for the robust estimator (its variance is larger by 1/eff).
        freq:     sampling frequency (Hz); n: series length T; robust, eff, alpha: estimator options.
        channels: optional names along the first batch dimension (e.g. "Gyro. X"), or a 1-tuple naming a
                  single series.
    """

    tau: torch.Tensor
    scales: torch.Tensor
    variance: torch.Tensor
    ci_low: torch.Tensor
    ci_high: torch.Tensor
    n_coef: torch.Tensor
    dof: torch.Tensor
    freq: float
    n: int
    robust: bool = False
    eff: float = 0.6
    alpha: float = 0.05
    channels: tuple | None = field(default=None)


    def truncate(self, max_scale: int) -> "WaveletVariance":
        """Keep the scales tau <= max_scale samples."""
        keep = self.tau <= int(max_scale)
        if not keep.any():
            raise bad_input("WaveletVariance.truncate", "max_scale", max_scale, f">= {int(self.tau[0])} samples")
        return replace(self, tau=self.tau[keep], scales=self.scales[keep], variance=self.variance[..., keep],
                       ci_low=self.ci_low[..., keep], ci_high=self.ci_high[..., keep],
                       n_coef=self.n_coef[keep], dof=self.dof[keep])

    def to_dict(self) -> dict:
        return {"kind": "haar_wv", "freq": self.freq, "n": self.n, "robust": self.robust, "eff": self.eff,
                "alpha": self.alpha, "channels": list(self.channels) if self.channels else None,
                "tau": self.tau.tolist(), "scales": self.scales.tolist(), "variance": self.variance.tolist(),
                "ci_low": self.ci_low.tolist(), "ci_high": self.ci_high.tolist(), "n_coef": self.n_coef.tolist(),
                "dof": self.dof.tolist()}

    @classmethod
    def from_dict(cls, d: dict) -> "WaveletVariance":
        f = torch.float64
        return cls(tau=torch.tensor(d["tau"], dtype=torch.int64), scales=torch.tensor(d["scales"], dtype=f),
                   variance=torch.tensor(d["variance"], dtype=f), ci_low=torch.tensor(d["ci_low"], dtype=f),
                   ci_high=torch.tensor(d["ci_high"], dtype=f), n_coef=torch.tensor(d["n_coef"], dtype=torch.int64),
                   dof=torch.tensor(d["dof"], dtype=f), freq=float(d["freq"]), n=int(d["n"]),
                   robust=bool(d["robust"]), eff=float(d["eff"]), alpha=float(d["alpha"]),
                   channels=tuple(d["channels"]) if d.get("channels") else None)


@dataclass(frozen=True)
class AllanVariance(_Batched):
    """Empirical maximal-overlap Allan variance of a batch of series.

    Attributes (K cluster sizes; `...` the batch shape):
        m:        `(K,)` int64, cluster sizes in samples.
        taus:     `(K,)` float64, cluster durations in seconds, m / freq.
        variance: `(..., K)` float64, Allan variance in (unit of x)^2.
        ci_low, ci_high: `(..., K)`, 100(1 - alpha)% chi-square interval with `dof` degrees of freedom:
                  the same eta3 as the wavelet variance at scale 2m, ``max((T - 2m + 1) / (2m), 1)``
                  (AVAR(m) = 2 WV(2m), so the two intervals are the same statement).
        dof:      `(K,)` float64.
        rel_error: `(K,)` float64, ``1 / sqrt(2 (T/m - 1))``, the classical one-sigma relative error of the
                  Allan deviation used by avar and the IEEE-952 annex (for comparison only).
        freq, n, alpha, channels: as in `WaveletVariance`.
    """

    m: torch.Tensor
    taus: torch.Tensor
    variance: torch.Tensor
    ci_low: torch.Tensor
    ci_high: torch.Tensor
    dof: torch.Tensor
    rel_error: torch.Tensor
    freq: float
    n: int
    alpha: float = 0.05
    channels: tuple | None = field(default=None)

    @property
    def adev(self) -> torch.Tensor:
        """Allan deviation `(..., K)` in the unit of x."""
        return self.variance.sqrt()



# ------------------------------------------------------------------------------------------ estimators

def wavelet_variance(x: Any, freq: float, robust: bool = False, eff: float = 0.6, alpha: float = 0.05,
                     max_scale: int | None = None, threads: int | None = None) -> WaveletVariance:
    """Haar MODWT wavelet variance of series `x (..., T)` sampled at `freq` Hz (see the module docstring).

    Args:
        x: array or tensor `(..., T)`, any batch shape (channels, replicates); converted to float64.
        freq: sampling frequency in Hz (scales are reported in seconds as tau / freq).
        robust: use the Tukey-biweight M-estimator of scale (efficiency `eff` at the Gaussian) instead of the
            mean of squares; it bounds the influence of outliers. Its interval is the chi-square interval with
            ``eff * eta3`` degrees of freedom (wv instead rescales the classical interval's half-widths by
            ``1/sqrt(eff)`` around the robust value, which can go negative and needs an ad hoc floor).
        eff: efficiency of the robust estimator, 0.6 as in wv.
        alpha: 1 - confidence level of the intervals.
        max_scale: largest scale to keep, in samples (default ``2^(floor(log2 T) - 1)``).
        threads: intra-op CPU threads (None: `torchins.threads.policy()`, 1 unless a block asks for more).
    Returns:
        `WaveletVariance`.

    Raises:
        TorchinsError: a series too short for two scales, a non-positive `freq`, non-finite samples.

    Example:
        >>> import torch
        >>> x = torch.randn(2**12, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
        >>> wv = wavelet_variance(x, freq=100.0)
        >>> wv.tau[:3].tolist(), wv.scales[:3].tolist()  # scales in samples, and in s
        ([2, 4, 8], [0.02, 0.04, 0.08])
        >>> bool(abs(wv.variance[0] * 2 - 1) < 0.1)  # white noise of variance 1: WV(tau) = 1 / tau
        True
    """
    x = as_series(x, _WHERE_WV)
    freq = check_freq(freq, _WHERE_WV)
    alpha = _check_alpha(alpha, _WHERE_WV)
    threads = policy(threads, _WHERE_WV)
    T = x.shape[-1]
    J = int(math.floor(math.log2(T))) - 1
    if max_scale is not None:
        if isinstance(max_scale, bool) or int(max_scale) != max_scale or max_scale < 2:
            raise bad_input(_WHERE_WV, "max_scale", max_scale, "a scale in samples >= 2")
        if max_scale > 2**J:
            raise bad_input(_WHERE_WV, "max_scale", max_scale, f"at most 2^{J} = {2**J} samples for T = {T}")
        J = int(math.floor(math.log2(max_scale)))
    tau = 2 ** np.arange(1, J + 1)
    M = T - tau + 1
    halves = [int(t) // 2 for t in tau]
    if robust:
        nu = _haar_reduce(x, halves, lambda h, D: robust_scale(D, eff), threads) / torch.as_tensor(tau, dtype=torch.float64) ** 2
    else:
        nu = _haar_reduce(x, halves, _sum_squares, threads) / torch.as_tensor(M * tau.astype(np.float64) ** 2)
    dof = np.maximum(M / tau, 1.0) * (float(eff) if robust else 1.0)
    lo, hi = _chi2_interval(nu, dof, alpha)
    return WaveletVariance(tau=torch.as_tensor(tau, dtype=torch.int64), scales=torch.as_tensor(tau / freq),
                           variance=nu, ci_low=lo, ci_high=hi, n_coef=torch.as_tensor(M, dtype=torch.int64),
                           dof=torch.as_tensor(dof), freq=freq, n=T, robust=bool(robust), eff=float(eff),
                           alpha=alpha)


def allan_variance(x: Any, freq: float, taus: Any = None, alpha: float = 0.05, threads: int | None = None) -> AllanVariance:
    """Maximal-overlap Allan variance of series `x (..., T)` sampled at `freq` Hz.

    Args:
        x: array or tensor `(..., T)`.
        freq: sampling frequency in Hz.
        taus: cluster durations in seconds, each an integer number m >= 1 of samples with 2m <= T; by default
            the octaves m = 2, 4, ..., 2^J, J = floor(log2 T) - 1 (as avar).
        alpha: 1 - confidence level of the chi-square intervals (see `AllanVariance`).
        threads: intra-op CPU threads, as in `wavelet_variance`.
    Returns:
        `AllanVariance`.

    Raises:
        TorchinsError: a series too short, a non-positive `freq`, a duration that is not a whole number of
            samples or longer than T / 2.

    Example:
        >>> import numpy as np
        >>> av = allan_variance(np.random.default_rng(0).standard_normal(2**12), freq=100.0)
        >>> av.m[:3].tolist(), av.taus[:3].tolist()  # cluster sizes in samples, durations in s
        ([2, 4, 8], [0.02, 0.04, 0.08])
        >>> bool(abs(av.variance[0] * 2 - 1) < 0.1)  # white noise of variance 1: AV(m) = 1 / m
        True
    """
    x = as_series(x, _WHERE_AV)
    freq = check_freq(freq, _WHERE_AV)
    alpha = _check_alpha(alpha, _WHERE_AV)
    threads = policy(threads, _WHERE_AV)
    T = x.shape[-1]
    if taus is None:
        m = 2 ** np.arange(1, int(math.floor(math.log2(T))))
    else:
        tt = np.atleast_1d(np.asarray(taus, dtype=np.float64))
        if tt.ndim != 1 or tt.size == 0 or not np.isfinite(tt).all():
            raise bad_input(_WHERE_AV, "taus", taus, "a non-empty list of durations in seconds")
        m = np.rint(tt * freq).astype(np.int64)
        off = np.abs(m - tt * freq) > 1e-6 * np.maximum(tt * freq, 1)
        if off.any() or (m < 1).any():
            i = int(np.argmax(off | (m < 1)))
            raise bad_input(_WHERE_AV, "taus", float(tt[i]), f"a positive multiple of the sample period 1/{freq:g} s")
        if (2 * m > T).any():
            i = int(np.argmax(2 * m > T))
            raise bad_input(_WHERE_AV, "taus", float(tt[i]), f"at most {T // 2 / freq:g} s (2m <= T = {T} samples)")
        m = np.unique(m)
    n_pairs = T - 2 * m + 1
    av = _haar_reduce(x, [int(v) for v in m], _sum_squares, threads) / torch.as_tensor(2.0 * n_pairs * m.astype(np.float64) ** 2)
    dof = np.maximum(n_pairs / (2 * m), 1.0)
    lo, hi = _chi2_interval(av, dof, alpha)
    rel = 1 / np.sqrt(2 * np.maximum(T / m - 1, 1e-300))
    return AllanVariance(m=torch.as_tensor(m, dtype=torch.int64), taus=torch.as_tensor(m / freq), variance=av,
                         ci_low=lo, ci_high=hi, dof=torch.as_tensor(dof), rel_error=torch.as_tensor(rel),
                         freq=freq, n=T, alpha=alpha)


# ---------------------------------------------------------------------------- published variances

def _read_json(path, where):
    p = pathlib.Path(path)
    try:
        d = json.loads(p.read_text())
    except (OSError, ValueError) as e:
        raise bad_input(where, "path", str(path), f"a readable JSON file ({e.__class__.__name__})") from None
    for k in ("freq", "n", "channels"):
        if k not in d:
            raise bad_input(where, f"{p.name} key", k, "a file with 'freq', 'n' and 'channels'")
    return d


def load_wv_json(path: str | os.PathLike) -> WaveletVariance:
    """Read a published wavelet variance (wv's `wvar` exported as JSON: per channel `variance`, `ci_low`,
    `ci_high`, `scales` in s; top-level `freq`, `n`) into a `WaveletVariance` of batch shape `(channels,)`."""
    where = "load_wv_json"
    d = _read_json(path, where)
    names = tuple(d["channels"])
    chans = [d["channels"][c] for c in names]
    freq, n = float(d["freq"]), int(d["n"])
    scales = np.asarray(chans[0]["scales"], dtype=np.float64).reshape(-1)
    tau = np.rint(scales * freq).astype(np.int64)
    M = n - tau + 1
    f = torch.float64
    stack = lambda k: torch.tensor(np.array([np.asarray(c[k], dtype=np.float64) for c in chans]), dtype=f)  # noqa: E731
    robust = bool(np.atleast_1d(chans[0].get("robust", [False]))[0])
    eff = float(np.atleast_1d(chans[0].get("eff", [0.6]))[0])
    alpha = float(np.atleast_1d(chans[0].get("alpha", [0.05]))[0])
    dof = np.maximum(M / tau, 1.0) * (eff if robust else 1.0)
    return WaveletVariance(tau=torch.as_tensor(tau), scales=torch.as_tensor(scales), variance=stack("variance"),
                           ci_low=stack("ci_low"), ci_high=stack("ci_high"), n_coef=torch.as_tensor(M),
                           dof=torch.as_tensor(dof), freq=freq, n=n, robust=robust, eff=eff, alpha=alpha,
                           channels=names)


def load_av_json(path: str | os.PathLike) -> AllanVariance:
    """Read a published Allan variance (avar's output as JSON: per channel `levels` in s, `allan`; top-level
    `freq`, `n`) into an `AllanVariance` of batch shape `(channels,)`; intervals recomputed by chi-square."""
    where = "load_av_json"
    d = _read_json(path, where)
    names = tuple(d["channels"])
    chans = [d["channels"][c] for c in names]
    freq, n = float(d["freq"]), int(d["n"])
    taus = np.asarray(chans[0]["levels"], dtype=np.float64).reshape(-1)
    m = np.rint(taus * freq).astype(np.int64)
    av = torch.tensor(np.array([np.asarray(c["allan"], dtype=np.float64) for c in chans]))
    dof = np.maximum((n - 2 * m + 1) / (2 * m), 1.0)
    lo, hi = _chi2_interval(av, dof, 0.05)
    return AllanVariance(m=torch.as_tensor(m), taus=torch.as_tensor(taus), variance=av, ci_low=lo, ci_high=hi,
                         dof=torch.as_tensor(dof), rel_error=torch.as_tensor(1 / np.sqrt(2 * (n / m - 1))),
                         freq=freq, n=n, channels=names)
