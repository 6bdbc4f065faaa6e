"""Allan-variance linear regression (AVLR, IEEE Std 952-1997 annex C) on user-chosen tau regions.

In a region dominated by one process the Allan deviation is a straight line of known slope in log-log axes:

    process               AVAR(tau)               slope of ADEV   coefficient (unit u of the data, e.g. rad/s)
    quantisation  (QN)    3 Q^2 / tau^2            -1              Q  [u s]
    white noise   (WN)    N^2 / tau                -1/2            N  [u s^1/2]  (angle/velocity random walk)
    bias instab.  (BI)    (2 ln 2 / pi) B^2         0              B  [u]
    random walk   (RW)    K^2 tau / 3              +1/2            K  [u s^-1/2] (rate random walk)
    drift / ramp  (DR)    R^2 tau^2 / 2            +1              R  [u s^-1]

Each region is fitted by least squares in log10 ADEV with the slope fixed, i.e. the intercept is the mean of
``log10 adev - slope log10 tau`` over the levels inside the region (all levels weigh the same, as in the usual
graphical practice). The equivalent discrete per-sample model at the sensor rate f follows from the same
asymptotes: ``QN(q2 = Q^2 f^2)``, ``WN(sigma2 = N^2 f)``, ``RW(gamma2 = K^2 / f)``, ``DR(omega = R / f)``.

Bias instability has no finite state-space model. By default (``bi_model="ar1"``) it is replaced by the one
first-order Gauss-Markov process (AR1) whose Allan variance peaks, at the level ``(2 ln 2 / pi) B^2``, at the
tau of the smallest ADEV inside the BI region: correlation time ``Tc = tau_b / 1.8926`` (the AV of a GM process
peaks at tau = 1.8926 Tc), ``phi = exp(-1 / (Tc f))``, and sigma2 scaled so that the model's AV at tau_b equals
the level exactly. With ``bi_model=None`` the term is left out of `model` and only reported in coefficients.
"""
from __future__ import annotations

__all__ = ["AUTO_RULES", "AVLRResult", "GM_AV_PEAK", "avlr", "avlr_auto", "turn_on_bias"]

import math
from dataclasses import dataclass, field

import numpy as np
import torch

from ..errors import TorchinsError, bad_input
from ..processes import AR1, DR, QN, RC, RW, WN, Sum, as_sum
from .variance import AllanVariance, check_freq

_SLOPE = {"qn": -1.0, "wn": -0.5, "bi": 0.0, "rw": 0.5, "dr": 1.0}
# coefficient = (ADEV line at tau = 1 s) * factor
_FACTOR = {"qn": 1 / math.sqrt(3), "wn": 1.0, "bi": 1 / math.sqrt(2 * math.log(2) / math.pi), "rw": math.sqrt(3),
           "dr": math.sqrt(2)}
_COEF = {"qn": "Q", "wn": "N", "bi": "B", "rw": "K", "dr": "R"}
# x* = tau / Tc maximising (1 - (3 - 4 e^-x + e^-2x) / (2x)) / x, the AV shape of a Gauss-Markov process
GM_AV_PEAK = 1.8926

_WHERE = "avlr"


@dataclass(frozen=True)
class AVLRResult:
    """Result of `avlr` / `avlr_auto`.

    Attributes:
        coefficients: IEEE-952 coefficients of the fitted processes, keys among N, K, Q, R, B (see module doc).
        regions: the tau regions used, ``{"wn": (tau_min, tau_max), ...}`` in seconds (levels inside them).
        model: the equivalent discrete `Sum` at the sensor rate (bias instability as one AR1, or left out).
        freq: sensor rate (Hz).
        tau_bi: tau (s) of the ADEV minimum in the BI region, where the AR1 substitute peaks (None without BI).
        notes: how automatic choices were made (empty for user regions).
    """

    coefficients: dict
    regions: dict
    model: Sum
    freq: float
    tau_bi: float | None = None
    notes: tuple = field(default=())

    def adev_line(self, process: str, taus) -> np.ndarray:
        """The fitted straight line of `process` ('wn', 'rw', ...) on the ADEV plot at `taus` (s)."""
        if process not in self.regions:
            raise bad_input("AVLRResult.adev_line", "process", process, f"one of {sorted(self.regions)}")
        c = self.coefficients[_COEF[process]] / _FACTOR[process]
        return c * np.asarray(taus, dtype=np.float64) ** _SLOPE[process]


def _levels(av, freq):
    """(taus (K,), AV (K,), freq) from an `AllanVariance` of one series or a (taus, variance) pair."""
    if isinstance(av, AllanVariance):
        if av.batch_shape:
            raise bad_input(_WHERE, "av", f"batch of shape {tuple(av.batch_shape)}", "one series: pass av[i]")
        taus, var = av.taus.numpy(), av.variance.numpy()
        freq = av.freq if freq is None else freq
    else:
        try:
            taus, var = (np.asarray(a, dtype=np.float64) for a in av)
        except (TypeError, ValueError):
            raise bad_input(_WHERE, "av", av, "an AllanVariance or a pair (taus in s, Allan variance)") from None
        if taus.ndim != 1 or taus.shape != var.shape or taus.size < 2:
            raise bad_input(_WHERE, "av", f"shapes {taus.shape}, {var.shape}", "two 1-D arrays of the same length >= 2")
    if freq is None:
        raise bad_input(_WHERE, "freq", None, "the sensor rate in Hz (needed for the discrete model)")
    if not (np.isfinite(taus).all() and (taus > 0).all() and np.isfinite(var).all() and (var > 0).all()):
        raise bad_input(_WHERE, "av", "non-positive or non-finite values", "positive finite taus and variances")
    return taus, var, check_freq(freq, _WHERE)


def _region_mask(taus, region, name):
    try:
        lo, hi = (float(v) for v in region)
    except (TypeError, ValueError):
        raise bad_input(_WHERE, name, region, "a pair (tau_min, tau_max) in seconds") from None
    if not lo <= hi:
        raise bad_input(_WHERE, name, region, "tau_min <= tau_max")
    mask = (taus >= lo * (1 - 1e-9)) & (taus <= hi * (1 + 1e-9))
    if not mask.any():
        raise bad_input(_WHERE, name, (lo, hi), f"a region containing some of the taus {taus.min():g} .. {taus.max():g} s")
    return mask


def _fit_line(taus, adev, mask, proc) -> float:
    """Coefficient of `proc` from the fixed-slope log-log fit over the levels in `mask`."""
    log_c = np.mean(np.log10(adev[mask]) - _SLOPE[proc] * np.log10(taus[mask]))
    return float(10**log_c * _FACTOR[proc])


def _bi_as_ar1(B: float, tau_b: float, freq: float) -> AR1:
    """The AR1 whose Allan variance at tau_b equals the bias-instability level and peaks there."""
    Tc = tau_b / GM_AV_PEAK
    phi = math.exp(-1.0 / (Tc * freq))
    m = int(round(tau_b * freq))
    level = 2 * math.log(2) / math.pi * B * B
    unit = float(AR1(phi=phi, sigma2=1.0).allan_variance(torch.tensor([m], dtype=torch.float64))[0])
    return AR1(phi=phi, sigma2=level / unit)


def _assemble(coef: dict, regions: dict, taus, adev, freq, bi_model, notes=()) -> AVLRResult:
    terms = []
    if "qn" in coef:
        terms.append(QN(q2=(coef["qn"] * freq) ** 2))
    if "wn" in coef:
        terms.append(WN(sigma2=coef["wn"] ** 2 * freq))
    tau_b = None
    if "bi" in coef:
        inside = _region_mask(taus, regions["bi"], "bi")
        tau_b = float(taus[inside][np.argmin(adev[inside])])
        if bi_model == "ar1":
            terms.append(_bi_as_ar1(coef["bi"], tau_b, freq))
        elif bi_model is not None:
            raise bad_input(_WHERE, "bi_model", bi_model, "'ar1' or None")
    if "rw" in coef:
        terms.append(RW(gamma2=coef["rw"] ** 2 / freq))
    if "dr" in coef:
        terms.append(DR(omega=coef["dr"] / freq))
    if not terms:
        raise TorchinsError("avlr: no region given; pass at least one of wn=, rw=, qn=, dr=, bi= as (tau_min, tau_max)")
    return AVLRResult(coefficients={_COEF[k]: v for k, v in coef.items()}, regions=dict(regions), model=Sum(terms),
                      freq=freq, tau_bi=tau_b, notes=tuple(notes))


def avlr(av: AllanVariance, wn: tuple | None = None, rw: tuple | None = None, qn: tuple | None = None,
         dr: tuple | None = None, bi: tuple | None = None, freq: float | None = None, bi_model: str | None = "ar1") -> AVLRResult:
    """Fit IEEE-952 straight lines to the Allan deviation in the given tau regions (seconds).

    Args:
        av: an `AllanVariance` of one series (e.g. ``allan_variance(x, f)[0]``) or a pair (taus in s, AVAR).
        wn, rw, qn, dr, bi: regions ``(tau_min, tau_max)`` in seconds for white noise (slope -1/2), random
            walk (+1/2), quantisation (-1), drift (+1) and bias instability (0); None leaves a process out.
        freq: sensor rate in Hz (taken from `av` when it is an `AllanVariance`).
        bi_model: "ar1" (default) replaces bias instability by one AR1 in `model` (see module doc); None drops it.
    Returns:
        `AVLRResult` with IEEE coefficients and the equivalent discrete model.

    Raises:
        TorchinsError: a region outside the Allan variance's durations, or with fewer than two of them.

    Example:
        >>> import torch
        >>> from torchins.calibration import allan_variance
        >>> x = torch.randn(2**14, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
        >>> fit = avlr(allan_variance(x, freq=100.0), wn=(0.02, 10.0))
        >>> bool(abs(fit.model.terms[0].sigma2 - 1) < 0.1)
        True
    """
    taus, var, freq = _levels(av, freq)
    adev = np.sqrt(var)
    regions = {k: r for k, r in (("qn", qn), ("wn", wn), ("bi", bi), ("rw", rw), ("dr", dr)) if r is not None}
    coef = {k: _fit_line(taus, adev, _region_mask(taus, r, k), k) for k, r in regions.items()}
    return _assemble(coef, regions, taus, adev, freq, bi_model)


def _runs(ok: np.ndarray, start: int, stop: int) -> list[tuple[int, int]]:
    """Maximal runs [i, j) of True in ok[start:stop], in increasing order."""
    out, i = [], start
    while i < stop:
        if ok[i]:
            j = i
            while j < stop and ok[j]:
                j += 1
            out.append((i, j))
            i = j
        else:
            i += 1
    return out


def _pick_run(runs, last: bool):
    """The first (WN) or last (RW) run of at least two levels, else the longest; None when there is none."""
    if not runs:
        return None
    long = [r for r in runs if r[1] - r[0] >= 2]
    if long:
        return long[-1] if last else long[0]
    return max(runs, key=lambda r: r[1] - r[0])


AUTO_RULES = ("short", "long")


def avlr_auto(av: AllanVariance, freq: float | None = None, slope_tol: float = 0.25, max_rel_error: float = 0.25, n: int | None = None,
              rule: str = "short") -> AVLRResult:
    """AVLR with automatic regions for the usual white noise + random walk model, so studies run unattended.

    Rule (only levels whose ADEV relative error ``1 / sqrt(2 (n/m - 1))`` is at most `max_rel_error` count):
      1. local log-log slopes of the ADEV at each level, by central differences (one-sided at the ends);
      2. WN region, by `rule`:
         - "short" (default): among the runs of levels before the ADEV minimum whose slope lies within
           `slope_tol` of -1/2, the first one of at least two levels (white noise shows at short taus);
         - "long": the last run of at least two levels anywhere whose slope lies within `slope_tol` of -1/2
           (a Gauss-Markov process also falls with slope -1/2 beyond its correlation time, so this line
           carries the long-term power of the correlated noise), else the "short" choice.
         RW region: the last run within `slope_tol` of +1/2 after the minimum (with "long": after the white
         noise region too, as processes show in order of increasing tau); a lone level when no run is longer.
         The two rules agree whenever the ADEV has a single -1/2 line (white noise + random walk).
      3. a missing run is replaced by the tangent from below: N = min of ``adev sqrt(tau)`` over the levels up
         to the minimum, K = min of ``adev sqrt(3 / tau)`` over the levels from the minimum (the steepest line
         of that slope that stays under the curve); `notes` says when that happened.

    `n` (series length) is needed for the reliability cut when `av` is a (taus, variance) pair; without it all
    levels count.
    """
    if rule not in AUTO_RULES:
        raise bad_input("avlr_auto", "rule", rule, " or ".join(repr(r) for r in AUTO_RULES))
    taus, var, freq = _levels(av, freq)
    if isinstance(av, AllanVariance):
        n = av.n
    adev = np.sqrt(var)
    keep = np.ones(taus.size, bool) if n is None else 1 / np.sqrt(2 * np.maximum(n / (taus * freq) - 1, 1e-12)) <= max_rel_error
    if keep.sum() < 3:
        raise bad_input("avlr_auto", "av", f"{int(keep.sum())} reliable levels", "at least 3 levels (a longer series)")
    t, a = taus[keep], adev[keep]
    slope = np.gradient(np.log10(a), np.log10(t))
    imin = int(np.argmin(a))
    coef, regions, notes = {}, {}, []
    rw_from = imin
    for proc, lo, hi in (("wn", 0, imin + 1), ("rw", imin, t.size)):
        if proc == "rw":
            lo = rw_from
        ok = np.abs(slope - _SLOPE[proc]) <= slope_tol
        run = _pick_run(_runs(ok, lo, hi), last=proc == "rw")
        if proc == "wn" and rule == "long":
            long = [r for r in _runs(ok, 0, t.size) if r[1] - r[0] >= 2]
            if long:
                run = long[-1]
                # processes show in order of increasing tau (IEEE 952): the random walk lies beyond
                rw_from = max(imin, run[1] - 1)
                notes.append(f"WN from the long-scale -1/2 line, tau {t[run[0]]:g} .. {t[run[1] - 1]:g} s")
        if run is not None:
            regions[proc] = (float(t[run[0]]), float(t[run[1] - 1]))
            idx = np.arange(t.size)
            coef[proc] = _fit_line(t, a, (idx >= run[0]) & (idx < run[1]), proc)
        else:
            seg = slice(lo, hi)
            k = lo + int(np.argmin(a[seg] / t[seg] ** _SLOPE[proc]))
            regions[proc] = (float(t[k]), float(t[k]))
            coef[proc] = _fit_line(t, a, np.arange(t.size) == k, proc)
            notes.append(f"no {proc.upper()} slope region found: tangent from below at tau = {t[k]:g} s")
    return _assemble(coef, regions, t, a, freq, None, notes)


def turn_on_bias(x: torch.Tensor, model: Sum | str) -> RC | None:
    """A random constant (turn-on bias) sized from a static recording: RC(sigma2 = var(x) - the white noise's
    sigma2 of `model`), or None when that is not positive.

    An AVLR white noise + random walk model has no state for the offset a correlated sensor error holds when
    the filter starts; the recording's variance beyond its white noise is that offset's spread (exactly, for
    a stationary Gauss-Markov error observed much longer than its correlation time). x: (T,) one channel in
    its unit (rad/s or m/s^2)."""
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 1 or x.size < 2:
        raise bad_input("turn_on_bias", "x", x.shape, "one channel (T,) with T >= 2")
    white = sum(float(t.sigma2) for t in as_sum(model) if t.name == "WN")
    v = float(np.var(x)) - white
    return RC(sigma2=v) if v > 0 else None
