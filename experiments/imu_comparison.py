"""Which IMU for my mission: the same flight, GNSS outage and filter design with each built-in sensor model.

Runs the study `configs/imu_comparison.yaml` once (a fixed-wing survey flight with a 60 s GNSS outage; one
instance per built-in sensor of `torchins.sensors`, the IMU errors drawn from its model and the filter given that
same model; the iMAR has gyroscopes only: it flies with the LN200 accelerometers; one seed, hence the same
underlying normals for every sensor), then the error budget of each instance (`torchins.budget.error_budget`,
linear covariance analysis along the same flight, no replicates). It reports side by side, in the window before,
in and after the outage: the Monte-Carlo RMS of the horizontal and vertical position errors and of the
roll/pitch and yaw errors (the outage's with 95% Monte-Carlo intervals), the budget's predicted RMS of the same
errors (a cross-check: for a filter given the true model the two agree up to the linearisation and the
Monte-Carlo error), the average NEES against its bounds and the coverage of the 70% ellipsoid, and each sensor's
largest error sources.

Run from the project root:  python experiments/imu_comparison.py [--runs N] [--duration S]
(the study folder is experiments/imu_comparison/study/, resumed when rerun with the same sizes)
Output: experiments/imu_comparison/results.md, imu_comparison.png
"""
from __future__ import annotations

import argparse
import pathlib
import sys
import time

import numpy as np
import torch

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from torchins.budget import error_budget
from torchins.budget_command import scenario_inputs
from torchins.navigation_errors import rms_interval
from torchins.results import MonteCarloResult
from torchins.scenario import load_scenario
from torchins.study import load_study, run_study

CONFIG = ROOT / "configs" / "imu_comparison.yaml"
OUT = ROOT / "experiments" / "imu_comparison"
FILTER = "true model"
DEG = 180.0 / np.pi


def overrides(runs: int, duration: float) -> list[str]:
    """The study file's settings for a run of the comparison: the flight length (a 60 s outage from its middle,
    as in the file for 600 s), the runs, full results kept (the per-axis errors of every run)."""
    mid = duration / 2
    return [f"n_runs={runs}", f"trajectory.duration={duration:g}", f"gnss.outages=[[{mid:g}, {mid + 60:g}]]",
            "outputs.runs=true"]


def windows(duration: float, converge: float = 60.0) -> dict:
    """{name: (t0, t1)} s: after convergence up to the outage, the 60 s outage, the 60 s after it."""
    mid = duration / 2
    return {"before": (converge, mid), "outage": (mid, mid + 60), "after": (mid + 60, mid + 120)}


def monte_carlo_stats(res: MonteCarloResult, arrays: dict, wins: dict) -> dict:
    """Per window: RMS over runs and epochs of the horizontal / vertical position (m) and roll-pitch / yaw
    (rad) errors, the fraction of epochs whose average NEES lies in its bounds, the mean coverage; per epoch
    (E,): the RMS curves for the figure."""
    t = res.times.numpy()
    p = res.position_error.detach().numpy()  # (N, E, 3) m, NED
    a = res.orientation_error.detach().numpy()  # (N, E, 3) rad, body
    # per run, each squared error (N, E); the runs are independent, the epochs of a run are not
    per_run = {"horizontal": (p[..., :2] ** 2).sum(-1), "vertical": p[..., 2] ** 2,
               "roll/pitch": (a[..., :2] ** 2).sum(-1), "yaw": a[..., 2] ** 2}
    curves = {k: np.sqrt(v.mean(0)) for k, v in per_run.items()}
    nees, (lo, hi) = arrays["nees_mean"], arrays["nees_bounds"]
    pv, tc = arrays["predicted_var"], arrays["times"]
    out = {"curves": curves, "t": t}
    for w, (t0, t1) in wins.items():
        sel = (t >= t0) & (t < t1)
        out[w] = {k: float(np.sqrt((v[sel] ** 2).mean())) for k, v in curves.items()}
        # RMS = sqrt(mean over runs of the per-run window mean square), its 95% interval by the delta method
        out[w]["interval"] = {k: tuple(float(x) for x in rms_interval(v[:, sel].mean(1))[1:])
                              for k, v in per_run.items()}
        out[w]["nees_in"] = float(((nees[sel] >= lo) & (nees[sel] <= hi)).mean())
        out[w]["nees"] = float(nees[sel].mean())
        out[w]["coverage"] = float(arrays["coverage"][sel].mean())
        # the filter's own predicted RMS: its horizontal position variance averaged over the runs, then the window
        sel_c = (tc >= t0) & (tc < t1)
        out[w]["filter_horizontal"] = float(np.sqrt((pv[sel_c, 0] + pv[sel_c, 1]).mean()))
    out["bounds"] = (float(lo), float(hi))
    out["band"] = tuple(float(x) for x in arrays["coverage_band"])
    return out


def grouped_shares(budget, wins: dict, quantity: str) -> dict:
    """{window: {source group: share}} of the mean variance of `quantity`, the sources grouped by sensor and
    process kind over the axes ("gyro AR1" holds every gyro axis's AR1 terms)."""
    sh = budget.shares(wins)
    q = sh.quantities.index(quantity)
    out = {}
    for w, name in enumerate(sh.windows):
        g: dict = {}
        for s, src in enumerate(sh.sources):
            parts = src.split(".")
            key = f"{parts[0]} {parts[2].split('[')[0]}" if parts[0] in ("gyro", "accel") else src
            g[key] = g.get(key, 0.0) + float(sh.share[s, w, q])
        out[name] = dict(sorted(g.items(), key=lambda kv: -kv[1]))
    return out


def budget_rms(budget, wins: dict) -> dict:
    """{window: {quantity: predicted RMS}} (m, rad) of the budget's total covariance."""
    sh = budget.shares(wins)
    names = {"position horizontal": "horizontal", "position vertical": "vertical", "attitude roll/pitch": "roll/pitch",
             "attitude yaw": "yaw"}
    return {w: {names[q]: float(sh.rms[i, j]) for j, q in enumerate(sh.quantities) if q in names}
            for i, w in enumerate(sh.windows)}


def budget_curves(budget) -> dict:
    """Predicted RMS curves (E,) of the budget's total covariance (m, rad)."""
    v = budget.total.diagonal(dim1=-2, dim2=-1).numpy()  # (E, 9)
    return {"horizontal": np.sqrt(v[:, 0] + v[:, 1]), "vertical": np.sqrt(v[:, 2]),
            "roll/pitch": np.sqrt(v[:, 6] + v[:, 7]), "yaw": np.sqrt(v[:, 8])}


def figure(rows: dict, wins: dict, path: pathlib.Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(12, 8.5))
    t0, t1 = wins["outage"]
    panels = (("horizontal", "horizontal position error RMS [m]", 1.0), ("vertical", "vertical position error RMS [m]",
              1.0), ("roll/pitch", "roll/pitch error RMS [deg]", DEG))
    colours = dict(zip(rows, plt.rcParams["axes.prop_cycle"].by_key()["color"]))
    for ax, (key, label, f) in zip(axes.flat, panels):
        for name, r in rows.items():
            ax.semilogy(r["mc"]["t"], f * r["mc"]["curves"][key], color=colours[name], label=f"{name} (Monte Carlo)")
            ax.semilogy(r["bt"], f * r["bcurves"][key], color=colours[name], ls="--", lw=1)
        ax.axvspan(t0, t1, color="0.9", zorder=0)
        ax.set_xlabel("time [s]")
        ax.set_ylabel(label)
        ax.grid(True, which="both", alpha=0.3)
    axes[0, 0].legend(fontsize=8, title="solid: Monte Carlo; dashed: error budget", title_fontsize=8,
                      loc="upper left")
    ax = axes[1, 1]
    groups = sorted({g for r in rows.values() for g, s in r["shares"]["outage"].items() if s >= 0.02})
    bottom = np.zeros(len(rows))
    cmap = plt.get_cmap("tab20")
    for k, g in enumerate(groups):
        vals = np.array([100 * r["shares"]["outage"].get(g, 0.0) for r in rows.values()])
        ax.bar(range(len(rows)), vals, bottom=bottom, color=cmap(k % 20), label=g)
        bottom += vals
    ax.bar(range(len(rows)), 100 - bottom, bottom=bottom, color="0.8", label="others (< 2% each)")
    ax.set_xticks(range(len(rows)), list(rows), rotation=15, fontsize=8)
    ax.set_ylabel("share of horizontal position variance in the outage [%]")
    ax.set_ylim(0, 135)
    ax.set_yticks(range(0, 101, 20))
    ax.legend(fontsize=7, ncol=3, loc="upper center")
    fig.suptitle("Same flight, same 60 s GNSS outage (shaded), each built-in IMU model as truth and filter")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=150, help="Monte-Carlo runs per sensor")
    ap.add_argument("--duration", type=float, default=600.0, help="flight length in s (outage in the middle)")
    args = ap.parse_args()
    torch.set_default_dtype(torch.float64)
    OUT.mkdir(parents=True, exist_ok=True)
    wins = windows(args.duration)
    ov = overrides(args.runs, args.duration)
    sc = load_scenario(CONFIG, overrides=ov)
    folder = OUT / "study"
    t = time.perf_counter()
    summary = run_study(sc, folder, progress=False, overwrite=True) if not _finished(folder, sc) else None
    if summary is not None and summary.failed:
        raise SystemExit(f"{CONFIG.name}: {summary.failed}")
    t_mc = time.perf_counter() - t
    data = load_study(folder)
    rows, times = {}, {}
    for i in data.instances:
        name = data.param(i)
        cell = data.cell(i, FILTER, None)
        res = MonteCarloResult.load(folder / "cells" / f"{cell}.result.npz")
        mc = monte_carlo_stats(res, data.arrays(cell), wins)
        kw, _ = scenario_inputs(CONFIG, ov, FILTER, instance=i)
        t = time.perf_counter()
        budget = error_budget(**kw)
        t_b = time.perf_counter() - t
        rows[name] = dict(mc=mc, budget=budget_rms(budget, wins), shares=grouped_shares(budget, wins,
                          "position horizontal"), bt=budget.times.numpy(), bcurves=budget_curves(budget))
        times[name] = (data.cells[cell]["wall_s"]["total"], t_b)
        lo, hi = mc["outage"]["interval"]["horizontal"]
        print(f"{name}: Monte Carlo {times[name][0]:.0f} s, budget {t_b:.1f} s; outage horizontal RMS "
              f"{mc['outage']['horizontal']:.3g} m ({lo:.3g} to {hi:.3g}; budget "
              f"{rows[name]['budget']['outage']['horizontal']:.3g} m)", flush=True)
    print(f"study: {t_mc:.0f} s")
    figure(rows, wins, OUT / "imu_comparison.png")
    (OUT / "results.md").write_text(report(rows, wins, args, times))
    print(f"wrote {OUT / 'results.md'}")


def _finished(folder: pathlib.Path, sc) -> bool:
    """Whether `folder` holds this study (same digest) with every instance's cell finished (a rerun only
    re-reports)."""
    try:
        data = load_study(folder)
    except Exception:  # noqa: BLE001 - absent or another study: run it
        return False
    return data.study.get("digest") == sc.digest and all(data.cell(i, FILTER, None) is not None
                                                         for i in sc.selected)


def _estimate_text(m: dict, k: str, f: float = 1.0) -> str:
    """"RMS (low to high)" of quantity `k` in a window's Monte-Carlo statistics `m`, scaled by `f`."""
    lo, hi = m["interval"][k]
    return f"{f * m[k]:.3g} ({f * lo:.3g} to {f * hi:.3g})"


def report(rows: dict, wins: dict, args, times: dict) -> str:
    first = next(iter(rows.values()))["mc"]
    lo, hi = first["bounds"]
    clo, chi = first["band"]
    t0, t1 = wins["outage"]
    lines = ["# Which IMU for my mission", "",
             f"Produced by `experiments/imu_comparison.py` from `configs/imu_comparison.yaml`: a {args.duration:g} s "
             f"fixed-wing survey flight at 100 Hz, GNSS position fixes at 1 Hz (sigma 1 m horizontal, 2 m vertical) "
             f"with one outage [{t0:g}, {t1:g}) s; the IMU errors drawn from each built-in sensor model "
             f"(`torchins.sensors`, at 100 Hz; one instance of the study per sensor) and the filter given that same "
             f"model; {args.runs} Monte-Carlo runs per sensor, the same seed (the same underlying normals) for "
             "all; realistic initial conditions "
             "(stationary sensor states, initial errors 1 m, 0.1 m/s, 0.01 rad). The error budget is the linear "
             "covariance analysis of the same filter along the same flight (no replicates).", "",
             f"## Headline: the {t1 - t0:g} s outage", "",
             "RMS over the runs and the outage's epochs (horizontal: of the N-E error norm; roll/pitch: of the "
             "roll-pitch error norm), with its 95% Monte-Carlo interval in brackets: each run gives its mean "
             "squared error over the window, the runs are independent, and the interval is the delta method on "
             "the mean of those over the runs (se of log RMS = sd / (2 sqrt(N) mean), interval RMS exp(-+1.96 se); "
             "`torchins.navigation_errors.rms_interval`); "
             "budget: the error budget's predicted RMS of the same error; NEES: average "
             f"over the runs and the outage (bounds {lo:.3g}..{hi:.3g} per epoch) and the fraction of epochs inside "
             f"its bounds; coverage of the 70% ellipsoid (Monte-Carlo band {100 * clo:.0f}..{100 * chi:.0f}%).", "",
             "| IMU | horizontal [m] | budget [m] | vertical [m] | budget [m] | roll/pitch [deg] | yaw [deg] | "
             "NEES (in bounds) | coverage | largest horizontal sources (share) |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---|"]
    for name, r in rows.items():
        m, b = r["mc"]["outage"], r["budget"]["outage"]
        top = ", ".join(f"{g} {100 * s:.0f}%" for g, s in list(r["shares"]["outage"].items())[:3])
        lines.append(f"| {name} | {_estimate_text(m, 'horizontal')} | {b['horizontal']:.3g} | "
                     f"{_estimate_text(m, 'vertical')} | {b['vertical']:.3g} | {_estimate_text(m, 'roll/pitch', DEG)} | "
                     f"{_estimate_text(m, 'yaw', DEG)} | "
                     f"{m['nees']:.2f} ({100 * m['nees_in']:.0f}%) | {100 * m['coverage']:.0f}% | {top} |")
    kvh = rows.get("KVH1750")
    if kvh is not None:
        m, b = kvh["mc"]["outage"], kvh["budget"]["outage"]
        lo_h, hi_h = m["interval"]["horizontal"]
        lines += ["", "**The KVH1750's outage RMS against its budget.** An earlier version of these results, drawn "
                  "with torchins' previous random generator, had the KVH1750's Monte-Carlo horizontal RMS in the "
                  "outage at 7.28 m against the budget's 8.05 m (10% below, the other sensors within 1-7%). That gap "
                  "was outside the Monte-Carlo error of 150 runs, but it was that draw's, not a model mismatch: "
                  f"here {m['horizontal']:.3g} m ({lo_h:.3g} to {hi_h:.3g}) against {b['horizontal']:.3g} m; at "
                  f"150 runs the standard error of log RMS is about {np.log(hi_h / lo_h) / (2 * 1.96):.3f} (from "
                  "that interval), so 7.28 m lay 2.6 standard errors below the budget, a draw of about 1 in 100 "
                  "(two-sided). Independent checks agree: the filter's own "
                  "horizontal variance averaged over the runs gives "
                  f"{m['filter_horizontal']:.3g} m in the outage (the budget's total covariance is the same "
                  "filter's covariance along the same flight, the true model being the filter's), and the "
                  "KVH1750 instance alone with 1000 runs (`torchins run configs/imu_comparison.yaml --runs 1000 "
                  "--set instances.select=[0]`, and again with seed 7) gives 7.99 m (7.75 to 8.24) and 7.99 m "
                  "(7.74 to 8.25). The budget and the simulation start alike (the same initial sigmas, "
                  "stationary sensor states in both, `scenario_inputs` reading the same file)."]
    lines += ["", "![errors and budget](imu_comparison.png)", "",
              "*RMS errors over time (solid: Monte Carlo; dashed: the error budget's prediction), and each sensor's "
              "sources of horizontal position variance in the outage, grouped by sensor and process kind over the "
              "axes.*", "", "## Every window", "",
              "| IMU | window | horizontal [m] (budget) | vertical [m] (budget) | roll/pitch [deg] (budget) | "
              "yaw [deg] (budget) | NEES (in bounds) | coverage |", "|---|---|---:|---:|---:|---:|---:|---:|"]
    for name, r in rows.items():
        for w, (a, z) in wins.items():
            m, b = r["mc"][w], r["budget"][w]
            lines.append(f"| {name} | {w} [{a:g}, {z:g}) s | {m['horizontal']:.3g} ({b['horizontal']:.3g}) | "
                         f"{m['vertical']:.3g} ({b['vertical']:.3g}) | {DEG * m['roll/pitch']:.3g} "
                         f"({DEG * b['roll/pitch']:.3g}) | {DEG * m['yaw']:.3g} ({DEG * b['yaw']:.3g}) | "
                         f"{m['nees']:.2f} ({100 * m['nees_in']:.0f}%) | {100 * m['coverage']:.0f}% |")
    lines += ["", "## Error budget of the horizontal position, by source group (share of the mean variance, %)", "",
              "| IMU | window | sources (>= 1%) |", "|---|---|---|"]
    for name, r in rows.items():
        for w in wins:
            top = ", ".join(f"{g} {100 * s:.1f}" for g, s in r["shares"][w].items() if s >= 0.01)
            lines.append(f"| {name} | {w} | {top} |")
    lines += ["", "Wall time per sensor (Monte-Carlo cell / error budget, s, on a shared 2-core CPU): "
              + "; ".join(f"{n} {a:.0f} / {b:.1f}" for n, (a, b) in times.items()) + ".", ""]
    return "\n".join(lines)


if __name__ == "__main__":
    main()
