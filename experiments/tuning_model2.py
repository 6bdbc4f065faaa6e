"""Paper Model 2 instance (WN + 2 AR1 gyro with a flat WV region): tune a WN + 2*AR1 filter model, starting from
the AVLR fit, by the Gaussian NLL of the navigation errors back-propagated through the EKF; compare held-out
orientation error and coverage in a 60 s GNSS outage with the true-model, AVLR and GMWM filters.

    python experiments/tuning_model2.py          (about 7 minutes on one CPU core)

Writes experiments/tuning/model2.json, model2_learning_curve.png and (re)writes experiments/tuning/results.md.
"""
from __future__ import annotations

import json
import sys
import time

import torch
from tuning_common import OUT, evaluate, save

from torchins.aiding import GNSS
from torchins.calibration import allan_variance, avlr_auto, gmwm, wavelet_variance
from torchins.data import load_trajectory
from torchins.ekf import InitialError
from torchins.processes import AR1, WN, Sum
from torchins.statespace import ImuModel
from torchins.tuning import LearnableModel, TuningProblem, model_yaml, plot_learning_curve, project, train

FREQ = 100.0
TAU1, TAU2, VAR, WN_SIGMA2 = 8.11, 81.1, 5e-9, 1e-8  # configs/paper_model2.yaml, instance 7 of 12 (tau_c1 = 8.11 s)
ACCEL = "WN(sigma2=2.5e-9)"
SIZES = dict(flight="uav_flight_600s (smoothed), t = 240..360 s", outage="300..360 s", gnss="1 Hz, sigma 1 m / 2 m",
             calibration_recording="10800 s at 100 Hz", train_runs="64 fresh replicates per iteration",
             val_runs=32, test_runs=160, loss="nll from t = 270 s (burn-in 240..270 s without gradient)",
             iterations="16 (patience 6)", lr="Adam 0.5, x0.92 per iteration", checkpoint="200 samples")
SEEDS = dict(calibration=11, train=1001, validation=2002, test=3003)


def main():
    torch.set_num_threads(1)
    t_start = time.perf_counter()
    gyro_truth = Sum([WN(sigma2=WN_SIGMA2), AR1.from_tau_variance(TAU1, VAR, FREQ), AR1.from_tau_variance(TAU2, VAR, FREQ)])
    truth = ImuModel(gyro=gyro_truth, accel=ACCEL)
    x = gyro_truth.sample(3, 1_080_000, seed=SEEDS["calibration"], tag="calibration")  # (3, T) rad/s, 3 h static
    av, wv = allan_variance(x, FREQ), wavelet_variance(x, FREQ)
    avlr = ImuModel(gyro=[avlr_auto(av[i]).model for i in range(3)], accel=ACCEL)
    gm = ImuModel(gyro=list(gmwm(wv, "WN + 2*AR1", seed=SEEDS["calibration"]).models), accel=ACCEL)
    start = project(avlr, ("WN + 2*AR1", ACCEL))

    traj = load_trajectory("uav_flight_600s", smooth=True).segment(240.0, 360.0)
    gnss = GNSS(rate=1.0, sigma_h=1.0, sigma_v=2.0, outages=[(300.0, 360.0)])
    p0 = InitialError(position=1.0, velocity=0.1, attitude=0.01)
    problem = TuningProblem(traj, gnss, truth, p0=p0)
    cached = OUT / "model2.json"
    if "--eval-only" in sys.argv and cached.exists():  # reuse the training of a previous run
        prev = json.loads(cached.read_text())
        tuned = ImuModel(**prev["models"]["tuned"])
        history, names, training = prev["history"], prev["parameter_names"], prev["training"]
    else:
        # AVLR's white-noise level is reliable (short scales); what it misses is the flat region: learn the AR1s
        model = LearnableModel(start, learn=["gyro.*.AR1[*"], tie_axes=True)
        res = train(model, problem, ["nll"], train_runs=64, val_runs=32, train_seed=SEEDS["train"],
                    val_seed=SEEDS["validation"], iterations=16, lr=0.5, lr_decay=0.92, patience=6, start=270.0,
                    checkpoint=200, resample=True, progress=True)
        tuned = res.model.export()
        history = [{k: h[k] for k in ("iteration", "val_objective", "train_objective", "grad_norm", "theta")}
                   for h in res.history]
        names = list(res.model.names)
        training = (f"{len(res.history) - 1} iterations, best {res.best_iteration}, validation NLL "
                    f"{res.history[0]['val_objective']:.3f} -> {res.best_objective:.3f} nats per epoch "
                    f"(true model: {ev_val(problem, truth):.3f}); {time.perf_counter() - t_start:.0f} s including "
                    "calibration")
        OUT.mkdir(parents=True, exist_ok=True)
        cached.write_text(json.dumps(dict(models={"tuned": model_yaml(tuned)}, history=history,
                                          parameter_names=names, training=training), indent=1))
    plot_learning_curve(history, OUT / "model2_learning_curve.png",
                        title="Model 2 instance: WN + 2*AR1 from AVLR, validation NLL")

    models = {"truth": truth, "avlr": avlr, "gmwm": gm, "start": start, "tuned": tuned}
    ev = {}
    for name in ("truth", "avlr", "gmwm", "tuned"):
        ev[name] = evaluate(traj, truth, models[name], gnss, 160, SEEDS["test"], p0, (300.0, 360.0))
        print(name, {k: v for k, v in ev[name].items() if k != "curves"}, flush=True)
    ratio = ev["tuned"]["orientation_mean_outage"] / ev["truth"]["orientation_mean_outage"]
    lo, hi = ev["truth"]["band"]
    inside = lo <= ev["tuned"]["coverage_outage"] <= hi
    avlr_out = not (lo <= ev["avlr"]["coverage_outage"] <= hi)
    verdict = (f"tuned / true-model orientation error in the outage = {ratio:.3f} (target <= 1.05: "
               f"{'met' if ratio <= 1.05 else 'NOT met'}); tuned coverage in the outage "
               f"{ev['tuned']['coverage_outage']:.3f} {'inside' if inside else 'OUTSIDE'} the band "
               f"[{lo:.3f}, {hi:.3f}], AVLR's {ev['avlr']['coverage_outage']:.3f} "
               f"{'outside' if avlr_out else 'inside'} it; GMWM ratio "
               f"{ev['gmwm']['orientation_mean_outage'] / ev['truth']['orientation_mean_outage']:.3f}.")
    doc = dict(
        description=(f"Truth (per sample at 100 Hz): gyro `{gyro_truth!r}` (WN sigma2 = 1e-8, two "
                     f"Gauss-Markov processes of variance {VAR:g} rad^2/s^2 with tau_c = {TAU1} s and {TAU2} s: the "
                     "instance tau_c1 = 8.11 s of configs/paper_model2.yaml, whose WV has the flat region), accel "
                     f"`{ACCEL}` (all filters use it). AVLR: automatic WN + RW regions on a 3 h static recording "
                     "sampled from the truth; GMWM: WN + 2*AR1 on its Haar WV. The tuned filter starts from the AVLR "
                     "model projected onto WN + 2*AR1 (`torchins.tuning.project`) and learns phi and the stationary "
                     "variance of the two gyro AR1s (4 parameters, axes tied; the white noise stays at AVLR's value, "
                     "which short scales determine well) by Adam on the validation-monitored NLL."),
        sizes=SIZES, seeds=SEEDS, models={k: model_yaml(v) for k, v in models.items()},
        evaluation=ev, verdict=verdict,
        training=training, run_seconds=round(time.perf_counter() - t_start),
        history=history, parameter_names=names,
    )
    save("model2", doc)
    print(verdict)


def ev_val(problem, model) -> float:
    """Validation NLL of a fixed model (same replicates and window as the training's validation)."""
    from torchins.tuning import run_losses

    return run_losses(problem, model, range(32), SEEDS["validation"], ["nll"], start=270.0).objective


if __name__ == "__main__":
    main()
