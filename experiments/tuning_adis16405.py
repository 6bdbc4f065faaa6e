"""Real ADIS16405 noise: tune the filter model fitted by GMWM on recording 1 with noise windows of recordings 2-4
(training) and 5-6 (validation for early stopping); test on fresh windows of recordings 5-6 against the GMWM
fit of recording 1 (and AVLR).

    python experiments/tuning_adis16405.py       (about 6 minutes on one CPU core; needs ../shared/data)

Writes experiments/tuning/adis16405.json, adis16405_learning_curve.png and (re)writes experiments/tuning/results.md.
"""
from __future__ import annotations

import time

import torch
from tuning_common import OUT, evaluate, save

from torchins.aiding import GNSS
from torchins.calibration import allan_variance, avlr_auto, gmwm, wavelet_variance
from torchins.data import load_static, load_trajectory
from torchins.ekf import InitialError
from torchins.noise import StaticNoise
from torchins.scenario import RecordingPool
from torchins.statespace import ImuModel
from torchins.tuning import LearnableModel, TuningProblem, model_yaml, plot_learning_curve, run_losses, train

STRUCTURE = {"gyro": "WN + 2*AR1", "accel": "WN + 3*AR1"}  # configs/real_adis16405.yaml
SIZES = dict(flight="uav_flight_600s (smoothed), t = 240..360 s", outage="300..360 s", gnss="1 Hz, sigma 1 m / 2 m",
             calibration="GMWM and AVLR on all 10^6 samples of recording 1", train="recordings 2-4, 48 windows (the "
             "same every iteration)", validation="recordings 5-6, 32 windows", test_runs=160,
             test="recordings 5-6, other windows (seed)", loss="nll from t = 270 s", iterations="10 (patience 4)",
             lr="Adam 0.1, x0.85 per iteration",
             learned="all 36 parameters (per axis)")
SEEDS = dict(calibration=2023, train=1001, validation=2002, test=3003)  # calibration: as configs/real_adis16405.yaml


def pool(names):
    recs = []
    for n in names:
        r = load_static(n)
        recs.append(StaticNoise(r.gyro, r.accel, r.freq, name=r.name))
    return recs[0] if len(recs) == 1 else RecordingPool(recs)


def main():
    torch.set_num_threads(1)
    t0 = time.perf_counter()
    cal = load_static("adis16405_imu1")
    x = torch.cat([cal.gyro.T, cal.accel.T], 0).numpy()  # (6, N): gyro rad/s, accel m/s^2
    wv, av = wavelet_variance(x, cal.freq), allan_variance(x, cal.freq)
    structures = [STRUCTURE["gyro"]] * 3 + [STRUCTURE["accel"]] * 3
    fit = gmwm(wv, structures, seed=SEEDS["calibration"])
    gm = ImuModel(gyro=list(fit.models[:3]), accel=list(fit.models[3:]))
    avlr = ImuModel(gyro=[avlr_auto(av[i]).model for i in range(3)], accel=[avlr_auto(av[i]).model for i in range(3, 6)])
    del x, cal

    traj = load_trajectory("uav_flight_600s", smooth=True).segment(240.0, 360.0)
    gnss = GNSS(rate=1.0, sigma_h=1.0, sigma_v=2.0, outages=[(300.0, 360.0)])
    p0 = InitialError(position=1.0, velocity=0.1, attitude=0.01)
    train_noise = pool(["adis16405_imu2", "adis16405_imu3", "adis16405_imu4"])
    held_out = pool(["adis16405_imu5", "adis16405_imu6"])
    problem = TuningProblem(traj, gnss, train_noise, p0=p0)
    val_problem = TuningProblem(traj, gnss, held_out, p0=p0)
    model = LearnableModel(gm)
    res = train(model, problem, ["nll"], val_problem=val_problem, train_runs=48, val_runs=32,
                train_seed=SEEDS["train"], val_seed=SEEDS["validation"], iterations=10, lr=0.1, lr_decay=0.85,
                patience=4, start=270.0, checkpoint=200, resample=False, progress=True)
    tuned = res.model.export()
    t_train = time.perf_counter() - t0
    plot_learning_curve(res.history, OUT / "adis16405_learning_curve.png",
                        title="ADIS16405: GMWM(imu1) tuned on imu2-4, validation NLL on imu5-6")

    models = {"avlr": avlr, "gmwm": gm, "tuned": tuned}
    ev = {}
    for name in ("gmwm", "tuned", "avlr"):
        try:
            ev[name] = evaluate(traj, held_out, models[name], gnss, 160, SEEDS["test"], p0, (300.0, 360.0))
        except Exception as e:  # a diverging filter is a result too
            print(name, "failed:", e, flush=True)
            continue
        print(name, {k: v for k, v in ev[name].items() if k != "curves"}, flush=True)
    g, t = ev["gmwm"], ev["tuned"]
    better_nll = t["nll_all"] <= g["nll_all"] and t["nll_outage"] <= g["nll_outage"]
    better_cov = abs(t["coverage_outage"] - 0.7) <= abs(g["coverage_outage"] - 0.7)
    verdict = (f"held-out NLL tuned {t['nll_all']:.3f} (outage {t['nll_outage']:.3f}) vs GMWM {g['nll_all']:.3f} "
               f"({g['nll_outage']:.3f}): {'at least as good' if better_nll else 'WORSE'}; coverage in the outage "
               f"tuned {t['coverage_outage']:.3f} vs GMWM {g['coverage_outage']:.3f} (target 0.70): "
               f"{'at least as good' if better_cov else 'WORSE'}.")
    val_gm = run_losses(val_problem, gm, range(32), SEEDS["validation"], ["nll"], start=270.0).objective
    doc = dict(
        description=("Real noise: windows of the static ADIS16405 recordings (mean removed per recording) are added "
                     "to the noise-free IMU readings of the flight. GMWM and AVLR (automatic WN + RW) are fitted "
                     f"on recording 1 (gyro `{STRUCTURE['gyro']}`, accel `{STRUCTURE['accel']}` per axis, the "
                     "structures of configs/real_adis16405.yaml); the tuned filter starts from the GMWM fit and "
                     "learns all its parameters, each axis on its own."),
        sizes=SIZES, seeds=SEEDS, models={k: model_yaml(v) for k, v in models.items()}, evaluation=ev,
        verdict=verdict,
        training=(f"{len(res.history) - 1} iterations, best {res.best_iteration}, validation NLL (imu5-6) "
                  f"{res.history[0]['val_objective']:.3f} -> {res.best_objective:.3f} (GMWM: {val_gm:.3f}); "
                  f"{t_train:.0f} s including calibration"), run_seconds=round(time.perf_counter() - t0),
        history=[{k: h[k] for k in ("iteration", "val_objective", "train_objective", "grad_norm")}
                 for h in res.history], parameter_names=list(res.model.names),
    )
    save("adis16405", doc)
    print(verdict)


if __name__ == "__main__":
    main()
