"""Stochastic calibration of real sensors: GMWM (with WIC model selection) and AVLR.

Inputs (from ../shared/data, or $TORCHINS_DATA):
  static/adis16405_imu{1..6}.npz   six static recordings of an ADIS16405 MEMS IMU, 1e6 samples at 100 Hz;
  variances/{kvh1750,navchip,ln200,imar}_wv.json and _av.json   published WVs and AVs of four sensors.

Procedure:
  * ADIS16405: WIC selection among the sub-models of `ADIS_MAX` on recording 1, per sensor and axis; that
    structure is then fitted by GMWM to every recording, and AVLR (automatic WN + RW regions) to each AV.
  * Published sensors: WIC selection among the sub-models of `PUBLISHED_MAX` per channel; AVLR on the AV.
Outputs (experiments/real_sensors/): one WV figure per recording/sensor (empirical WV with its 95% band,
GMWM model and its decomposition, AVLR model), models.json (all fitted models, loadable with
`Sum.from_dict`) and models.md (the tables).

Run from the project root:  python experiments/calibrate_real_sensors.py   (about ten minutes on 2 cores)
"""
from __future__ import annotations

import json
import os
import pathlib
import sys
import time

import numpy as np
import torch

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from matplotlib.figure import Figure  # noqa: E402

from torchins.calibration import allan_variance, avlr_auto, gmwm, load_av_json, load_wv_json, plot_wv, select_model, wavelet_variance  # noqa: E402

OUT = ROOT / "experiments" / "real_sensors"
ADIS_MAX = "QN + WN + RW + 3*AR1"
PUBLISHED_MAX = "QN + WN + RW + DR + 3*AR1"
PUBLISHED = ("kvh1750", "navchip", "ln200", "imar")
UNITS = {"gyro": "rad/s", "accel": "m/s^2"}


def data_dir() -> pathlib.Path:
    env = os.environ.get("TORCHINS_DATA")
    d = pathlib.Path(env) if env else ROOT.parent / "shared" / "data"
    if not d.is_dir():
        sys.exit(f"real data folder not found: {d} (set TORCHINS_DATA)")
    return d


def describe(model, freq) -> str:
    """Readable model: AR1 as correlation time and stationary sd, the others in IEEE-952 units."""
    parts = []
    for p in model:
        if p.name == "AR1":
            parts.append(f"AR1(tau_c={float(p.tau_c(freq)):.3g} s, sd={float(p.variance) ** 0.5:.3g})")
        elif p.name == "WN":
            parts.append(f"WN(N={float(p.ieee952(freq)):.3g})")
        elif p.name == "RW":
            parts.append(f"RW(K={float(p.ieee952(freq)):.3g})")
        elif p.name == "QN":
            parts.append(f"QN(Q={float(p.ieee952(freq)):.3g})")
        elif p.name == "DR":
            parts.append(f"DR(R={float(p.ieee952(freq)):.3g})")
    return " + ".join(parts)


def figure(path, wv, fits, avls, names, unit, title):
    k = len(names)
    rows = 1 if k <= 3 else 2
    cols = (k + rows - 1) // rows
    fig = Figure(figsize=(5.0 * cols, 4.2 * rows), layout="constrained")
    axes = fig.subplots(rows, cols, squeeze=False).reshape(-1)
    for i in range(k):
        plot_wv(wv, fits[i], series=i, ax=axes[i], unit=unit[i] if isinstance(unit, list) else unit,
                title=names[i], others={"AVLR": avls[i]} if avls else None)
    fig.suptitle(title)
    fig.savefig(path, dpi=100)


def adis(d: pathlib.Path, record: dict, lines: list):
    files = sorted((d / "static").glob("adis16405_imu*.npz"))
    lines += ["## ADIS16405 (six static recordings, 1e6 samples at 100 Hz)", "",
              f"GMWM structure per sensor axis selected by WIC on recording 1 among the sub-models of `{ADIS_MAX}`;"
              " AVLR with automatic WN + RW regions. N in rad/s/sqrt(Hz) (gyro) or m/s^2/sqrt(Hz) (accel), K in"
              " unit/sqrt(s), Q in unit*s; AR1 as correlation time and stationary sd.", ""]
    structures, rankings, rows = {}, [], ["| recording | channel | GMWM model | objective | AVLR |", "|---|---|---|---|---|"]
    for f in files:
        with np.load(f) as z:
            freq = float(z["freq"])
            data = {s: np.ascontiguousarray(z[s].T, dtype=np.float64) for s in ("gyro", "accel")}
        rec = f.stem.split("_")[-1]
        for sensor, x in data.items():
            names = [f"{sensor} {a}" for a in "xyz"]
            wv = wavelet_variance(x, freq)
            if sensor not in structures:
                t0 = time.time()
                rk = select_model(wv, max_model=ADIS_MAX, n_starts=100)
                structures[sensor] = rk.models
                fits = [rk.results[int(k)] for k in rk.best_index()]
                for a in range(3):
                    rankings += [f"WIC ranking, {rec} {names[a]} (selected first):", "", rk.table(a), ""]
                print(f"{rec} {sensor}: selected {[rk.labels[int(k)] for k in rk.best_index()]} "
                      f"({time.time() - t0:.0f} s)", flush=True)
            else:
                # the same structure per axis, also started from the first recording's fit
                fits = [gmwm(wv, structures[sensor], start=structures[sensor], n_starts=200)] * 3
            av = allan_variance(x, freq)
            avl = [avlr_auto(av[i]) for i in range(3)]
            figure(OUT / f"adis16405_{rec}_{sensor}_wv.png", wv, fits, avl, names, UNITS[sensor],
                   f"ADIS16405 {rec} {sensor}: GMWM (brown) and AVLR (green)")
            for i, n in enumerate(names):
                model, obj = fits[i].models[i], float(fits[i].objective[i])
                record.setdefault("adis16405", {}).setdefault(rec, {})[n] = {
                    "gmwm": model.to_dict(), "gmwm_objective": obj,
                    "avlr": avl[i].model.to_dict(), "avlr_coefficients": avl[i].coefficients}
                rows.append(f"| {rec} | {n} | {describe(model, freq)} | {obj:.3g} | "
                            f"N={avl[i].coefficients['N']:.3g}, K={avl[i].coefficients['K']:.3g} |")
            print(f"{rec} {sensor} done", flush=True)
    lines += rows + [""] + rankings


def published(d: pathlib.Path, record: dict, lines: list):
    lines += ["## Published wavelet variances (KVH1750, NavChip, LN200, iMAR)", "",
              f"GMWM structure per channel selected by WIC among the sub-models of `{PUBLISHED_MAX}`; AVLR on the"
              " published Allan variance with automatic WN + RW regions.", "",
              "| sensor | channel | selected | GMWM model | objective | AVLR |", "|---|---|---|---|---|---|"]
    for name in PUBLISHED:
        wv = load_wv_json(d / "variances" / f"{name}_wv.json")
        av = load_av_json(d / "variances" / f"{name}_av.json")
        t0 = time.time()
        rk = select_model(wv, max_model=PUBLISHED_MAX, n_starts=100)
        best = rk.best_index()
        models = rk.models
        avl = [avlr_auto(av[i]) for i in range(len(wv.channels))]
        units = ["rad/s" if c.lower().startswith("gyro") else "m/s^2" for c in wv.channels]
        fits = [rk.results[int(k)] for k in best]
        # plot_wv reads series i of each fit; rk.results[k] holds every channel fitted with structure k
        figure(OUT / f"{name}_wv.png", wv, fits, avl, list(wv.channels), units, f"{name}: GMWM (brown) and AVLR (green)")
        for i, c in enumerate(wv.channels):
            obj = float(rk.objective[int(best[i]), i])
            record.setdefault(name, {})[c] = {"gmwm": models[i].to_dict(), "gmwm_objective": obj,
                                             "selected": rk.labels[int(best[i])], "avlr": avl[i].model.to_dict(),
                                             "avlr_coefficients": avl[i].coefficients}
            lines.append(f"| {name} | {c} | {rk.labels[int(best[i])]} | {describe(models[i], wv.freq)} | {obj:.3g} | "
                         f"N={avl[i].coefficients['N']:.3g}, K={avl[i].coefficients['K']:.3g} |")
        print(f"{name}: {time.time() - t0:.0f} s", flush=True)
    lines.append("")


def main():
    torch.set_default_dtype(torch.float64)
    d = data_dir()
    OUT.mkdir(parents=True, exist_ok=True)
    record, lines = {}, ["# Stochastic models of real sensors", "",
                         "Produced by `experiments/calibrate_real_sensors.py` (GMWM with WIC selection, AVLR). "
                         "Figures: `*_wv.png` beside this file.", ""]
    t0 = time.time()
    published(d, record, lines)
    adis(d, record, lines)
    lines.append(f"Total run time: {time.time() - t0:.0f} s.")
    (OUT / "models.json").write_text(json.dumps(record, indent=1))
    (OUT / "models.md").write_text("\n".join(lines) + "\n")
    print(f"wrote {OUT}", flush=True)


if __name__ == "__main__":
    main()
