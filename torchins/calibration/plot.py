"""Calibration figures: empirical WV with its interval band, model WVs and their decomposition (as the
paper's Figs. 3 and 12), and the Allan deviation with AVLR lines. Log-log axes, scales in seconds."""
from __future__ import annotations

__all__ = ["plot_av", "plot_wv"]

import torch

from ..errors import bad_input
from ..processes import Sum, as_sum
from .avlr import AVLRResult
from .gmwm import GMWMResult
from .variance import AllanVariance, WaveletVariance

_COMPONENT_COLORS = ["tab:blue", "tab:purple", "tab:orange", "tab:olive", "tab:cyan", "tab:pink",
                     "tab:gray"]


def _axes(ax):
    if ax is None:
        import matplotlib.pyplot as plt

        _, ax = plt.subplots(figsize=(6.0, 4.5))
    return ax


def _series(values: torch.Tensor, series: int) -> torch.Tensor:
    flat = values.reshape(-1, values.shape[-1])
    if not 0 <= series < flat.shape[0]:
        raise bad_input("plot", "series", series, f"an index in [0, {flat.shape[0]})")
    return flat[series]


def _model_of(model, series: int) -> Sum:
    if isinstance(model, GMWMResult):
        return model.models[series]
    if isinstance(model, AVLRResult):
        return model.model
    return as_sum(model)


def plot_wv(wv: WaveletVariance, model: GMWMResult | Sum | str | None = None, series: int = 0, ax: object = None, unit: str | None = None,
            title: str | None = None, components: bool = True, others: dict | None = None,
            warnings: dict | None = None, model_label: str = "model WV") -> object:
    """Plot series `series` of `wv` (red, with its interval band) and, if given, a model's WV (brown) with one
    dashed line per process; `others` adds labelled comparison models (e.g. ``{"AVLR": result}``).

    `model` and the values of `others` may be a `GMWMResult`, an `AVLRResult` or a fully set `Sum`.
    `unit` is the unit of the data (e.g. "rad/s"); the WV is in its square. `warnings`: {method: list of
    `diagnostics.FitWarning`} written in the panel; the scales where the first method's model leaves the band
    are shaded. The y-axis spans the data (band and estimate) and a decade around them: a term far below, e.g.
    a vanished one, leaves the view instead of squashing the data. Returns the matplotlib axes.
    """
    ax = _axes(ax)
    s = wv.scales.numpy()
    tau = wv.tau.to(torch.float64)
    low, high, est = (_series(v, series).numpy() for v in (wv.ci_low, wv.ci_high, wv.variance))
    ax.fill_between(s, low, high, color="tab:red", alpha=0.2, lw=0, label=f"{100 * (1 - wv.alpha):g}% interval")
    ax.loglog(s, est, "o-", color="tab:red", ms=3, lw=1, label="empirical WV")
    _data_limits(ax, low, high, est)
    if model is not None:
        m = _model_of(model, series)
        ax.loglog(s, m.haar_wv(tau).detach().numpy(), color="saddlebrown", lw=2, label=model_label)
        if components and len(m) > 1:
            for k, p in enumerate(m):
                ax.loglog(s, p.haar_wv(tau).detach().numpy(), "--", lw=1,
                          color=_COMPONENT_COLORS[k % len(_COMPONENT_COLORS)], label=_term_label(p, wv.freq))
    for k, (label, other) in enumerate((others or {}).items()):
        ax.loglog(s, _model_of(other, series).haar_wv(tau).detach().numpy(), "-", lw=1.5,
                  color=["tab:green", "black", "tab:cyan"][k % 3], label=label)
    ax.set_xlabel("scale tau [s]")
    ax.set_ylabel(f"wavelet variance [({unit})^2]" if unit else "wavelet variance")
    if title is None and wv.channels:
        title = wv.channels[series] if len(wv.channels) > series else None
    if title:
        ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    if warnings:
        _show_warnings(ax, warnings)
    # below the panel: inside, it would hide the long scales, where the data and the models part
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=3, frameon=False)
    return ax


def _data_limits(ax, *curves) -> None:
    """y-limits: the positive values of `curves`, one decade beyond each end."""
    import numpy as np

    v = np.concatenate([np.asarray(c, dtype=np.float64).ravel() for c in curves])
    v = v[np.isfinite(v) & (v > 0)]
    if v.size:
        ax.set_ylim(v.min() / 10.0, v.max() * 10.0)
        ax.set_autoscaley_on(False)


_SHORT = {"vanished": "term vanished", "long_memory": "AR1 beyond the recording", "outside_band": "outside the band"}


def _show_warnings(ax, warnings: dict) -> None:
    """Shade where the first method's model leaves the band; list each method's warnings in the panel."""
    first = True
    text = []
    for method, warns in warnings.items():
        for w in warns:
            if w.kind == "outside_band" and first:
                ax.axvspan(*w.span, color="tab:orange", alpha=0.15, lw=0)
            detail = f" {w.span[0]:.3g}-{w.span[1]:.3g} s" if w.span else ""
            term = f" {w.message.split('(')[0]}" if w.kind == "vanished" else ""
            text.append(f"{method}: {_SHORT[w.kind]}{term}{detail}")
        first = False
    if text:
        # top right: the WV of an inertial sensor falls from its white noise at short scales, leaving it empty
        ax.text(0.98, 0.98, "warning:\n" + "\n".join(dict.fromkeys(text)), transform=ax.transAxes, fontsize=6.5,
                color="darkred", va="top", ha="right",
                bbox={"boxstyle": "round", "fc": "white", "ec": "darkred", "alpha": 0.85})


def _term_label(p, freq: float) -> str:
    if p.name == "AR1":
        return f"AR1 (tau_c = {float(p.tau_c(freq)):.3g} s)"
    return p.name


def plot_av(av: AllanVariance, fit: AVLRResult | None = None, series: int = 0, ax: object = None,
            unit: str | None = None, title: str | None = None) -> object:
    """Allan deviation of series `series` with its interval band; with an `AVLRResult`, its straight lines
    and the ADEV of its equivalent model. Returns the matplotlib axes."""
    ax = _axes(ax)
    t = av.taus.numpy()
    ax.fill_between(t, _series(av.ci_low, series).sqrt().numpy(), _series(av.ci_high, series).sqrt().numpy(),
                    color="tab:red", alpha=0.2, lw=0, label=f"{100 * (1 - av.alpha):g}% interval")
    ax.loglog(t, _series(av.variance, series).sqrt().numpy(), "o-", color="tab:red", ms=3, lw=1, label="ADEV")
    if fit is not None:
        for k, proc in enumerate(fit.regions):
            ax.loglog(t, fit.adev_line(proc, t), ":", lw=1, color=_COMPONENT_COLORS[k], label=f"{proc.upper()} line")
        ax.loglog(t, fit.model.allan_variance(av.m.to(torch.float64)).sqrt().numpy(), color="tab:green", lw=1.5,
                  label="AVLR model")
    ax.set_xlabel("cluster time tau [s]")
    ax.set_ylabel(f"Allan deviation [{unit}]" if unit else "Allan deviation")
    if title:
        ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    return ax
