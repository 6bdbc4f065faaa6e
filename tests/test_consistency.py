"""Statistical consistency: a filter given the true sensor model passes the NEES and coverage checks (paper IV-E,
IV-F) before, during and after a GNSS outage; a white-noise-only filter is flagged overconfident by both.

Per epoch, the average NEES lies inside its 95% chi-square bounds with probability 0.95 and the coverage inside
its binomial band with probability ~0.95 when the filter is consistent. Epochs are correlated in time (slow sensor
errors make a replicate's errors persist), so the number of epochs inside is not binomial: on a short flight a
handful of effectively independent stretches decide it. The short-flight test therefore checks what holds
exactly for any correlation in time: replicates are independent, and a consistent filter gives each replicate a
time-averaged NEES of expectation 6 and an in-region fraction of expectation 0.7, so their means over the
replicates are within a few standard errors (estimated from the replicates) of those values. The long real
flight is also held to the per-epoch criterion (>= 90% of the epochs inside the bands).
"""
import math

import numpy as np
import pytest
import torch
from scipy import stats

from torchins import metrics
from torchins.aiding import GNSS
from torchins.data import load_trajectory
from torchins.generators import fixed_wing_survey
from torchins.montecarlo import monte_carlo
from torchins.noise import ModelNoise
from torchins.options import RunOptions
from torchins.processes import AR1, WN
from torchins.statespace import ImuModel

FREQ = 100.0


def gauss_markov(tau: float, sd: float) -> AR1:
    """AR1 at the IMU rate with correlation time tau (s) and stationary standard deviation sd."""
    phi = math.exp(-1.0 / (tau * FREQ))
    return AR1(phi, sd * sd * (1 - phi * phi))


# MEMS-like: ~0.6 deg/s per-sample gyro noise at 100 Hz (ARW ~0.3 deg/sqrt(h)), bias instability ~10-20 deg/h;
# accelerometer ~1 mg per sample, ~0.5 mg bias instability.
GYRO = WN(1e-3**2) + gauss_markov(5.0, 5e-5) + gauss_markov(200.0, 1e-4)
ACCEL = WN(1e-2**2) + gauss_markov(100.0, 5e-3)
TRUE_MODEL = ImuModel(gyro=GYRO, accel=ACCEL)
WHITE_ONLY = ImuModel(gyro=WN(1e-3**2), accel=WN(1e-2**2))


def replicate_means(result, during, level=0.7):
    """Per replicate (N,): time-averaged NEES and fraction of epochs inside the `level` region, over all
    epochs and over the epochs `during` (E,) bool."""
    e = torch.cat([result.position_error, result.orientation_error], -1)
    q = torch.einsum("nei,neij,nej->ne", e, torch.linalg.inv(result.covariance), e).numpy()  # (N, E)
    inside = q <= stats.chi2.ppf(level, 6)
    return q.mean(1), inside.mean(1), q[:, during].mean(1), inside[:, during].mean(1)


def assert_mean(x, expected, what, z=5.0):
    """The mean of independent values x (N,) is within z standard errors of its expectation. 5, not 3: the
    per-replicate averages are right-skewed (a slow error persists over the whole flight), so the normal
    approximation of their mean is loose in its tails."""
    se = x.std(ddof=1) / np.sqrt(len(x))
    assert abs(x.mean() - expected) < z * se, f"{what}: mean {x.mean():.4g}, expected {expected} +- {z} x {se:.3g}"


def check(traj, outage, n_runs, seed, per_epoch: bool):
    truth = ModelNoise(gyro=GYRO, accel=ACCEL)
    gnss = GNSS(rate=1.0, sigma_h=1.0, sigma_v=2.0, outages=[outage])
    good = monte_carlo(traj, truth=truth, filter_model=TRUE_MODEL, aiding=gnss, n_runs=n_runs, seed=seed,
                       options=RunOptions(chunk_size=n_runs))
    during = (good.times.numpy() >= outage[0]) & (good.times.numpy() < outage[1])
    nees_all, cov_all, nees_out, cov_out = replicate_means(good, during)
    assert_mean(nees_all, 6.0, "time-averaged NEES")
    assert_mean(nees_out, 6.0, "time-averaged NEES in the outage")
    assert_mean(cov_all, 0.7, "fraction of epochs in the 70% region")
    assert_mean(cov_out, 0.7, "fraction of outage epochs in the 70% region")
    if per_epoch:
        nees, cov = metrics.average_nees(good, alpha=0.05), metrics.coverage(good, level=0.7)
        assert nees.fraction_inside >= 0.9, nees
        assert cov.fraction_inside >= 0.9, cov
        assert nees.inside[during].mean() >= 0.75 and cov.inside[during].mean() >= 0.75

    bad = monte_carlo(traj, truth=truth, filter_model=WHITE_ONLY, aiding=gnss, n_runs=n_runs, seed=seed,
                      options=RunOptions(chunk_size=n_runs))
    nees_b, cov_b = metrics.average_nees(bad, alpha=0.05), metrics.coverage(bad, level=0.7)
    assert nees_b.overconfident >= 0.5 and nees_b.fraction_inside < 0.5
    assert cov_b.overconfident >= 0.5 and cov_b.fraction_inside < 0.5
    # the mismatch shows most during the outage
    assert nees_b.mean[during].mean() > 2 * nees_b.upper


def test_consistency_on_a_survey_flight():
    traj = fixed_wing_survey(duration=60.0, freq=FREQ)
    check(traj, outage=(25.0, 45.0), n_runs=300, seed=3, per_epoch=False)


@pytest.mark.slow
def test_consistency_on_the_real_uav_flight(shared_data):
    """Smoothed 600 s real flight, 1 Hz GNSS with a 60 s outage, N = 500 (30 M replicate-steps per model)."""
    traj = load_trajectory(shared_data / "trajectories" / "uav_flight_600s.csv", smooth=True)
    assert traj.freq == pytest.approx(FREQ)
    check(traj, outage=(300.0, 360.0), n_runs=500, seed=7, per_epoch=True)
