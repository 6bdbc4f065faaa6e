"""Shared-gain (covariance-analysis) mode against the full EKF on a paper study, on the same noise realisations.

    python experiments/shared_gain_check.py                       # paper_model2 at full size (N = 500)
    python experiments/shared_gain_check.py --config paper_model1_large --runs 100 --instances 4

Runs the study twice, with `shared_gain: false` and `true`, and writes experiments/shared_gain/results.md: per
cell the window means of position and orientation error, coverage error and the share of epochs whose average
NEES is inside its bounds, for both modes, with the differences beside the Monte-Carlo error of each statistic
(coverage: the binomial band; errors: the standard error of the mean over runs is not stored in a study, so the
largest relative difference of the mean position error is reported instead). Wall times of both runs.
"""
from __future__ import annotations

import argparse
import math
import pathlib
import sys
import time

HERE = pathlib.Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from torchins.cli import main as torchins_main  # noqa: E402
from torchins.study.report import cell_stats, load_study  # noqa: E402


def run(config: str, store: pathlib.Path, shared: bool, runs, instances) -> float:
    cli = ["run", config, "--out", str(store), "--quiet",
           "--set", f"shared_gain={'true' if shared else 'false'}"]
    if runs:
        cli += ["--runs", str(runs)]
    if instances:
        cli += ["--instances", str(instances)]
    t = time.perf_counter()
    if torchins_main(cli) != 0:
        raise SystemExit(f"shared_gain_check: the study {config} failed")
    return time.perf_counter() - t


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--config", default="paper_model2")
    p.add_argument("--runs", type=int, default=None)
    p.add_argument("--instances", type=int, default=None)
    p.add_argument("--out", default=str(HERE / "shared_gain"))
    args = p.parse_args(argv)
    out = pathlib.Path(args.out)
    walls = {m: run(args.config, out / "study" / m, m == "shared", args.runs, args.instances)
             for m in ("full", "shared")}
    full, shared = load_study(out / "study" / "full"), load_study(out / "study" / "shared")
    n = full.study["n_runs"]
    band = 100 * 1.96 * math.sqrt(0.7 * 0.3 / n)
    rows, worst = [], dict(cov=0.0, pos=0.0, att=0.0, nees=0.0)
    for cell in sorted(full.study["cells"]):
        a, b = cell_stats(full, cell), cell_stats(shared, cell)
        ra = full.arrays(cell)["position_mean"]
        rb = shared.arrays(cell)["position_mean"]
        dpos = float(np.nanmax(np.abs(rb / ra - 1))) * 100
        worst["pos"] = max(worst["pos"], dpos)
        worst["att"] = max(worst["att"], float(np.nanmax(np.abs(shared.arrays(cell)["orientation_mean"]
                                                                / full.arrays(cell)["orientation_mean"] - 1))) * 100)
        worst["cov"] = max(worst["cov"], abs(b["cov_outage"] - a["cov_outage"]), abs(b["cov_GNSS"] - a["cov_GNSS"]))
        worst["nees"] = max(worst["nees"], abs(b["nees_inside"] - a["nees_inside"]) * 100)
        rows.append(f"| {cell} | {a['pos_outage']:.3g} / {b['pos_outage']:.3g} | {a['att_outage']:.3g} / "
                    f"{b['att_outage']:.3g} | {a['cov_outage']:+.1f} / {b['cov_outage']:+.1f} | "
                    f"{100 * a['nees_inside']:.0f}% / {100 * b['nees_inside']:.0f}% | {dpos:.2f}% |")
    text = [
        f"# Shared-gain mode against the full EKF: {args.config}",
        "",
        f"Command: `python experiments/shared_gain_check.py {' '.join(sys.argv[1:] if argv is None else argv)}`."
        f" N = {n} runs per cell, {len(full.study['cells'])} cells, same noise realisations in both modes. "
        f"Wall time: full EKF {walls['full']:.0f} s, shared gain {walls['shared']:.0f} s (2-core machine, other "
        "work beside it).",
        "",
        f"Largest differences over all cells: coverage error {worst['cov']:.2f} points (Monte-Carlo band "
        f"+-{band:.1f}), share of epochs with NEES in bounds {worst['nees']:.1f} points, mean position error "
        f"{worst['pos']:.2f}% and mean orientation error {worst['att']:.2f}% (any epoch).",
        "",
        "| cell | pos. err. outage [m] full / shared | att. err. outage [deg] | coverage err. outage [pts] | "
        "NEES in bounds | max rel. diff. of mean pos. error |",
        "|---|---|---|---|---|---|",
        *rows,
        "",
    ]
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.md").write_text("\n".join(text))
    print("\n".join(text[:6]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
