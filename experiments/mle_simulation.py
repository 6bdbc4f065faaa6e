"""Maximum likelihood (exact Kalman-filter likelihood) beside GMWM on simulated static series.

For each model, 30 series of 10^5 samples at 100 Hz (1000 s) are drawn from the package's sampler (AR1 from
the stationary law, RW from 0), fitted by `gmwm` (CI weights) and by `fit_mle` with the same structure, and the
relative bias and RMSE of every parameter are tabulated; AR1 terms as correlation time tau_c and stationary
variance, in increasing tau_c. For MLE also the mean standard error from the observed information (relative
to the truth) and the coverage of the 95% intervals estimate +- 1.96 stderr of the fitted per-sample
parameters (sigma2, phi, gamma2). Then one timing of WN + 2 AR1 on 10^6 samples, with the machine's load.

Run from the project root:  python experiments/mle_simulation.py   (a few minutes on 2 cores)
Output: experiments/mle_simulation/results.md
"""
from __future__ import annotations

import math
import os
import pathlib
import sys
import time

import numpy as np
import torch

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from torchins.calibration import fit_mle, gmwm, log_likelihood
from torchins.calibration.gmwm import _natural
from torchins.processes import AR1, RW, WN, Sum

OUT = ROOT / "experiments" / "mle_simulation"
FREQ = 100.0
N_SERIES, T = 30, 100_000
MODELS = {
    # paper section VI-A2 (configs/paper_model2.yaml) with tau_c1 = 1 s: two GM of equal variance a decade apart
    "WN + 2*AR1": Sum([WN(sigma2=1e-8), AR1.from_tau_variance(1.0, 5e-9, FREQ), AR1.from_tau_variance(10.0, 5e-9, FREQ)]),
    # white noise with a random walk visible over the last decades of the WV
    "WN + RW": Sum([WN(sigma2=1e-6), RW(gamma2=1e-12)]),
}


def readable(model: Sum) -> dict:
    """{label: value}: WN sigma2, RW gamma2, AR1 tau_c (s) and stationary variance, AR1 in increasing tau_c."""
    out, k = {}, 0
    for p in sorted(model, key=lambda t: (t.name, float(t.phi) if t.name == "AR1" else 0.0)):
        if p.name == "AR1":
            k += 1
            out[f"AR1[{k}] tau_c"] = float(p.tau_c(FREQ))
            out[f"AR1[{k}] variance"] = float(p.variance)
        else:
            out[f"{p.name} {p.param_names[0]}"] = float(p.params[p.param_names[0]])
    return out


def per_sample(model: Sum) -> dict:
    """Natural per-sample parameters by name, as in `MLEResult.names`."""
    names, values = _natural(None, model)
    return dict(zip(names, values.tolist()))


def study(label: str, true: Sum, seed: int) -> list[str]:
    x = true.sample(N_SERIES, T, seed=seed).numpy()
    t0 = time.time()
    g = gmwm(x, label, freq=FREQ, n_starts=200)
    t_g = time.time() - t0
    t0 = time.time()
    m = fit_mle(x, label, freq=FREQ, gmwm_result=g)
    t_m = time.time() - t0
    truth = readable(true)
    est = {"GMWM": [readable(s) for s in g.models], "MLE": [readable(s) for s in m.models]}
    # stderr of the readable parameters: delta method from cov_theta (log amplitudes, logit phi)
    rel_se = {k: [] for k in truth}
    true_ps = per_sample(true)  # MODELS list AR1 terms in increasing phi, as the fits do
    cover = {k: 0 for k in true_ps}
    for i in range(N_SERIES):
        cov, names = m.cov_theta[i], m.theta_names[i]
        k = 0
        for t in m.models[i]:
            if t.name == "AR1":
                k += 1
                phi = float(t.phi)
                a, b = names.index(f"log AR1[{k}].sigma2"), names.index(f"logit AR1[{k}].phi")
                # d tau / d logit phi, and d log variance / d (log sigma2, logit phi)
                dtau = (1 - phi) / (FREQ * math.log(phi) ** 2)
                rel_se[f"AR1[{k}] tau_c"].append(dtau * math.sqrt(float(cov[b, b])) / truth[f"AR1[{k}] tau_c"])
                J = torch.zeros(len(names), dtype=torch.float64)
                J[a], J[b] = 1.0, 2 * phi**2 / (1 + phi)
                rel_var = float(t.variance) * math.sqrt(float(J @ cov @ J))
                rel_se[f"AR1[{k}] variance"].append(rel_var / truth[f"AR1[{k}] variance"])
            else:
                field = t.param_names[0]
                rel_se[f"{t.name} {field}"].append(m.stderr[i][f"{t.name}[1].{field}"] / truth[f"{t.name} {field}"])
        for name, v in per_sample(m.models[i]).items():
            cover[name] += abs(v - true_ps[name]) < 1.96 * m.stderr[i][name]
    # the search found the global optimum at least as often as its log-likelihood beats the truth's
    at_least_truth = sum(float(m.loglik[i]) >= float(log_likelihood(x[i], true, mean=float(m.mean[i]))) - 1e-6
                         for i in range(N_SERIES))
    lines = [f"### {label}: truth {true!r}", "",
             (f"{N_SERIES} series of {T} samples at {FREQ:g} Hz; fit time for all series: GMWM {t_g:.1f} s, MLE "
              f"{t_m:.1f} s (from the GMWM fit). MLE log-likelihood at least the truth's in {at_least_truth}/"
              f"{N_SERIES} series; converged in {int(m.converged.sum())}/{N_SERIES}."), "",
             "| parameter | truth | GMWM bias | GMWM RMSE | MLE bias | MLE RMSE | MLE mean stderr |",
             "|---|---|---|---|---|---|---|"]
    for k, v in truth.items():
        row = [k, f"{v:.4g}"]
        for meth in ("GMWM", "MLE"):
            rel = np.array([e[k] / v - 1 for e in est[meth]])
            row += [f"{rel.mean():+.1%}", f"{np.sqrt((rel**2).mean()):.1%}"]
        se = rel_se[k]
        row.append(f"{np.mean(se):.1%}")
        lines.append("| " + " | ".join(row) + " |")
    lines += ["", "Coverage of the MLE 95% intervals (per-sample parameters): " +
              ", ".join(f"{k} {c}/{N_SERIES}" for k, c in cover.items()) + ".", ""]
    print("\n".join(lines), flush=True)
    return lines


def timing() -> list[str]:
    true = MODELS["WN + 2*AR1"]
    x = true.sample(1, 1_000_000, seed=99)[0].numpy()
    fit_mle(x[:20_000], "WN + 2*AR1", freq=FREQ)  # imports and first-call costs out of the timing
    load0 = os.getloadavg()[0]
    t0 = time.time()
    m = fit_mle(x, "WN + 2*AR1", freq=FREQ)
    dt = time.time() - t0
    load1 = os.getloadavg()[0]
    line = (f"Timing: WN + 2 AR1 on 10^6 samples, `fit_mle` (GMWM start, 8 Whittle starts, 2 exact refinements, "
            f"exact Hessian): {dt:.1f} s wall on this machine ({os.cpu_count()} cores, load average "
            f"{load0:.1f} before, {load1:.1f} after, shared with other jobs); converged: {bool(m.converged)}.")
    print(line, flush=True)
    return [line, ""]


def main():
    torch.set_default_dtype(torch.float64)
    OUT.mkdir(parents=True, exist_ok=True)
    lines = ["# Maximum likelihood vs GMWM on simulated series", "",
             ("Produced by `experiments/mle_simulation.py`. Bias and RMSE relative to the truth; AR1 terms as "
              "correlation time and stationary variance. MLE standard errors from the observed information "
              "(inverse Hessian of the exact negative log-likelihood), by the delta method."), ""]
    for i, (label, true) in enumerate(MODELS.items()):
        lines += study(label, true, seed=100 + i)
    lines += timing()
    (OUT / "results.md").write_text("\n".join(lines) + "\n")
    print(f"wrote {OUT / 'results.md'}")


if __name__ == "__main__":
    main()
