"""The shared-gain (covariance-analysis) mode of `monte_carlo` on both backends, against the full EKF."""
import numpy as np
import torch

from torchins.aiding import GNSS
from torchins.generators import figure_eight
from torchins.montecarlo import monte_carlo
from torchins.noise import ModelNoise
from torchins.options import RunOptions
from torchins.processes import AR1, DR, QN, RC, RW, WN
from torchins.statespace import ImuModel

ARRAYS = ("position_error", "velocity_error", "orientation_error", "covariance", "sensor_states", "sensor_variances")
EVERY = ImuModel(gyro=[WN(1e-6) + AR1(0.995, 1e-10) + RW(1e-14), WN(1e-6) + QN(1e-9), WN(2e-6) + RC(1e-8)],
                 accel=[WN(1e-4) + AR1(0.99, 1e-7) + QN(1e-7), WN(1e-4) + DR(1e-7) + AR1(0.9, 1e-6), WN(3e-4)])


def _paired_nees(a, b):
    """Per replicate (N,): time-averaged NEES of results a and b (same replicates, same draws)."""
    out = []
    for r in (a, b):
        e = torch.cat([r.position_error, r.orientation_error], -1)
        out.append(torch.einsum("nei,neij,nej->ne", e, torch.linalg.inv(r.covariance), e).mean(1).numpy())
    return out


def test_shared_gain_equals_the_full_filter_on_a_noise_free_replicate(monkeypatch, backend):
    """With no IMU noise, no GNSS noise and no initial error a replicate is the reference itself: the shared-gain
    results equal the full EKF's (to rounding; the filter model's known drift makes the errors non-zero)."""
    from torchins.ekf import InitialError

    monkeypatch.setattr(GNSS, "noise", lambda self, seed, ids, index, dtype=torch.float64, device="cpu":
                        torch.zeros(len(ids), len(index), len(self.sigmas()), dtype=dtype))
    traj = figure_eight(duration=6.0, freq=100.0, altitude_amplitude=4.0)
    gnss = GNSS(rate=2.0, velocity=True, sigma_vel=0.05, baro=0.5, outages=[(2.0, 3.5)])
    zero = ImuModel(gyro=WN(0.0), accel=WN(0.0))
    kw = dict(truth=zero, filter_model=EVERY, aiding=gnss, n_runs=3, seed=4, output_rate=10.0,
              p0=InitialError(0.0, 0.0, 0.0))
    full = monte_carlo(traj, options=RunOptions(backend=backend), **kw)
    shared = monte_carlo(traj, options=RunOptions(backend=backend, shared_gain=True), **kw)
    for k in ARRAYS:
        x, y = getattr(full, k), getattr(shared, k)
        torch.testing.assert_close(y, x, rtol=1e-10, atol=1e-10 * float(x.abs().max()), msg=k)
    assert float(full.position_error.abs().max()) > 1e-5
    assert shared.metadata["config"]["shared_gain"] is True


def test_shared_gain_matches_the_full_filter_within_monte_carlo_error(backend):
    """On the same draws the shared-gain NEES and errors equal the full EKF's within their Monte-Carlo error,
    and every replicate reports the reference covariance."""
    traj = figure_eight(duration=40.0, freq=100.0, altitude_amplitude=4.0)
    gnss = GNSS(rate=1.0, outages=[(15.0, 30.0)])
    model = ImuModel(gyro=WN(1e-6) + AR1(0.9998, 1e-12), accel=WN(1e-4) + AR1(0.999, 1e-9))
    truth = ModelNoise(gyro=model.gyro, accel=model.accel)
    kw = dict(truth=truth, filter_model=model, aiding=gnss, n_runs=200, seed=21, output_rate=1.0)
    full = monte_carlo(traj, options=RunOptions(backend=backend), **kw)
    shared = monte_carlo(traj, options=RunOptions(backend=backend, shared_gain=True), **kw)
    assert torch.equal(shared.covariance, shared.covariance[:1].expand_as(shared.covariance))
    a, b = _paired_nees(full, shared)
    d = b - a  # paired: the Monte-Carlo error of the difference is far below that of either
    assert abs(d.mean()) < 4 * d.std(ddof=1) / np.sqrt(len(d)) + 1e-3 * a.mean()
    assert abs(a.mean() - 6) < 4 * a.std(ddof=1) / np.sqrt(len(a))
    # mean position error norm per epoch: the two differ far less than its sampling sd across replicates
    ea, eb = full.position_error.norm(dim=-1), shared.position_error.norm(dim=-1)
    se = ea.std(0) / np.sqrt(ea.shape[0])
    assert bool(((ea.mean(0) - eb.mean(0)).abs() < se).all())
