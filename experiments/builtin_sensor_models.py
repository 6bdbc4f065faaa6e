"""Fit the built-in sensor models shipped in torchins/sensor_models.json (read by `torchins.sensors`).

Inputs (from ../shared/data, or $TORCHINS_DATA; the data stay there, only the fitted parameters ship):
  variances/{kvh1750,navchip,ln200,imar}_wv.json   published Haar wavelet variances with 95% intervals;
  static/adis16405_imu1.npz                        a static ADIS16405 recording (1e6 samples at 100 Hz).

Procedure: GMWM (300 random starts) of QN + WN + RW + DR + 3*AR1 per channel (QN + WN + RW + 3*AR1 for the
ADIS16405, whose recording WIC-selects no drift in experiments/calibrate_real_sensors.py), with the CI
weights floored: w_j = 1 / (nu_j^2 (FLOOR + (ci_width_j / nu_j)^2)). The published intervals at the
shortest scales are a few tenths of a percent wide, far narrower than what any sum of these processes can
match on a real sensor; unfloored, those few scales decide the fit and the long scales, which drive the
navigation error, come out wrong by orders of magnitude (LN200 accelerometers). Each fit is then simplified
(`simplify`): AR1 terms with phi < 1e-6 are white noise, AR1 terms with a correlation time beyond the
recording become the random walk with their innovation variance (the WV cannot tell them apart there, and
their stationary variance, a turn-on bias in a simulation, is not identified), terms of one kind are merged
(AR1 of equal phi too), and terms that contribute less than 1e-3 of the model's WV at every scale are
dropped. For each channel the share of scales where the
model's WV lies inside the 95% interval is recorded (and tested in tests/test_sensors.py).
Outputs: torchins/sensor_models.json and experiments/builtin_sensor_models/results.md.

Run from the project root:  python experiments/builtin_sensor_models.py   (about two minutes)
"""
from __future__ import annotations

import datetime
import json
import math
import pathlib
import sys

import numpy as np
import torch

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from torchins.calibration import gmwm, load_wv_json, wavelet_variance
from torchins.data import data_dir
from torchins.errors import TorchinsError
from torchins.processes import AR1, DR, QN, RW, WN, Sum

OUT = ROOT / "experiments" / "builtin_sensor_models"
TARGET = ROOT / "torchins" / "sensor_models.json"
MAX_MODEL = "QN + WN + RW + DR + 3*AR1"
ADIS_MAX = "QN + WN + RW + 3*AR1"
FLOOR = 0.03
SENSORS = {
    "kvh1750": "KVH 1750 (fibre-optic gyroscopes, MEMS accelerometers)",
    "navchip": "Intersense NavChip (MEMS)",
    "ln200": "Northrop Grumman LN-200 (fibre-optic gyroscopes, silicon accelerometers)",
    "imar": "iMAR (fibre-optic gyroscopes only)",
}
ADIS = ("adis16405", "Analog Devices ADIS16405 (MEMS), static recording adis16405_imu1")
def weights(wv) -> torch.Tensor:
    """Floored CI weights `(channels, J)` (see the module docstring)."""
    return 1.0 / (wv.variance**2 * (FLOOR + ((wv.ci_high - wv.ci_low) / wv.variance) ** 2))


def simplify(model: Sum, tau, duration: float, freq: float) -> Sum:
    """The fitted model in its simplest equivalent form (see the module docstring); tau: WV scales (samples)."""
    sums = {"QN": 0.0, "WN": 0.0, "RW": 0.0, "DR": 0.0}
    ars = []
    for t in model:
        if t.name == "AR1" and float(t.phi) < 1e-6:
            sums["WN"] += float(t.variance)
        elif t.name == "AR1" and float(t.phi) > 0.0 and float(t.tau_c(freq)) > duration:
            sums["RW"] += float(t.sigma2)
        elif t.name == "AR1":
            same = [a for a in ars if abs(math.log(a[0]) - math.log(float(t.phi))) < 1e-3 * abs(math.log(a[0]))]
            if same:
                same[0][1] += float(t.sigma2)
            else:
                ars.append([float(t.phi), float(t.sigma2)])
        else:
            sums[t.name] += float(t.params[t.param_names[0]])
    make = {"QN": QN, "WN": WN, "RW": RW, "DR": lambda v: DR(omega=v)}
    terms = [make[k](v) for k, v in sums.items() if v != 0.0]
    terms += [AR1(phi=phi, sigma2=s2) for phi, s2 in sorted(ars)]
    total = Sum(terms).haar_wv(tau)
    return Sum([t for t in terms if bool((t.haar_wv(tau) >= 1e-3 * total).any())])


def fit(wv, structure):
    res = gmwm(wv, structure, n_starts=300, n_polish=8, seed=0, weights=weights(wv))
    tau = wv.tau.to(torch.float64)
    models = [simplify(m, tau, wv.n / wv.freq, wv.freq) for m in res.models]
    implied = torch.stack([m.haar_wv(tau) for m in models])
    ok = (implied >= wv.ci_low.reshape(implied.shape)) & (implied <= wv.ci_high.reshape(implied.shape))
    return models, [float(v) for v in ok.to(torch.float64).mean(-1)], res


def entry(description, freq, source, models, share, res, structure, n_gyro):
    dicts = [m.to_dict() for m in models]
    return {"description": description, "freq": freq, "source": source,
            "fit": {"method": f"GMWM of {structure} on the Haar wavelet variance, weights 1 / (nu^2 ({FLOOR} + "
                              "(ci width / nu)^2)), 300 starts, seed 0; terms below 1e-3 of the WV at every scale "
                              "dropped",
                    "objective": [float(v) for v in res.objective.reshape(-1)],
                    "share_of_scales_inside_ci": share, "scales": len(res.wv)},
            "gyro": dicts[:n_gyro], "accel": dicts[n_gyro:] or None}


def main():
    torch.set_default_dtype(torch.float64)
    try:
        d = data_dir()
    except TorchinsError as e:
        sys.exit(str(e))
    OUT.mkdir(parents=True, exist_ok=True)
    sensors, rows = {}, []
    for name, description in SENSORS.items():
        wv = load_wv_json(d / "variances" / f"{name}_wv.json")
        models, share, res = fit(wv, MAX_MODEL)
        sensors[name] = entry(description, wv.freq, f"published wavelet variance variances/{name}_wv.json "
                              f"(SMAC-Group wv data, {wv.n} samples at {wv.freq:g} Hz)", models, share, res,
                              MAX_MODEL, 3)
        rows += [(name, c, m, share[i]) for i, (c, m) in enumerate(zip(wv.channels, models))]
        print(name, [f"{v:.2f}" for v in share], flush=True)
    name, description = ADIS
    with np.load(d / "static" / "adis16405_imu1.npz") as z:
        freq = float(z["freq"])
        x = np.concatenate([z["gyro"].T, z["accel"].T], 0)
    wv = wavelet_variance(x, freq)
    models, share, res = fit(wv, ADIS_MAX)
    sensors[name] = entry(description, freq, f"static recording static/adis16405_imu1.npz ({x.shape[1]} samples at "
                          f"{freq:g} Hz, SMAC-Group imudata, University of Calgary)", models, share, res, ADIS_MAX, 3)
    chans = ["gyro x", "gyro y", "gyro z", "accel x", "accel y", "accel z"]
    rows += [(name, c, m, share[i]) for i, (c, m) in enumerate(zip(chans, models))]
    print(name, [f"{v:.2f}" for v in share], flush=True)
    doc = {"generated_by": "experiments/builtin_sensor_models.py",
           "date": datetime.date.today().isoformat(),
           "units": "per-sample parameters at each sensor's freq (Hz): gyro rad/s, accel m/s^2",
           "sensors": sensors}
    TARGET.write_text(json.dumps(doc, indent=1) + "\n")
    lines = ["# Built-in sensor models", "",
             ("Produced by `experiments/builtin_sensor_models.py`; shipped as `torchins/sensor_models.json`, used "
             "by `torchins.sensors.sensor_model(name, freq)`. GMWM fits with floored CI weights (see the script); "
             "'inside CI' is the share of wavelet-variance scales where the model lies inside the 95% interval. "
             "Parameters per sample at the sensor's rate."),
             "", "| sensor | channel | model | inside CI |", "|---|---|---|---|"]
    lines += [f"| {s} | {c} | {m!r} | {v:.0%} |" for s, c, m, v in rows]
    (OUT / "results.md").write_text("\n".join(lines) + "\n")
    print(f"wrote {TARGET} and {OUT / 'results.md'}")


if __name__ == "__main__":
    main()
