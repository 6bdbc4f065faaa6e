"""Shared helpers of the tuning experiments (experiments/tuning_*.py): held-out evaluation through the standard
`torchins.monte_carlo` path, and the results page experiments/tuning/results.md assembled from their JSON files."""
from __future__ import annotations

import json
import math
import pathlib
import time

import numpy as np
import torch

from torchins.metrics import coverage, mean_error, nees
from torchins.montecarlo import intra_op_threads, monte_carlo
from torchins.options import RunOptions

OUT = pathlib.Path(__file__).resolve().parent / "tuning"


def result_nll(result) -> np.ndarray:
    """(E,) mean Gaussian NLL (nats) of [position_error, orientation_error] under the filter covariance per epoch."""
    L = torch.linalg.cholesky(result.covariance)
    logdet = 2.0 * torch.log(torch.diagonal(L, dim1=-2, dim2=-1)).sum(-1)
    return (0.5 * (nees(result) + logdet + 6 * math.log(2 * math.pi))).mean(0).numpy()


def evaluate(traj, noise, model, gnss, n_runs: int, seed: int, p0, outage) -> dict:
    """Held-out statistics of filter `model` over `n_runs` replicates (seed `seed`), inside `outage` (t0, t1) s."""
    t0 = time.perf_counter()
    with intra_op_threads(1):
        res = monte_carlo(traj, truth=noise, filter_model=model, aiding=gnss, n_runs=n_runs, seed=seed, p0=p0,
                          options=RunOptions(chunk_size=n_runs, progress=False, threads=1))
    t = res.times.numpy()
    inside = (t >= outage[0]) & (t < outage[1])
    cov = coverage(res, 0.7)
    err = mean_error(res)
    nll = result_nll(res)
    return dict(
        seconds=time.perf_counter() - t0,
        orientation_mean_outage=float(err.orientation_mean[inside].mean()),  # rad, |error| averaged over axes
        orientation_rms_outage=float(err.orientation_rms[inside].mean()),
        position_mean_outage=float(err.position_mean[inside].mean()),  # m
        coverage_outage=float(cov.coverage[inside].mean()),
        coverage_inside_band_outage=float(cov.inside[inside].mean()),
        coverage_all=float(cov.coverage.mean()),
        band=[cov.lower, cov.upper],
        nll_outage=float(nll[inside].mean()),
        nll_all=float(nll.mean()),
        curves=dict(times=t.tolist(), orientation_mean=err.orientation_mean.tolist(),
                    coverage=cov.coverage.tolist(), nll=nll.tolist()),
    )


def save(name: str, doc: dict) -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / f"{name}.json").write_text(json.dumps(doc, indent=1))
    write_results()


def _row(label, ev, ref=None):
    ratio = f"{ev['orientation_mean_outage'] / ref['orientation_mean_outage']:.3f}" if ref else "-"
    lo, hi = ev["band"]
    ok = "yes" if lo <= ev["coverage_outage"] <= hi else "no"
    return (f"| {label} | {ev['orientation_mean_outage']:.4g} | {ratio} | {ev['position_mean_outage']:.3g} | "
            f"{ev['coverage_outage']:.3f} | {ok} | {ev['coverage_inside_band_outage']:.2f} | {ev['nll_outage']:.3f} | "
            f"{ev['nll_all']:.3f} |")


HEADER = ("| filter model | orientation error in outage (rad) | vs reference | position error in outage (m) | "
          "coverage in outage | inside band | outage epochs inside band | NLL in outage | NLL all epochs |\n"
          "|---|---|---|---|---|---|---|---|---|")


def write_results() -> None:
    """experiments/tuning/results.md from the JSON files present."""
    parts = ["# Tuning Gauss-Markov filter models through the EKF (experimental)\n",
             "Produced by `experiments/tuning_model2.py`, `experiments/tuning_adis16405.py` and "
             "`experiments/tuning_memory.py` (`torchins.tuning`). Orientation / position errors are the mean "
             "absolute errors averaged over the three axes and over the outage epochs (paper IV-D); coverage is "
             "the fraction of runs whose 70% ellipsoid of [position, orientation] holds the truth, averaged over "
             "the outage epochs, with its band 70% +- 1.96 sqrt(0.21 / N); NLL is the Gaussian negative "
             "log-likelihood (nats) of the 6-vector of errors under the filter covariance. All held-out numbers "
             "come from `torchins.monte_carlo` on replicates and seeds never used in training or validation.\n"]
    for name in ("model2", "adis16405", "memory"):
        p = OUT / f"{name}.json"
        if p.exists():
            parts.append(globals()[f"_section_{name}"](json.loads(p.read_text())))
    (OUT / "results.md").write_text("\n".join(parts))


def _models(models: dict) -> list:
    from torchins.processes import SensorModel

    return [f"- {k}: gyro `{SensorModel(v['gyro'])!r}`, accel `{SensorModel(v['accel'])!r}`" for k, v in models.items()]


def _section_model2(d: dict) -> str:
    ev, s = d["evaluation"], d["sizes"]
    ref = ev["truth"]
    lines = ["## Paper Model 2 instance (WN + 2 AR1 gyro), tuned from AVLR\n", d["description"] + "\n",
             "Sizes: " + ", ".join(f"{k} = {v}" for k, v in s.items()) + ".\n",
             "Models (6 digits; full precision in model2.json):\n"] + _models(d["models"])
    lines += ["", f"Held-out evaluation ({s['test_runs']} runs, band {ref['band'][0]:.3f}..{ref['band'][1]:.3f}); "
              "reference for the ratio: the filter with the true model.\n", HEADER]
    return "\n".join(lines + _results(d, ("truth", "avlr", "gmwm", "start", "tuned"), ref, "model2"))


def _results(d: dict, keys, ref: dict, name: str) -> list[str]:
    """The evaluation rows of the filters `keys` (ratios against `ref`), the verdict, the training summary and
    the learning curve `<name>_learning_curve.png` of a section."""
    ev = d["evaluation"]
    return [_row(k, ev[k], ref) for k in keys if k in ev] + [
        "", "Acceptance: " + d["verdict"], "", f"Training: {d['training']}; the script ran {d['run_seconds']} s.",
        "", f"![learning curve]({name}_learning_curve.png)\n"]


def _section_adis16405(d: dict) -> str:
    ev, s = d["evaluation"], d["sizes"]
    lines = ["## Real ADIS16405 noise: train on recordings 2-4, validate and test on 5-6\n", d["description"] + "\n",
             "Sizes: " + ", ".join(f"{k} = {v}" for k, v in s.items()) + ".\n",
             "Models (6 digits; full precision in adis16405.json):\n"] + _models(d["models"])
    ref = ev["gmwm"]
    lines += ["", "Calibration seed: that of configs/real_adis16405.yaml (2023), so that the GMWM model is the one "
              "of the paper study. With seed 0 GMWM ends, on the gyro z axis, at an AR1 whose phi equals 1 to six "
              "digits: the filter's initial variance of that state, sigma2 / (1 - phi^2), is then absurdly large and "
              "every filter built on that model loses its attitude within a second (checked against the NumPy "
              "reference filter of the tests, tests/oracle.py), so neither it nor its tuning means anything.",
              "", f"Held-out evaluation on recordings 5-6 ({s['test_runs']} runs); ratio against the GMWM fit of "
              "recording 1.\n", HEADER]
    return "\n".join(lines + _results(d, ("avlr", "gmwm", "tuned"), ref, "adis16405"))


def _section_memory(d: dict) -> str:
    lines = ["## Memory of back-propagation through a 600 s flight\n", d["description"] + "\n",
             "| setting | peak memory held by autograd (MB) | peak process RSS (MB) | seconds |", "|---|---|---|---|"]
    for r in d["runs"]:
        lines.append(f"| {r['setting']} | {r['peak_saved_mb']:.0f} | {r['peak_rss_mb']:.0f} | {r['seconds']:.0f} |")
    lines.append("")
    return "\n".join(lines)
