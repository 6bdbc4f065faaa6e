"""The batched filter against the independent one-replicate NumPy implementation, on the same inputs."""
import numpy as np
import pytest
from oracle import DenseModel, oracle_monte_carlo

from torchins.aiding import GNSS
from torchins.generators import figure_eight
from torchins.montecarlo import monte_carlo
from torchins.noise import ModelNoise
from torchins.options import RunOptions
from torchins.processes import AR1, DR, QN, RC, RW, WN
from torchins.statespace import ImuModel

ARRAYS = ("position_error", "velocity_error", "orientation_error", "covariance", "sensor_states", "sensor_variances")


def assert_agree(a, b, rtol=1e-8):
    for k in ARRAYS:
        x, y = getattr(a, k).numpy(), getattr(b, k).numpy()
        assert x.shape == y.shape, k
        scale = np.abs(y).max() if y.size else 0.0
        np.testing.assert_allclose(x, y, rtol=rtol, atol=rtol * scale, err_msg=k)


@pytest.mark.parametrize("case", ["every process", "white noise only"])
def test_batched_filter_equals_the_oracle(case, backend):
    traj = figure_eight(duration=8.0, freq=100.0, altitude_amplitude=4.0)
    if case == "every process":
        model = ImuModel(gyro=[WN(1e-6) + AR1(0.995, 1e-10) + RW(1e-14), WN(1e-6) + QN(1e-9), WN(2e-6) + RC(1e-8)],
                         accel=[WN(1e-4) + AR1(0.99, 1e-7) + QN(1e-7), WN(1e-4) + DR(1e-7) + AR1(0.9, 1e-6), WN(3e-4)])
        gnss = GNSS(rate=5.0, velocity=True, sigma_vel=0.05, baro=0.5, outages=[(3.0, 5.5)])
        truth = ModelNoise(gyro=model.gyro, accel=model.accel)
    else:
        model = ImuModel(gyro=WN(1e-6), accel=WN(1e-4))
        gnss = GNSS(rate=1.0, outages=[(2.0, 4.0)])
        truth = ModelNoise(gyro=WN(1e-6) + AR1(0.999, 1e-9), accel=WN(1e-4) + AR1(0.99, 1e-6))
    kw = dict(n_runs=3, seed=5, output_rate=2.0)
    batched = monte_carlo(traj, truth=truth, filter_model=model, aiding=gnss,
                          options=RunOptions(chunk_size=2, backend=backend), **kw)
    ref = oracle_monte_carlo(traj, truth, model, gnss, **kw)
    assert_agree(batched, ref)
    assert float(batched.position_error.abs().max()) > 1e-3  # errors are not trivially zero


def test_dense_model_of_a_sum():
    m = DenseModel(ImuModel(gyro=WN(2.0) + AR1(0.5, 3.0) + QN(4.0), accel=RW(5.0)))
    assert m.S == 3 * 2 + 3
    np.testing.assert_allclose(np.diag(m.Phi)[:2], [0.5, 0.0])
    np.testing.assert_allclose(np.diag(m.W)[:6], [6.0, 6.0, 6.0, 0.0, 0.0, 0.0])  # WN + QN white parts
    np.testing.assert_allclose(m.W[0, 6:8], [0.0, 4.0])  # QN innovation is the white part of its sample
    np.testing.assert_allclose(np.diag(m.P0s)[:2], [3.0 / 0.75, 4.0])
    np.testing.assert_allclose(m.C[:, :2], [[1, -1], [0, 0], [0, 0], [0, 0], [0, 0], [0, 0]])
