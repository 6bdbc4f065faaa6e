"""What a car's own aiding adds to GNSS in a tunnel: the non-holonomic constraint, an odometer, a heading fix and
zero-velocity updates at stops, each alone and all together, during a 60 s GNSS outage of the built-in drive.

The IMU is the built-in ADIS16405 model (GMWM fit of a real static recording), as truth and as the filter's
model (a true-model filter: what each aid is worth when everything is modelled right). Every case runs the same
replicates with the same IMU, GNSS and initial-error noise (common random numbers: the aids' noise has streams
of its own), so differences between cases are differences of the aiding, not of the draws.

    python experiments/car_aiding.py         # N = 100 runs per case, 240 s of drive, outage [150, 210) s
    python experiments/car_aiding.py --runs 8 --duration 120 --outage 60 90 --out /tmp/car   # a quick look

The outage holds one of the drive's stops (about 152-159 s), as a tunnel with a traffic light or a jam would.
"""
import argparse
import math
import pathlib
import sys
import time

import numpy as np
import torch

from torchins import generators, metrics, so3
from torchins.aiding import GNSS, aiding_from_config
from torchins.aiding.heading import wrap_angle, yaw
from torchins.ekf import InitialError
from torchins.montecarlo import monte_carlo
from torchins.noise import ModelNoise
from torchins.sensors import sensor_model

OUT = pathlib.Path(__file__).resolve().parent / "car_aiding"
FREQ = 100.0
# the aiding section of a scenario file, as a user would write it
AIDING = {
    "nhc": {"sigma": 0.1, "rate": 10},                                  # m/s, Hz
    "odometer": {"sigma": 0.05, "rate": 10},                            # m/s, Hz
    "heading": {"sigma_deg": 1.0, "rate": 1},                           # a magnetometer: it works in the tunnel
    "zupt": {"sigma": 0.01, "rate": 10, "speed_threshold": 0.05},       # m/s, Hz, m/s
}
CASES = [("GNSS only", ()), ("+ NHC", ("nhc",)), ("+ odometer", ("odometer",)), ("+ heading", ("heading",)),
         ("+ ZUPT", ("zupt",)), ("all", tuple(AIDING))]
Z95 = 1.959963984540054


def interval(x: np.ndarray) -> tuple:
    """Mean of independent values x (N,) and its 95% Monte-Carlo interval (normal approximation)."""
    m = float(x.mean())
    h = Z95 * float(x.std(ddof=1)) / math.sqrt(len(x)) if len(x) > 1 else float("nan")
    return m, m - h, m + h


def errors(result, traj) -> dict:
    """Per run and output epoch (N, E): horizontal position error norm (m), yaw error (rad, wrapped) and NEES."""
    out_epochs = np.rint((result.times.numpy() - float(traj.t[0])) * FREQ).astype(np.int64)
    R = traj.R[torch.as_tensor(out_epochs)].to(result.orientation_error.dtype)  # (E, 3, 3) true attitude
    R_hat = R @ so3.exp(-result.orientation_error)  # the error is Log(R_hat^T R)
    return dict(horizontal=torch.linalg.vector_norm(result.position_error[..., :2], dim=-1).numpy(),
                yaw=wrap_angle(yaw(R_hat) - yaw(R)).numpy(), nees=metrics.nees(result).numpy())


def summarise(name: str, result, traj, outage) -> dict:
    t = result.times.numpy()
    during = (t >= outage[0]) & (t < outage[1])
    e = errors(result, traj)
    last = np.flatnonzero(during)[-1]
    nees_all = metrics.average_nees(result, alpha=0.05)
    return dict(name=name, t=t, during=during,
                horizontal=interval(e["horizontal"][:, during].mean(1)),
                horizontal_end=interval(e["horizontal"][:, last]),
                yaw=interval(np.degrees(np.abs(e["yaw"][:, during])).mean(1)),
                nees=interval(e["nees"][:, during].mean(1)), nees_inside=nees_all.fraction_inside,
                coverage_inside=metrics.coverage(result, level=0.7).fraction_inside,
                curve_h=e["horizontal"].mean(0), curve_yaw=np.degrees(np.sqrt((e["yaw"] ** 2).mean(0))))


def fmt(iv, digits=2) -> str:
    return f"{iv[0]:.{digits}f} [{iv[1]:.{digits}f}, {iv[2]:.{digits}f}]"


def table(rows: list, args, seconds: float, n_states: int) -> str:
    lines = [
        "# Car aiding in a tunnel",
        "",
        f"Built-in `car_drive` ({args.duration:g} s at {FREQ:g} Hz), GNSS 1 Hz (sigma 1.5 m horizontal, 3 m "
        f"vertical) with an outage [{args.outage[0]:g}, {args.outage[1]:g}) s; IMU: the built-in ADIS16405 model "
        f"as truth and filter model ({n_states} error states); initial error 1.5 m, 0.1 m/s, 0.01 rad; "
        f"N = {args.runs} runs per case, seed {args.seed}, the same draws in every case. Aiding (the `aiding:` "
        f"section): `{AIDING}`. Written by `experiments/car_aiding.py` in {seconds:.0f} s.",
        "",
        "Means over the runs of each run's average over the outage epochs, with 95% Monte-Carlo intervals; the NEES "
        "of [position, attitude] has expectation 6 for a consistent filter. The last two columns: share of all "
        "output epochs whose average NEES is inside its 95% chi-square bounds and whose 70% coverage is inside "
        "its binomial band.",
        "",
        "| aiding | horizontal error in outage (m) | at its end (m) | yaw error in outage (deg) | NEES in outage "
        "| NEES inside | coverage inside |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(f"| {r['name']} | {fmt(r['horizontal'])} | {fmt(r['horizontal_end'])} | {fmt(r['yaw'], 3)} "
                     f"| {fmt(r['nees'])} | {r['nees_inside']:.2f} | {r['coverage_inside']:.2f} |")
    return "\n".join(lines) + "\n"


def figure(rows: list, outage, path: pathlib.Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(2, 1, figsize=(8.0, 6.5), sharex=True)
    for r in rows:
        a.semilogy(r["t"], r["curve_h"], lw=1.4, label=r["name"])
        b.semilogy(r["t"], r["curve_yaw"], lw=1.4, label=r["name"])
    for ax in (a, b):
        ax.axvspan(*outage, color="0.9", lw=0)
        ax.grid(True, which="both", alpha=0.3)
    lo, hi = outage[0] - 40.0, min(outage[1] + 60.0, rows[0]["t"][-1])
    a.set_xlim(lo, hi)
    a.set_ylabel("mean horizontal error (m)")
    b.set_ylabel("RMS yaw error (deg)")
    b.set_xlabel("time (s); GNSS outage shaded")
    a.legend(fontsize=8, ncol=3)
    a.set_title("Car drive, ADIS16405 model: what each aid adds in a GNSS outage")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=100)
    ap.add_argument("--duration", type=float, default=240.0, help="s of the built-in car drive")
    ap.add_argument("--outage", type=float, nargs=2, default=(150.0, 210.0), help="GNSS outage window (s)")
    ap.add_argument("--seed", type=int, default=2024)
    ap.add_argument("--out", type=pathlib.Path, default=OUT)
    args = ap.parse_args(argv)

    traj = generators.car_drive(duration=args.duration, freq=FREQ)
    model = sensor_model("adis16405", freq=FREQ)
    truth = ModelNoise(gyro=model.gyro, accel=model.accel)
    gnss = GNSS(rate=1.0, sigma_h=1.5, sigma_v=3.0, outages=[tuple(args.outage)])
    start = time.time()
    rows, n_states = [], 0
    for name, kinds in CASES:
        aiding = [gnss] + aiding_from_config({k: AIDING[k] for k in kinds}, "car_aiding")
        t0 = time.time()
        res = monte_carlo(traj, truth=truth, filter_model=model, aiding=aiding, n_runs=args.runs, seed=args.seed,
                          p0=InitialError(position=1.5, velocity=0.1, attitude=0.01))
        n_states = len(res.state_labels)
        rows.append(summarise(name, res, traj, args.outage))
        print(f"{name}: {time.time() - t0:.0f} s, horizontal error in the outage {fmt(rows[-1]['horizontal'])} m",
              flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.md").write_text(table(rows, args, time.time() - start, n_states))
    figure(rows, args.outage, args.out / "car_aiding.png")
    print(f"wrote {args.out / 'results.md'} and {args.out / 'car_aiding.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
