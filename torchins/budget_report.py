"""Figures and tables of an error budget (`torchins.budget`): stacked areas around the outage, shares per window.

`write_budget(budget, folder)` writes, atomically each:

- `budget_position.png`, `budget_velocity.png`, `budget_attitude.png`: per quantity (horizontal / vertical, roll
  and pitch / yaw), the total standard deviation of the actual error over time, split into bands whose heights
  are proportional to each source's share of the variance (so the bands stack to the total std; variances add,
  standard deviations do not). Sources below `min_share` in every window of the figure are grouped as "other".
- `budget.md`: per quantity, a table of each source's share (%) of the mean variance in each window, and the
  total RMS error there;
- `budget.npz`: times (E,) s, sources (n,), variances (n, E, 9) of [p_hat - p, v_hat - v, Log(R_hat^T R)]
  (m^2, m^2/s^2, rad^2) and the filter's own variances (E, 9).
"""
from __future__ import annotations

import math
import pathlib

import numpy as np

from .budget import QUANTITIES, Budget, Shares, outage_windows
from .files import write_figure, write_npz, write_text

__all__ = ["budget_figure", "budget_table", "write_budget"]

DEG = 180.0 / math.pi
GROUPS = {"position": ("position horizontal", "position vertical", "m", 1.0),
          "velocity": ("velocity horizontal", "velocity vertical", "m/s", 1.0),
          "attitude": ("attitude roll/pitch", "attitude yaw", "deg", DEG)}


def _span(budget: Budget) -> tuple:
    """Times shown: the first outage and as long again on either side, within the flight."""
    t = budget.times.numpy()
    if not budget.outages:
        return float(t[0]), float(t[-1])
    a, b = budget.outages[0]
    return max(float(t[0]), a - (b - a)), min(float(t[-1]), b + (b - a))


def _shown(shares: Shares, quantities, min_share: float) -> list[int]:
    """Sources reaching `min_share` in some window of one of `quantities`, largest first."""
    q = [shares.quantities.index(name) for name in quantities]
    peak = shares.share[:, :, q].max(axis=(1, 2))
    return [int(i) for i in np.argsort(-peak, kind="stable") if peak[i] >= min_share]


def budget_figure(budget: Budget, group: str, shares: Shares, path=None, min_share: float = 0.02):
    """The stacked-area figure of one group ("position", "velocity" or "attitude"); written to `path` if given."""
    import matplotlib

    matplotlib.use("Agg")  # files only, no display
    import matplotlib.pyplot as plt

    names = GROUPS[group]
    t = budget.times.numpy()
    qv = budget.quantity_variances().numpy()  # (n_src, E, n_q)
    shown = _shown(shares, names[:2], min_share)
    colours = plt.get_cmap("tab10" if len(shown) <= 10 else "tab20")
    lo, hi = _span(budget)
    sel = (t >= lo) & (t <= hi)
    rest = np.setdiff1d(np.arange(len(budget.sources)), shown)
    labels = [budget.sources[i] for i in shown] + ["other"]
    cols = [colours(i) for i in range(len(shown))] + ["0.6"]
    fig, axes = plt.subplots(2, 2, figsize=(12, 6.5), sharex=True, height_ratios=(2, 1))
    for col, qname in enumerate(names[:2]):
        ix = list(QUANTITIES[qname])
        v = qv[:, sel, list(QUANTITIES).index(qname)]
        v = np.concatenate([v[shown], v[rest].sum(0, keepdims=True)])
        tot = v.sum(0)
        frac = v / np.where(tot > 0, tot, 1.0)
        top, bottom = axes[0, col], axes[1, col]
        top.stackplot(t[sel], *(frac * names[3] * np.sqrt(tot)), labels=labels, colors=cols, linewidth=0)
        fvar = budget.filter_covariance.numpy()[sel][:, ix, ix].sum(-1)
        top.plot(t[sel], names[3] * np.sqrt(fvar), "k--", lw=1, label="filter's own std")
        bottom.stackplot(t[sel], *(100 * frac), colors=cols, linewidth=0)
        top.set_title(f"{qname}")
        top.set_ylabel(f"actual error std [{names[2]}]")
        bottom.set_ylabel("share of variance [%]")
        bottom.set_ylim(0, 100)
        bottom.set_xlabel("time [s]")
        for ax in (top, bottom):
            for a, b in budget.outages:
                ax.axvspan(a, b, color="0.9", zorder=0)
            ax.set_xlim(lo, hi)
            ax.grid(True, alpha=0.3)
    fig.suptitle(f"Error budget: {group} (bands: each source's share of the variance; grey: GNSS outage)")
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.tight_layout(rect=(0, 0, 0.82, 1))
    fig.legend(handles[::-1], labels[::-1], loc="center left", bbox_to_anchor=(0.82, 0.5), fontsize=8,
               frameon=False)
    if path is not None:
        write_figure(path, fig, dpi=100)
        plt.close(fig)
    return fig


def budget_table(shares: Shares) -> str:
    """Markdown: per quantity, each source's share (%) of the mean variance in each window, largest first."""
    out = []
    for q, qname in enumerate(shares.quantities):
        unit = {"position": "m", "velocity": "m/s", "attitude": "deg"}[qname.split()[0]]
        f = DEG if unit == "deg" else 1.0
        out += [f"### {qname}", "", "| source | " + " | ".join(f"{w} (%)" for w in shares.windows) + " |",
                "|---|" + "---:|" * len(shares.windows)]
        order = np.argsort(-shares.share[:, :, q].max(1), kind="stable")
        for i in order:
            out.append(f"| {shares.sources[i]} | " + " | ".join(f"{100 * s:.1f}" for s in shares.share[i, :, q]) + " |")
        out += [f"| **total RMS [{unit}]** | " + " | ".join(f"{f * r:.4g}" for r in shares.rms[:, q]) + " |", ""]
    return "\n".join(out)


def write_budget(budget: Budget, folder, windows=None, min_share: float = 0.02) -> list[pathlib.Path]:
    """Write the figures, `budget.md` and `budget.npz` of `budget` into `folder` (module docstring); windows:
    {name: (t_start, t_end)} s, default before / in / after the first outage. Returns the paths written."""
    folder = pathlib.Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    windows = outage_windows(budget) if windows is None else dict(windows)
    shares = budget.shares(windows)
    paths = []
    for group in GROUPS:
        budget_figure(budget, group, shares, folder / f"budget_{group}.png", min_share)
        paths.append(folder / f"budget_{group}.png")
    spans = ", ".join(f"{w} [{a:g}, {b:g}) s" for w, (a, b) in windows.items())
    text = ("# Error budget\n\nShare of each source in the mean variance of the actual error, per window "
            f"({spans}).\n\n" + budget_table(shares))
    paths.append(write_text(folder / "budget.md", text))
    paths.append(write_npz(folder / "budget.npz", dict(
        times=budget.times.numpy(), sources=np.array(budget.sources), variances=budget.variances.numpy(),
        filter_variances=budget.filter_covariance.diagonal(dim1=-2, dim2=-1).numpy())))
    return paths
