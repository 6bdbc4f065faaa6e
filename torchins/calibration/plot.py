"""Calibration figures: empirical WV with its interval band, model WVs and their decomposition (as the
paper's Figs. 3 and 12), and the Allan deviation with AVLR lines. Log-log axes, scales in seconds."""
from __future__ import annotations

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


def plot_wv(wv: WaveletVariance, model=None, series: int = 0, ax=None, unit: str | None = None,
            title: str | None = None, components: bool = True, others: dict | None = None):
    """Plot series `series` of `wv` (red, with its interval band) and, if given, a model's WV (brown) with one
    dashed line per process; `others` adds labelled comparison models (e.g. ``{"AVLR": result}``).

    `model` and the values of `others` may be a `GMWMResult`, an `AVLRResult` or a fully set `Sum`.
    `unit` is the unit of the data (e.g. "rad/s"); the WV is in its square. Returns the matplotlib axes.
    """
    ax = _axes(ax)
    s = wv.scales.numpy()
    tau = wv.tau.to(torch.float64)
    ax.fill_between(s, _series(wv.ci_low, series).numpy(), _series(wv.ci_high, series).numpy(), color="tab:red",
                    alpha=0.2, lw=0, label=f"{100 * (1 - wv.alpha):g}% interval")
    ax.loglog(s, _series(wv.variance, series).numpy(), "o-", color="tab:red", ms=3, lw=1, label="empirical WV")
    if model is not None:
        m = _model_of(model, series)
        ax.loglog(s, m.haar_wv(tau).detach().numpy(), color="saddlebrown", lw=2, label="model WV")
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
    ax.legend(fontsize=7)
    return ax


def _term_label(p, freq: float) -> str:
    if p.name == "AR1":
        return f"AR1 (tau_c = {float(p.tau_c(freq)):.3g} s)"
    return p.name


def plot_av(av: AllanVariance, fit: AVLRResult | None = None, series: int = 0, ax=None, unit: str | None = None,
            title: str | None = None):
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
