"""A user-written calibration method run through the plug-in protocol beside the built-in ones.

`allan_bias_instability` is an AVLR variant: white noise and random walk from the automatic IEEE-952 regions
(`avlr_auto`), plus the flat bias-instability floor of the Allan deviation around its minimum as one
Gauss-Markov process (`avlr`'s bi region, replaced by the AR1 whose AV peaks there). It follows the protocol
of `torchins.calibration.plugins`: a function of a `Recording` and keyword options returning one model per
channel and a diagnostics dict. A study names it as "plugin_example:allan_bias_instability" (this folder on
the Python path), or registers it with `register_calibrator`.

The recording is synthetic (1 h of the built-in ADIS16405 model at 100 Hz, so no data folder is needed);
each method's fitted model is scored by the log-ratio of its Allan variance to the true model's over the
cluster times, and a broken plug-in shows the error a study cell would report.

Run from the project root:  python experiments/plugin_example.py   (under a minute)
Output: experiments/plugin_example/results.md
"""
from __future__ import annotations

import pathlib
import sys

import numpy as np
import torch

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from torchins.calibration import (
    Recording,
    allan_variance,
    avlr,
    avlr_auto,
    register_calibrator,
    run_calibrator,
)
from torchins.errors import TorchinsError
from torchins.sensors import sensor_model

OUT = ROOT / "experiments" / "plugin_example"


def allan_bias_instability(recording: Recording, width: float = 2.0):
    """WN + bias instability (AR1) + RW per channel from the Allan deviation; `width`: the bias-instability
    region spans the ADEV minimum's cluster time divided and multiplied by it."""
    av = allan_variance(recording.series, recording.freq)
    models, notes = [], []
    for i, name in enumerate(recording.channels):
        auto = avlr_auto(av[i])
        taus = av[i].taus.numpy()
        t_min = float(taus[np.argmin(av[i].variance.numpy())])
        fit = avlr(av[i], wn=auto.regions["wn"], rw=auto.regions["rw"], bi=(t_min / width, t_min * width))
        models.append(fit.model)
        notes.append(f"{name}: B = {fit.coefficients['B']:.3g} at tau = {fit.tau_bi:g} s")
    return models, {"method": "allan_bias_instability", "notes": notes}


def broken(recording: Recording):
    """A plug-in with a bug: one model short."""
    return allan_bias_instability(recording)[0][:-1]


def score(model, true, freq: float) -> float:
    """Mean |log10(AV_model / AV_true)| over cluster times 2^k samples (channels of the IMU)."""
    m = torch.tensor([2.0**k for k in range(17)])
    errs = [(a.allan_variance(m) / b.allan_variance(m)).log10().abs().mean()
            for a, b in zip(model.channels(), true.channels())]
    return float(torch.stack(errs).mean())


def main():
    torch.set_default_dtype(torch.float64)
    OUT.mkdir(parents=True, exist_ok=True)
    freq, T = 100.0, 360_000
    true = sensor_model("adis16405", freq)
    x = torch.cat([true.gyro.sample(1, T, seed=7, tag="gyro")[0], true.accel.sample(1, T, seed=7, tag="accel")[0]], 1)
    rec = Recording(x.numpy(), freq)
    register_calibrator("allan_bi", allan_bias_instability, replace=True)
    structures = {"gyro": "WN + RW + 2*AR1", "accel": "WN + RW + 2*AR1"}
    methods = {"gmwm (built-in)": ("gmwm", structures), "avlr (built-in)": ("avlr", {}),
               "mle (built-in)": ("mle", dict(structures, n_polish=4)),
               "allan_bi (registered)": ("allan_bi", {}),
               "plugin_example:allan_bias_instability (module path)":
                   ("plugin_example:allan_bias_instability", {"width": 4.0})}
    lines = ["# Plug-in example", "", ("Produced by `experiments/plugin_example.py`: 1 h synthetic recording of the "
             "built-in ADIS16405 model at 100 Hz; score = mean |log10(AV fitted / AV true)| over cluster times "
             "0.01 .. 655 s and the six channels (0 is perfect)."), "", "| method | score | gyro x model |",
             "|---|---|---|"]
    for label, (spec, options) in methods.items():
        out = run_calibrator(spec, rec, options)
        lines.append(f"| {label} | {score(out.imu_model, true, freq):.3f} | {out.models[0]!r} |")
        print(lines[-1], flush=True)
    try:
        run_calibrator(broken, rec)
    except TorchinsError as e:
        lines += ["", f"A broken plug-in fails with: `{e}`"]
        print(lines[-1])
    (OUT / "results.md").write_text("\n".join(lines) + "\n")
    print(f"wrote {OUT / 'results.md'}")


if __name__ == "__main__":
    main()
