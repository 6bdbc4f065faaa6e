"""Figures of Monte-Carlo results and studies (the paper's Figs. 4-13): errors, NEES with its bounds, coverage
with its band, heatmaps over time and an instance parameter, wavelet variances; and the views navigation
engineers expect: the predicted sigma envelope against the actual RMS error, error versus time per instance, a
plan view of the trajectory with its GNSS outages (`write_figures` draws all three for results).
GNSS outages are shaded light orange everywhere, apart from the translucent blue Monte-Carlo bands.

Every function takes plain numpy arrays (the summaries of `torchins.study.store`) or results, returns the
matplotlib Figure, and writes it to `path` when given (format from the suffix). Times are in s, errors in m
and deg, wavelet variances in the channel unit squared.
"""
from __future__ import annotations

__all__ = ["BAND_COLOR", "DEG", "ENVELOPE_AXES", "ERROR_PANELS", "HIGHLIGHT", "ORIENTATION_MEAN", "OUTAGE_COLOR",
           "POSITION_MEAN", "coverage_norm", "errors_vs_time_figure", "heatmaps", "navigation_figure", "nees_figure",
           "plan_view_figure", "ratio_norm", "relative_error_figure", "sigma_envelope_figure", "summary_of",
           "write_figures", "wv_channels_figure", "wv_instances_figure"]

import math
import pathlib
from typing import Mapping, Sequence

import matplotlib

matplotlib.use("Agg")  # figures are written to files; no display is needed or assumed
import matplotlib.lines  # noqa: E402
import matplotlib.patches  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import matplotlib.ticker  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib import colors  # noqa: E402

from .files import write_figure  # noqa: E402

DEG = 180.0 / math.pi
HIGHLIGHT = ("tab:purple", "tab:red", "tab:green", "tab:cyan")
OUTAGE_COLOR = "#fbe6c8"  # GNSS outages: light orange, apart from the grey Monte-Carlo bands and grids
BAND_COLOR = "tab:blue"  # Monte-Carlo bands (drawn translucent)
POSITION_MEAN = "mean |position error| over runs and N, E, D axes"
ORIENTATION_MEAN = "mean |orientation error| over runs and body axes"


def _wv_axes(ax, unit: str, legend_size: float) -> None:
    """Axis labels (scale in s, WV in the square of `unit`), log grid and legend of a wavelet-variance panel."""
    ax.set_xlabel("scale tau [s]")
    ax.set_ylabel(f"wavelet variance [({unit})^2]")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=legend_size)


def _save(fig, path):
    if path is not None:
        path = pathlib.Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        write_figure(path, fig, dpi=100)
        plt.close(fig)
    return fig


def _shade(ax, outages: Sequence[tuple[float, float]], label=True):
    for i, (a, b) in enumerate(outages):
        ax.axvspan(a, b, color=OUTAGE_COLOR, zorder=0, label="GNSS outage" if (i == 0 and label) else None)


def summary_of(result, level: float = 0.7, alpha: float = 0.05) -> dict:
    """The summary arrays (as stored per study cell) of a `MonteCarloResult`."""
    from .study.pipeline import summarise

    return summarise(result, level, alpha, ())


def navigation_figure(results: Mapping, outages: Sequence[tuple[float, float]] = (), path=None, level: float = 0.7,
                      alpha: float = 0.05, title: str | None = None, time_key: str = "times"):
    """Four panels for labelled results sharing their epochs: mean position error (m, mean |error| over runs
    and the N, E, D axes), mean orientation error (deg, likewise over the body axes), average NEES (log axis)
    with its two-sided (1 - alpha) chi-square bounds, and
    coverage of the `level` ellipsoids with its binomial band.

    results: {label: MonteCarloResult or summary dict (see `torchins.study.store`)}. time_key: "times"
    (absolute) or "t_rel" (relative to the outage start; give `outages` on that axis too).
    """
    sums = {k: (v if isinstance(v, Mapping) else summary_of(v, level, alpha)) for k, v in results.items()}
    fig, axes = plt.subplots(2, 2, figsize=(12, 7.5), sharex=True)
    (ax_p, ax_o), (ax_n, ax_c) = axes
    for ax in axes.flat:
        _shade(ax, outages)
    for k, (label, s) in enumerate(sums.items()):
        t, c = s[time_key], f"C{k}"
        ax_p.plot(t, s["position_mean"], color=c, label=label)
        ax_o.plot(t, s["orientation_mean"] * DEG, color=c, label=label)
        ax_n.plot(t, s["nees_mean"], color=c, label=label)
        ax_c.plot(t, s["coverage"] * 100, color=c, label=label)
    first = next(iter(sums.values()))
    lo, hi = first["nees_bounds"]
    n = int(first["n_runs"])
    ax_n.axhline(lo, color="k", ls="--", lw=0.8, label=f"{100 * (1 - alpha):.0f}% bounds (N={n})")
    ax_n.axhline(hi, color="k", ls="--", lw=0.8)
    ax_n.set_yscale("log")
    clo, chi = first["coverage_band"]
    ax_c.axhspan(clo * 100, chi * 100, color=BAND_COLOR, alpha=0.15, lw=0,
                 label=f"{level:.0%} +- Monte-Carlo band (N={n})")
    ax_c.axhline(level * 100, color="k", lw=0.8)
    ax_c.set_ylim(0, 100)
    ax_p.set_ylabel("mean position error [m]")
    ax_o.set_ylabel("mean orientation error [deg]")
    ax_p.set_title(POSITION_MEAN, fontsize=10)
    ax_o.set_title(ORIENTATION_MEAN, fontsize=10)
    ax_n.set_ylabel("average NEES (6 dof)")
    ax_c.set_ylabel(f"coverage of the {level:.0%} ellipsoid [%]")
    xl = "time from outage start [s]" if time_key == "t_rel" else "time [s]"
    for ax in (ax_n, ax_c):
        ax.set_xlabel(xl)
    for ax in axes.flat:
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8, loc="best")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, path)


# ------------------------------------------------------------------------------------------------ heatmaps
def _edges(values: np.ndarray, log: bool) -> np.ndarray:
    """Cell edges around sorted centres (geometric midpoints on a log axis)."""
    v = np.log10(values) if log else np.asarray(values, dtype=float)
    if v.size == 1:
        mid = np.array([v[0] - 0.5, v[0] + 0.5])
    else:
        inner = (v[1:] + v[:-1]) / 2
        mid = np.concatenate([[v[0] - (inner[0] - v[0])], inner, [v[-1] + (v[-1] - inner[-1])]])
    return 10**mid if log else mid


def _param_axis(params) -> tuple[np.ndarray, list[str] | None]:
    """(positions (n,), names): the instance parameter as numbers and None, or, for named instances (strings,
    e.g. sensors), their positions 0..n-1 in instance order and the names (a categorical axis, never log)."""
    values = list(params)
    if any(isinstance(v, str) for v in values):
        return np.arange(len(values), dtype=float), [str(v) for v in values]
    return np.asarray(values, dtype=float), None


def _param_text(v) -> str:
    return v if isinstance(v, str) else f"{v:.3g}"


def heatmaps(t: np.ndarray, params: np.ndarray, panels: Mapping[str, np.ndarray], cbar_label: str, norm,
             ylabel: str, outage: tuple[float, float] | None = None, cmap: str = "RdBu_r", path=None,
             title: str | None = None, note: str | None = None):
    """One heatmap per panel: x = time `t (E,)` s, y = instance parameter `params (n,)` (log axis when all
    positive and spanning more than a decade; named instances, strings: one row per name in instance order),
    colour = `panels[label] (n, E)` with the shared `norm`."""
    values, names = _param_axis(params)
    order = np.argsort(values, kind="stable")
    p = values[order]
    log = names is None and bool((p > 0).all() and p.size > 1 and p.max() / p.min() > 10)
    xe, ye = _edges(np.asarray(t, dtype=float), False), _edges(p, log)
    k = len(panels)
    # room for the names of a categorical axis (about 0.085 in per character at 10 pt), the panels kept as wide
    extra = 0.0 if names is None else 0.085 * max(map(len, names))
    fig, axes = plt.subplots(1, k, figsize=(5.6 * k + 0.8 + extra, 4.4), squeeze=False, sharey=True)
    mesh = None
    for ax, (label, v) in zip(axes[0], panels.items()):
        mesh = ax.pcolormesh(xe, ye, np.asarray(v)[order], norm=norm, cmap=cmap, shading="flat")
        if log:
            ax.set_yscale("log")
        if names is not None:
            ax.set_yticks(p, [names[i] for i in order])
        if outage is not None:
            for x in outage:
                ax.axvline(x, color="k", ls="--", lw=0.8)
        ax.set_title(label, fontsize=10)
        ax.set_xlabel("time from outage start [s]" if outage is not None else "time [s]")
    axes[0][0].set_ylabel(ylabel)
    left = 0.06 + (extra and (extra + 0.15) / fig.get_figwidth())
    fig.subplots_adjust(top=0.84 if title else 0.92, bottom=0.22 if note else 0.13, left=left, right=0.99)
    cb = fig.colorbar(mesh, ax=axes[0].tolist(), shrink=0.95, pad=0.02, fraction=_colorbar_fraction(fig))
    cb.set_label(cbar_label)
    if isinstance(norm, colors.LogNorm):
        ticks = [t for t in _RATIO_TICKS[norm.vmax > 130] if norm.vmin <= t <= norm.vmax]
        cb.ax.yaxis.set_major_locator(matplotlib.ticker.FixedLocator(ticks))
        cb.ax.yaxis.set_major_formatter(matplotlib.ticker.FixedFormatter([f"{t:g}" for t in ticks]))
        cb.ax.yaxis.set_minor_locator(matplotlib.ticker.NullLocator())
    if title:
        fig.suptitle(title)
    if note:
        fig.text(0.01, 0.02, note, fontsize=10, color="0.15")
    return _save(fig, path)


def ratio_norm(values: Sequence[np.ndarray], center: float = 100.0) -> colors.Normalize:
    """A logarithmic norm symmetric about `center` (%): a ratio r and its inverse get the same intensity."""
    finite = np.concatenate([np.asarray(v, float)[np.isfinite(v)].ravel() for v in values] + [np.array([center])])
    finite = finite[finite > 0]
    k = max(float(np.max(np.abs(np.log(finite / center)))), math.log(1.05))
    return colors.LogNorm(vmin=center * math.exp(-k), vmax=center * math.exp(k))


_RATIO_TICKS = ((80, 90, 95, 100, 105, 110, 125), (10, 20, 25, 33, 50, 67, 80, 100, 125, 150, 200, 300, 400, 500, 1000))


def coverage_norm(level: float) -> colors.Normalize:
    """Coverage error (percentage points) lies in [-100 level, 100 (1 - level)]: symmetric about 0 so that
    equal colour intensity means equal error either way."""
    d = 100 * max(level, 1 - level)
    return colors.Normalize(vmin=-d, vmax=d)


# ------------------------------------------------------------------------------------------------ lines
def nees_figure(t: np.ndarray, curves: Mapping[str, np.ndarray], params: np.ndarray, bounds: tuple[float, float],
                ylabel_param: str, outage: tuple[float, float] | None = None, path=None, title: str | None = None,
                alpha: float = 0.05, n_runs: int | None = None):
    """Average NEES over time, one panel per filter, one line per instance coloured by its parameter, with the
    chi-square bounds (named instances, strings: one colour per name). curves: {filter: (n, E)}."""
    p, names = _param_axis(params)
    log = names is None and bool((p > 0).all() and p.size > 1 and p.max() / p.min() > 10)
    top = p.max() if p.max() > p.min() else p.min() + 1
    if names is not None:
        cmap = colors.ListedColormap([plt.get_cmap("tab10")(k % 10) for k in range(len(p))])
        norm = colors.BoundaryNorm(np.arange(len(p) + 1) - 0.5, len(p))
    else:
        norm = colors.LogNorm(p.min(), p.max()) if log else colors.Normalize(p.min(), top)
        cmap = plt.get_cmap("viridis")
    k = len(curves)
    extra = 0.0 if names is None else 0.6 + 0.085 * max(map(len, names))  # the colour bar's names and label
    fig, axes = plt.subplots(1, k, figsize=(5.6 * k + 0.8 + extra, 4.2), squeeze=False, sharey=True)
    for ax, (label, v) in zip(axes[0], curves.items()):
        if outage is not None:
            _shade(ax, [outage])
        for i in range(len(p)):
            ax.plot(t, v[i], color=cmap(norm(p[i])), lw=1)
        ax.axhline(bounds[0], color="k", ls="--", lw=0.8,
                   label=f"{100 * (1 - alpha):.0f}% bounds" + (f" (N={n_runs})" if n_runs else ""))
        ax.axhline(bounds[1], color="k", ls="--", lw=0.8)
        ax.set_yscale("log")
        ax.set_title(label)
        ax.set_xlabel("time from outage start [s]" if outage is not None else "time [s]")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8, loc="upper left")
    axes[0][0].set_ylabel("average NEES (6 dof)")
    sm = matplotlib.cm.ScalarMappable(norm=norm, cmap=cmap)
    cb = fig.colorbar(sm, ax=axes[0].tolist(), shrink=0.95, pad=0.02, fraction=_colorbar_fraction(fig))
    if names is not None:
        cb.set_ticks(p, labels=names)
        cb.ax.yaxis.set_minor_locator(matplotlib.ticker.NullLocator())
    cb.set_label(ylabel_param)
    if title:
        fig.suptitle(title)
    return _save(fig, path)


def _colorbar_fraction(fig) -> float:
    """Width share of a row of panels given to their colour bar: about 1.3 in (the bar, its ticks and label),
    which matplotlib's default of 15% exceeds on a row of several panels, leaving a blank margin."""
    return min(0.15, 1.3 / fig.get_figwidth())


def relative_error_figure(t: np.ndarray, position: np.ndarray, orientation: np.ndarray,
                          orientation_axes: np.ndarray | None, label: str, outage: tuple[float, float] | None = None,
                          path=None, title: str | None = None):
    """Relative errors over time (%) of one comparison `label` ("A / B", the paper's Fig. 13): ratios of mean
    |error| over runs, position (E,) (averaged over N, E, D), orientation (E,) (over the body axes) and
    optionally orientation per body axis (E, 3)."""
    fig, (ax_p, ax_o) = plt.subplots(1, 2, figsize=(12, 4.6), sharex=True)
    for ax in (ax_p, ax_o):
        if outage is not None:
            _shade(ax, [outage])
        ax.axhline(100, color="k", lw=0.8)
    ax_p.plot(t, position * 100, color="C0", label="mean over axes")
    ax_o.plot(t, orientation * 100, color="C0", lw=2, label="mean over axes")
    if orientation_axes is not None:
        for j, name in enumerate(("body x", "body y", "body z")):
            ax_o.plot(t, orientation_axes[:, j] * 100, lw=1, color=f"C{j + 1}", label=name)
    ax_p.set_ylabel("position error ratio [%]")
    ax_o.set_ylabel("orientation error ratio [%]")
    ax_p.set_title(f"{POSITION_MEAN}, {label}", fontsize=9)
    ax_o.set_title(f"{ORIENTATION_MEAN}, {label}", fontsize=9)
    for ax in (ax_p, ax_o):
        ax.set_xlabel("time from outage start [s]" if outage is not None else "time [s]")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, path)


# ------------------------------------------------------------------------------------------------ variances
def wv_instances_figure(tau: np.ndarray, truth: np.ndarray, params: np.ndarray, param_label: str,
                        fitted: Mapping[str, np.ndarray] | None = None, highlight: Sequence[int] | None = None,
                        unit: str = "rad/s", path=None, title: str | None = None):
    """Theoretical WVs of the instances' true models (grey, a few highlighted in colour; the paper's Figs. 4
    and 9) and, when `fitted` is given ({method: (n, J)}), the fitted models' WVs of the highlighted instances.

    tau (J,) s; truth (n, J) unit^2; params (n,) the instance parameter (numbers, or names as strings).
    """
    n = len(params)
    if highlight is None:
        highlight = sorted({int(round(x)) for x in np.linspace(0, n - 1, min(4, n))})
    k = 2 if fitted else 1
    fig, axes = plt.subplots(1, k, figsize=(6.2 * k, 4.6), squeeze=False)
    ax = axes[0][0]
    for i in range(n):
        if i not in highlight:
            ax.loglog(tau, truth[i], color="0.7", lw=1)
    for c, i in zip(HIGHLIGHT, highlight):
        ax.loglog(tau, truth[i], color=c, lw=2, label=f"{param_label} = {_param_text(params[i])}")
    ax.set_title("true models")
    if fitted:
        ax2 = axes[0][1]
        styles = ["--", ":", "-."]
        for c, i in zip(HIGHLIGHT, highlight):
            ax2.loglog(tau, truth[i], color=c, lw=2)
            for s, v in zip(styles, fitted.values()):
                ax2.loglog(tau, v[i], color=c, lw=1.3, ls=s)
        for s, m in zip(styles, fitted):
            ax2.plot([], [], color="k", ls=s, label=m)
        ax2.plot([], [], color="k", lw=2, label="true")
        ax2.set_title("fitted models of the highlighted instances")
    for a in axes[0]:
        _wv_axes(a, unit, 8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, path)


def wv_channels_figure(tau: np.ndarray, empirical: np.ndarray, ci: tuple[np.ndarray, np.ndarray],
                       models: Mapping[str, np.ndarray], channels: Sequence[str], units: Sequence[str], path=None,
                       title: str | None = None):
    """Empirical WV of a calibration recording per channel (red, with its interval) against model WVs
    ({label: (C, J)}), one panel per channel (the paper's Fig. 12)."""
    C = len(channels)
    cols = 3 if C % 3 == 0 else C
    rows = math.ceil(C / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.6 * cols, 3.8 * rows), squeeze=False)
    for i, ax in enumerate(axes.flat):
        if i >= C:
            ax.axis("off")
            continue
        ax.fill_between(tau, ci[0][i], ci[1][i], color="tab:red", alpha=0.2, lw=0)
        ax.loglog(tau, empirical[i], "o-", color="tab:red", ms=3, lw=1, label="empirical WV")
        for k, (label, v) in enumerate(models.items()):
            ax.loglog(tau, v[i], lw=1.6, color=["saddlebrown", "tab:green", "black", "tab:blue"][k % 4], label=label)
        ax.set_title(channels[i])
        _wv_axes(ax, units[i], 7)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, path)


# ------------------------------------------------------------------------------------------------ engineers' views
ENVELOPE_AXES = ("north [m]", "east [m]", "down [m]", "about body x [deg]", "about body y [deg]",
                 "about body z [deg]")


def sigma_envelope_figure(t: np.ndarray, curves: Mapping[str, tuple[np.ndarray, np.ndarray]],
                          outages: Sequence[tuple[float, float]] = (), path=None, title: str | None = None):
    """The filter's predicted 1-sigma / 3-sigma envelope against the actual RMS error, per axis: position north,
    east, down (m) and orientation about the body x, y, z axes (deg: the components of Log(R_hat^T R), the axes
    of the filter's covariance). One row per label of `curves` {label: (rms (E, 6), sd (E, 6))}: rms the actual
    RMS over runs of [position (m), orientation (rad)] per epoch, sd the square root of the filter's variances
    averaged over runs (same units); t (E,) s. A consistent filter's RMS follows its 1-sigma line; an RMS above
    it means the filter is over-confident."""
    k = len(curves)
    fig, axes = plt.subplots(k, 6, figsize=(20, 2.9 * k + 0.9), squeeze=False, sharex=True)
    scale = np.array([1.0] * 3 + [DEG] * 3)
    for r, (label, (rms, sd)) in enumerate(curves.items()):
        rms, sd = np.asarray(rms) * scale, np.asarray(sd) * scale
        for j, ax in enumerate(axes[r]):
            _shade(ax, outages, label=(r == 0 and j == 0))
            ax.fill_between(t, 0, 3 * sd[:, j], color=BAND_COLOR, alpha=0.12, lw=0, label="predicted 3-sigma")
            ax.fill_between(t, 0, sd[:, j], color=BAND_COLOR, alpha=0.3, lw=0, label="predicted 1-sigma")
            ax.plot(t, sd[:, j], color=BAND_COLOR, lw=0.8)
            ax.plot(t, rms[:, j], color="k", lw=1.3, label="actual RMS over runs")
            top = np.nanmax(np.concatenate([3 * sd[:, j], rms[:, j]])) if np.isfinite(rms[:, j]).any() else 1.0
            ax.set_ylim(0, 1.05 * top if top > 0 else 1.0)
            ax.grid(True, alpha=0.3)
            ax.tick_params(labelsize=8)
            if r == 0:
                ax.set_title(("position " if j < 3 else "orientation ") + ENVELOPE_AXES[j], fontsize=10)
            if r == k - 1:
                ax.set_xlabel("time [s]")
        axes[r][0].set_ylabel(label, fontsize=10)
    axes[0][0].legend(fontsize=7, loc="upper left")
    h = 2.9 * k + 0.9
    fig.suptitle((title + ": " if title else "") + "predicted sigma envelope vs actual RMS error "
                 "(RMS inside the 1-sigma band: consistent; above: over-confident)", fontsize=11, y=1 - 0.1 / h)
    fig.tight_layout()
    return _save(fig, path)


ERROR_PANELS = (("pos_horizontal", "horizontal position error [m]", 1.0),
                ("pos_vertical", "vertical position error |down| [m]", 1.0),
                ("att_3d", "attitude error angle |Log(R_hat^T R)| [deg]", DEG))


def errors_vs_time_figure(t: np.ndarray, rows: Mapping[str, Mapping[str, Mapping[str, tuple]]],
                          outages: Sequence[tuple[float, float]] = (), path=None, title: str | None = None):
    """Error versus time, one row per instance: horizontal and vertical position error (m) and the attitude
    error angle (deg), RMS over runs (solid) and 95th percentile of |error| over runs (dashed), one colour per
    filter. rows: {instance label: {filter: {quantity: (rms (E,), p95 (E,))}}} in SI units (m, rad) for the
    quantities of `ERROR_PANELS`; t (E,) s."""
    k = len(rows)
    fig, axes = plt.subplots(k, 3, figsize=(15, 2.7 * k + 1.0), squeeze=False, sharex=True)
    filters = list(dict.fromkeys(f for per in rows.values() for f in per))
    for r, (label, per) in enumerate(rows.items()):
        for j, (q, name, scale) in enumerate(ERROR_PANELS):
            ax = axes[r][j]
            _shade(ax, outages, label=False)
            for f, curves in per.items():
                rms, p95 = curves[q]
                c = f"C{filters.index(f)}"
                ax.plot(t, np.asarray(rms) * scale, color=c, lw=1.4)
                ax.plot(t, np.asarray(p95) * scale, color=c, lw=1.0, ls="--")
            ax.set_ylim(bottom=0)
            ax.grid(True, alpha=0.3)
            ax.tick_params(labelsize=8)
            if r == 0:
                ax.set_title(name, fontsize=10)
            if r == k - 1:
                ax.set_xlabel("time [s]")
        axes[r][0].set_ylabel(label, fontsize=10)
    handles = [matplotlib.lines.Line2D([], [], color=f"C{i}", lw=1.4, label=f) for i, f in enumerate(filters)]
    handles += [matplotlib.lines.Line2D([], [], color="k", lw=1.4, label="RMS over runs"),
                matplotlib.lines.Line2D([], [], color="k", lw=1.0, ls="--", label="95th percentile over runs")]
    if outages:
        handles.append(matplotlib.patches.Patch(color=OUTAGE_COLOR, label="GNSS outage"))
    fig.legend(handles=handles, loc="lower center", ncol=min(len(handles), 6), fontsize=9, frameon=False)
    h = 2.7 * k + 1.0
    if title:
        fig.suptitle(title, fontsize=11, y=1 - 0.1 / h)
    fig.tight_layout(rect=(0, 0.35 / h, 1, 1))
    return _save(fig, path)


def plan_view_figure(t: np.ndarray, position: np.ndarray, outages: Sequence[tuple[float, float]] = (), path=None,
                     title: str | None = None):
    """Plan view of a reference trajectory: east (x) against north (y), m, equal scales, with the parts flown in
    GNSS outages [start, end) s marked. t (T,) s; position (T, 3) m NED (a `Trajectory`'s t and p)."""
    t, p = np.asarray(t, dtype=float), np.asarray(position, dtype=float)
    fig, ax = plt.subplots(figsize=(7.5, 6.5))
    ax.plot(p[:, 1], p[:, 0], color="0.35", lw=1.2, label="reference trajectory")
    centre = p.mean(0)
    for i, (a, b) in enumerate(outages):
        m = (t >= a) & (t < b)
        ax.plot(p[m, 1], p[m, 0], color="tab:red", lw=3.5, alpha=0.8,
                label="GNSS outage" + ("s" if len(outages) > 1 else "") if i == 0 else None)
        if m.any():  # labelled at the middle of the segment, towards the inside of the track, off the markers
            k = np.flatnonzero(m)[m.sum() // 2]
            u = np.array([centre[1] - p[k, 1], centre[0] - p[k, 0]])
            u = u / np.linalg.norm(u) if np.linalg.norm(u) > 0 else np.array([1.0, 0.0])
            ax.annotate(f"outage {a:g}-{b:g} s", (p[k, 1], p[k, 0]), xytext=tuple(28 * u), textcoords="offset points",
                        ha="center", va="center", fontsize=9, color="tab:red",
                        bbox=dict(boxstyle="round", fc="white", ec="none", alpha=0.8))
    ax.plot(p[0, 1], p[0, 0], "o", color="tab:green", ms=10, zorder=3, label=f"start (t = {t[0]:g} s)")
    ax.plot(p[-1, 1], p[-1, 0], "x", color="k", ms=9, mew=2, zorder=4, label=f"end (t = {t[-1]:g} s)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.margins(0.08)
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=9, loc="best")
    ax.set_title(title or "reference trajectory (plan view)")
    fig.tight_layout()
    return _save(fig, path)


def write_figures(results, folder, trajectory=None, outages: Sequence[tuple[float, float]] = (),
                  title: str | None = None) -> list[pathlib.Path]:
    """Write the navigation-error figures of Monte-Carlo results into `folder` and return their paths:
    sigma_envelope.png (`sigma_envelope_figure`, one row per result), errors_vs_time.png
    (`errors_vs_time_figure`, the results as colours) and, given the reference `trajectory`, plan_view.png.

    results: a `MonteCarloResult` or {label: MonteCarloResult} sharing their output epochs; outages:
    [(start, end)] s."""
    from .navigation_errors import study_arrays

    results = results if isinstance(results, Mapping) else {"filter": results}
    folder = pathlib.Path(folder)
    env, per = {}, {}
    for label, res in results.items():
        a = study_arrays(res, {})
        names = [str(q) for q in a["err_quantities"]]
        k = [names.index(q) for q in ("pos_north", "pos_east", "pos_down", "att_x", "att_y", "att_z")]
        env[label] = (a["err_epoch_rms"][k].T, np.sqrt(np.clip(a["predicted_var"], 0, None)))
        per[label] = {q: (a["err_epoch_rms"][names.index(q)], a["err_epoch_p95"][names.index(q)])
                      for q, _, _ in ERROR_PANELS}
    t = next(iter(results.values())).times.numpy()
    paths = [folder / "sigma_envelope.png", folder / "errors_vs_time.png"]
    sigma_envelope_figure(t, env, outages, path=paths[0], title=title)
    errors_vs_time_figure(t, {title or "": per}, outages, path=paths[1],
                          title=(title + ": " if title else "") + "navigation error versus time")
    if trajectory is not None:
        paths.append(folder / "plan_view.png")
        plan_view_figure(trajectory.t.numpy(), trajectory.p.numpy(), outages, path=paths[-1], title=title)
    return paths
