"""Checks of a fitted noise model against the recording it came from, and its datasheet (IEEE-952) summary.

A fit can be numerically optimal and still not be what the data say. `fit_warnings` flags three cases:

- a term that vanished: its wavelet variance is below `NEGLIGIBLE` of the empirical one at every scale (a
  variance driven to its bound, zero: the data do not support the term; drop it from the structure);
- a Gauss-Markov (AR1) term whose correlation time exceeds the recording (phi -> 1) or sits at the bound put on
  it: a recording of T s cannot tell it from a random walk, and its stationary variance, which the filter takes
  as that state's initial uncertainty, is extrapolated, not measured;
- the model's WV outside the empirical confidence band at consecutive scales spanning at least `BAND_DECADES`
  decades: the structure misses a feature of the data there.

`bound_tau_c` bounds AR1 correlation times (the `calibrate` default bounds them by the recording length), and
`ieee952_summary` gives the datasheet figures: angle / velocity random walk, bias instability, rate /
acceleration random walk, in the units datasheets use.
"""
from __future__ import annotations

__all__ = ["BAND_DECADES", "BI_FACTOR", "FitWarning", "IEEE952_UNITS", "NEGLIGIBLE", "bound_tau_c", "fit_warnings",
           "ieee952", "ieee952_summary", "summary_table"]

import dataclasses
import math

import numpy as np
import torch

from ..processes import AR1, Sum

NEGLIGIBLE = 1e-3
"""A term below this share of the empirical WV at every scale has vanished."""
BAND_DECADES = 1.0
"""Model WV outside the confidence band over at least this many decades of scales is flagged."""
BI_FACTOR = math.sqrt(2.0 * math.log(2.0) / math.pi)
"""Minimum of the Allan deviation of a flicker (bias-instability) floor B: 0.664 B (IEEE-952)."""


@dataclasses.dataclass(frozen=True)
class FitWarning:
    """One problem of a fitted model of one channel.

    kind: "vanished", "long_memory" or "outside_band"; message: one line for the console and the YAML; span:
    (tau_low, tau_high) in s for "outside_band" (the scales concerned), else None.
    """

    kind: str
    message: str
    span: tuple | None = None


def bound_tau_c(model: Sum, max_tau_c: float, freq: float) -> tuple[Sum, list[str]]:
    """`model` with every AR1 term of correlation time above `max_tau_c` (s) replaced by the AR1 at that
    correlation time with the same innovation variance (at scales below both correlation times the two have
    the same WV), and a note per bounded term."""
    phi_max = math.exp(-1.0 / (max_tau_c * freq))
    terms, notes = [], []
    for t in model:
        if t.name == "AR1" and float(t.phi) > phi_max:
            tau = float(t.tau_c(freq)) if float(t.phi) < 1 else math.inf
            notes.append(f"AR1 tau_c {tau:.3g} s bounded to {max_tau_c:.3g} s")
            t = AR1(phi=phi_max, sigma2=float(t.sigma2))
        terms.append(t)
    return Sum(terms), notes


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) index of each run of True in `mask`."""
    out, start = [], None
    for j, m in enumerate(list(mask) + [False]):
        if m and start is None:
            start = j
        elif not m and start is not None:
            out.append((start, j - 1))
            start = None
    return out


def fit_warnings(model: Sum, wv, series: int, duration: float, max_tau_c: float | None = None) -> list[FitWarning]:
    """Warnings (module docstring) of `model`, fitted to series `series` of the `WaveletVariance` `wv` of a
    recording `duration` s long; `max_tau_c`: the bound put on AR1 correlation times (s), if any."""
    tau = wv.tau.to(torch.float64)
    scales = wv.scales.numpy()
    emp = wv.variance.reshape(-1, tau.numel())[series].numpy()
    lo = wv.ci_low.reshape(-1, tau.numel())[series].numpy()
    hi = wv.ci_high.reshape(-1, tau.numel())[series].numpy()
    freq = float(wv.freq)
    out = []
    for t in model:
        share = float(np.max(t.haar_wv(tau).detach().numpy() / np.where(emp > 0, emp, np.inf)))
        if not share >= NEGLIGIBLE:
            out.append(FitWarning("vanished", f"{t!r} is below {NEGLIGIBLE:.1%} of the WV at every scale (max "
                                              f"{share:.2g}): its variance is at its bound; the data do not "
                                              f"support a {t.name} term (drop it from the model)"))
    for t in model:
        if t.name != "AR1":
            continue
        tc = float(t.tau_c(freq)) if float(t.phi) < 1 else math.inf
        if max_tau_c is not None and abs(tc / max_tau_c - 1) < 1e-6:
            out.append(FitWarning("long_memory", f"AR1 tau_c at its bound {max_tau_c:.3g} s (the fit went "
                                                 "beyond): the recording cannot tell it from a random walk"))
        elif tc > duration:
            sd = math.sqrt(float(t.variance)) if float(t.phi) < 1 else math.inf
            out.append(FitWarning("long_memory", f"AR1 tau_c = {tc:.3g} s (phi = {float(t.phi):.9g}) exceeds the "
                                                 f"recording's {duration:.3g} s: indistinguishable from a random "
                                                 f"walk; its stationary sd {sd:.3g} is extrapolated (bound "
                                                 "correlation times, or model a RW)"))
    implied = model.haar_wv(tau).detach().numpy()
    for side, mask in (("below", implied < lo), ("above", implied > hi)):
        for a, b in _runs(mask):
            decades = math.log10(scales[b] / scales[a])
            if decades >= BAND_DECADES - 1e-9:
                out.append(FitWarning("outside_band", f"model WV {side} the {100 * (1 - wv.alpha):g}% band over "
                                                      f"tau {scales[a]:.3g} .. {scales[b]:.3g} s ({decades:.1f} "
                                                      "decades): the structure misses the data there",
                                      (float(scales[a]), float(scales[b]))))
    return out


# ------------------------------------------------------------------------------------------------ IEEE-952
_S_PER_H = 3600.0
_DEG = 180.0 / math.pi
# (column, unit) per sensor, and the factor from the SI coefficient: N (unit/sqrt(Hz)), B (unit), K (unit*sqrt(Hz))
IEEE952_UNITS = {
    "gyro": {"N": ("angle random walk", "deg/sqrt(h)", _DEG * math.sqrt(_S_PER_H)),
             "B": ("bias instability", "deg/h", _DEG * _S_PER_H),
             "K": ("rate random walk", "deg/h/sqrt(h)", _DEG * _S_PER_H * math.sqrt(_S_PER_H))},
    "accel": {"N": ("velocity random walk", "m/s/sqrt(h)", math.sqrt(_S_PER_H)),
              "B": ("bias instability", "mg", 1.0 / 9.80665e-3),
              "K": ("acceleration random walk", "m/s/h/sqrt(h)", _S_PER_H * math.sqrt(_S_PER_H))},
}


def ieee952(model: Sum, freq: float, taus) -> dict:
    """SI IEEE-952 coefficients of `model` at rate `freq` (Hz): N from its white noise (unit/sqrt(Hz)), K from
    its random walks (unit*sqrt(Hz); None without one), B = min over cluster times `taus` (s) of the model's
    Allan deviation / 0.664 (unit; the datasheet reading of the ADEV floor), and its Gauss-Markov terms as
    (tau_c s, stationary sd unit)."""
    wn = sum(float(t.sigma2) for t in model if t.name == "WN")
    rw = [float(t.gamma2) for t in model if t.name == "RW"]
    m = torch.as_tensor(np.round(np.asarray(taus, dtype=np.float64) * freq), dtype=torch.float64)
    adev = model.allan_variance(m[m >= 1]).detach().clamp_min(0).sqrt()
    gm = [(float(t.tau_c(freq)), math.sqrt(float(t.variance))) for t in model if t.name == "AR1" and float(t.phi) < 1]
    return {"N": math.sqrt(wn / freq), "K": math.sqrt(sum(rw) * freq) if rw else None,
            "B": float(adev.min()) / BI_FACTOR if adev.numel() else None, "GM": gm}


def ieee952_summary(model: Sum, sensor: str, freq: float, taus) -> dict:
    """`ieee952` in the datasheet units of `sensor` ("gyro" or "accel"; other sensors keep SI):
    {label [unit]: value}, with the Gauss-Markov terms as "tau_c s / sd unit" strings."""
    coef = ieee952(model, freq, taus)
    units = IEEE952_UNITS.get(sensor)
    out = {}
    for key in ("N", "B", "K"):
        v = coef[key]
        if units is None:
            out[key] = v
        else:
            label, unit, factor = units[key]
            out[f"{label} [{unit}]"] = None if v is None else v * factor
    sd_factor = 1.0 if units is None else units["B"][2]
    out[f"Gauss-Markov [tau_c s, sd {'SI' if units is None else units['B'][1]}]"] = [
        [tc, sd * sd_factor] for tc, sd in coef["GM"]]
    return out


def summary_table(rows: list[tuple[str, str, dict]]) -> str:
    """Markdown table of (channel, method, `ieee952_summary`) rows sharing one sensor's columns."""
    if not rows:
        return ""
    cols = [k for k in rows[0][2] if not k.startswith("Gauss")]
    gm_key = next(k for k in rows[0][2] if k.startswith("Gauss"))
    lines = ["| channel | method | " + " | ".join(cols) + f" | {gm_key} |",
             "|---|---|" + "---|" * (len(cols) + 1)]
    for name, method, s in rows:
        gm = ", ".join(f"{tc:.3g} s, {sd:.3g}" for tc, sd in s[gm_key]) or "-"
        vals = ["-" if s[c] is None else f"{s[c]:.3g}" for c in cols]
        lines.append(f"| {name} | {method} | " + " | ".join(vals) + f" | {gm} |")
    return "\n".join(lines)
