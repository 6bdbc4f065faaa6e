"""A filter given the true sensor model stays consistent with each car aid (NHC, odometer, heading, ZUPT) beside
GNSS on the built-in car drive, through a GNSS outage that holds a stop, and each aid does what it is for.

Checks, with bounds from the statistics (see test_consistency for why per-replicate time averages):
- per replicate, the time-averaged NEES (expectation 6) and the share of epochs in the 70% region (expectation
  0.7): their means over the independent replicates within 5 standard errors;
- at the outage's last epoch and the final epoch, the average NEES over the runs inside its two-sided chi-square
  bounds chi2_{6N}(a/2)/N, chi2_{6N}(1-a/2)/N and the 70% coverage inside its binomial band
  0.7 +- z sqrt(0.21/N), at a = 1e-3 (z = 3.29), so that the 16 such checks pass together with probability ~0.98;
- against GNSS alone with the same draws (common random numbers), the error the aid is for is smaller: the mean
  paired difference of the replicates' outage averages is below zero by more than 3 standard errors.
"""
import math

import numpy as np
import pytest
import torch
from scipy import stats
from test_consistency import ACCEL, GYRO, TRUE_MODEL, assert_mean, replicate_means

from torchins import generators, metrics
from torchins.aiding import GNSS, Heading, NonHolonomic, Odometer, ZeroVelocity
from torchins.montecarlo import monte_carlo
from torchins.noise import ModelNoise
from torchins.options import RunOptions

N_RUNS, SEED = 100, 11
OUTAGE = (50.0, 85.0)  # s: the drive's second stop, about 75-83 s, lies in it
ALPHA = 1e-3


@pytest.fixture(scope="module")
def drive():
    return generators.car_drive(duration=90.0)


def run(traj, extra):
    gnss = GNSS(rate=1.0, sigma_h=1.0, sigma_v=2.0, outages=[OUTAGE])
    return monte_carlo(traj, truth=ModelNoise(gyro=GYRO, accel=ACCEL), filter_model=TRUE_MODEL,
                       aiding=[gnss] + extra, n_runs=N_RUNS, seed=SEED, options=RunOptions(chunk_size=N_RUNS))


@pytest.fixture(scope="module")
def gnss_only(drive):
    return run(drive, [])


def outage_mean(result, x):
    """Per replicate (N,): the mean over the outage's output epochs of x (N, E)."""
    t = result.times.numpy()
    return x[:, (t >= OUTAGE[0]) & (t < OUTAGE[1])].mean(1)


def stop_mean(result, x):
    """Per replicate (N,): the mean over the output epochs of the stop in the outage of x (N, E)."""
    t = result.times.numpy()
    return x[:, (t >= 76.0) & (t < OUTAGE[1]) & (t < 82.0)].mean(1)


# what each aid is for: (its error, per replicate (N,), from a result)
def horizontal(r):
    return outage_mean(r, r.position_error[..., :2].norm(dim=-1).numpy())


def yaw_like(r):  # the body z component: the car's pitch is at most 3% of grade, so this is yaw to ~0.1%
    return outage_mean(r, r.orientation_error[..., 2].abs().numpy())


def stop_velocity(r):
    return stop_mean(r, r.velocity_error.norm(dim=-1).numpy())


AIDS = [(NonHolonomic(sigma_lateral=0.1, sigma_vertical=0.1, rate=10.0), horizontal),
        (Odometer(sigma=0.05, rate=10.0), horizontal),
        (Heading(sigma=math.radians(1.0), rate=1.0), yaw_like),
        (ZeroVelocity(sigma=0.01, rate=10.0, speed_threshold=0.05), stop_velocity)]


@pytest.mark.slow
@pytest.mark.parametrize("aid, target", AIDS, ids=[type(a).__name__ for a, _ in AIDS])
def test_true_model_filter_is_consistent_with_car_aiding(drive, gnss_only, aid, target):
    res = run(drive, [aid])
    assert res.metadata["config"]["backend"] == "torch"
    t = res.times.numpy()
    during = (t >= OUTAGE[0]) & (t < OUTAGE[1])
    nees_all, cov_all, nees_out, cov_out = replicate_means(res, during)
    assert_mean(nees_all, 6.0, "time-averaged NEES")
    assert_mean(nees_out, 6.0, "time-averaged NEES in the outage")
    assert_mean(cov_all, 0.7, "fraction of epochs in the 70% region")
    assert_mean(cov_out, 0.7, "fraction of outage epochs in the 70% region")

    q = metrics.nees(res).numpy()  # (N, E)
    lo, hi = stats.chi2.ppf(ALPHA / 2, 6 * N_RUNS) / N_RUNS, stats.chi2.ppf(1 - ALPHA / 2, 6 * N_RUNS) / N_RUNS
    half = stats.norm.ppf(1 - ALPHA / 2) * math.sqrt(0.7 * 0.3 / N_RUNS)
    for e in (np.flatnonzero(during)[-1], len(t) - 1):
        m = q[:, e].mean()
        assert lo <= m <= hi, f"t = {t[e]:g} s: average NEES {m:.3f} not in [{lo:.3f}, {hi:.3f}]"
        c = float((q[:, e] <= stats.chi2.ppf(0.7, 6)).mean())
        assert abs(c - 0.7) <= half, f"t = {t[e]:g} s: coverage {c:.3f} not in 0.7 +- {half:.3f}"

    d = target(res) - target(gnss_only)  # paired: the same draws
    se = d.std(ddof=1) / math.sqrt(len(d))
    assert d.mean() < -3 * se, f"{type(aid).__name__} does not reduce its error: {d.mean():.3g} +- {se:.3g}"


def test_plans_of_the_car_aids_hold_their_epochs(drive):
    """Sanity of the set-up above: the stop lies in the outage and the ZUPT plan covers it."""
    from torchins.problem import build_problem

    pb = build_problem(drive, aiding=[GNSS(outages=[OUTAGE]), ZeroVelocity()])
    t_zupt = pb.reference.t[pb.plans[1].epochs]
    assert np.any((t_zupt >= 76.0) & (t_zupt < 82.0)) and np.all(torch.isfinite(pb.truths[1]).numpy())
