"""Initial-condition conventions: the truth's Gauss-Markov start, the filter's initial sensor variances and a zero
navigation P0; every backend runs P0 = 0 without NaN, and a filter given the true model is consistent under each
convention (a replicate's time-averaged NEES has expectation 6 and its in-region fraction 0.7 for any correlation
in time, so their means over independent replicates lie within a few standard errors of those values)."""
import math

import numpy as np
import pytest
import torch
from scipy import stats

from torchins import metrics
from torchins.aiding import GNSS
from torchins.conventions import check_sensor_rule, initial_sensor_covariance
from torchins.ekf import InitialError
from torchins.errors import TorchinsError
from torchins.generators import figure_eight
from torchins.montecarlo import monte_carlo
from torchins.noise import ModelNoise
from torchins.options import RunOptions
from torchins.processes import AR1, RC, RW, WN, SensorModel
from torchins.statespace import ImuModel, build_state_space

FREQ = 100.0
GYRO = WN(1e-6) + AR1(math.exp(-1 / (20 * FREQ)), 1e-9 * (1 - math.exp(-2 / (20 * FREQ)))) + RW(1e-15)
ACCEL = WN(1e-4) + AR1(math.exp(-1 / (50 * FREQ)), 1e-6 * (1 - math.exp(-2 / (50 * FREQ))))
TRUE = ImuModel(gyro=GYRO, accel=ACCEL)
CONVENTIONS = {  # truth start, filter sensor rule, initial navigation sigmas
    "realistic": ("stationary", "stationary", InitialError()),
    "paper": ("zero", "zero", InitialError(0.0, 0.0, 0.0)),
}


def _run(start, sensors, p0, n_runs=200, seed=7, **kw):
    traj = figure_eight(duration=90, freq=FREQ)
    return monte_carlo(traj, truth=ModelNoise(TRUE.gyro, TRUE.accel, start=start), filter_model=TRUE,
                       aiding=GNSS(outages=[(40, 60)]), n_runs=n_runs, seed=seed, p0=p0, sensor_p0=sensors,
                       options=RunOptions(**kw))


def _assert_mean(x, expected, what, z=5.0):
    se = x.std(ddof=1) / np.sqrt(len(x))
    assert abs(x.mean() - expected) < z * se, f"{what}: mean {x.mean():.4g}, expected {expected} +- {z} x {se:.3g}"


@pytest.mark.parametrize("name", list(CONVENTIONS))
def test_true_model_filter_is_consistent_under_each_convention(name, backend):
    start, sensors, p0 = CONVENTIONS[name]
    res = _run(start, sensors, p0, backend=backend)
    q = metrics.nees(res).numpy()[:, 1:]  # epoch 0: exact start under `paper` (NEES 0 of a singular P0)
    assert np.isfinite(q).all()
    _assert_mean(q.mean(1), 6.0, f"{name}: time-averaged NEES")
    _assert_mean((q <= stats.chi2.ppf(0.7, 6)).mean(1), 0.7, f"{name}: 70% coverage")


@pytest.mark.parametrize("shared_gain", [False, True])
def test_zero_initial_covariance_runs_in_every_backend_without_nan(backend, shared_gain):
    res = _run("zero", "zero", InitialError(0.0, 0.0, 0.0), n_runs=16, backend=backend, shared_gain=shared_gain)
    assert torch.isfinite(res.covariance).all() and torch.isfinite(res.position_error).all()
    assert float(res.position_error[:, 0].abs().max()) == 0.0  # the filter starts at the true state
    assert float(res.covariance[:, 0].abs().max()) == 0.0
    assert float(res.covariance[:, 1].diagonal(dim1=-2, dim2=-1).min()) > 0  # and learns uncertainty at once
    q = metrics.nees(res)
    assert torch.isfinite(q).all() and float(q[:, 0].abs().max()) == 0.0
    nees = metrics.average_nees(res)
    cov = metrics.coverage(res)
    assert np.isfinite(nees.mean).all() and np.isfinite(cov.coverage).all()


def test_backends_agree_with_a_zero_initial_covariance():
    from torchins.native import unavailable

    if unavailable():
        pytest.skip(f"native kernels unavailable: {unavailable()}")
    a = _run("zero", "zero", InitialError(0.0, 0.0, 0.0), n_runs=8, backend="native")
    b = _run("zero", "zero", InitialError(0.0, 0.0, 0.0), n_runs=8, backend="torch")
    for k in ("position_error", "orientation_error", "covariance"):  # rounding, relative to each array's scale
        x, y = getattr(a, k), getattr(b, k)
        torch.testing.assert_close(x, y, rtol=1e-9, atol=1e-9 * float(y.abs().max()), msg=k)


def test_zero_start_truth_begins_with_one_innovation():
    """x_0 = e_0 under `zero` (variance sigma2), the stationary variance under `stationary`: chi-square bounds on
    the sample variance of the first sample over 4000 replicates (one axis)."""
    phi, s2 = 0.999, 1e-6
    model = SensorModel(AR1(phi, s2))
    n = 4000
    for start, var in (("zero", s2), ("stationary", s2 / (1 - phi**2))):
        src = ModelNoise(model, WN(0.0), start=start)
        g, _ = src.open(list(range(n)), seed=3, n_samples=1).next(1)
        x = g[:, 0, 0].numpy()
        stat = (x**2).sum() / var  # chi-square with n degrees of freedom (mean zero)
        lo, hi = stats.chi2.ppf([1e-4, 1 - 1e-4], n)
        assert lo < stat < hi, f"{start}: first-sample variance {x.var():.3g}, expected {var:.3g}"


def test_sensor_rules_set_the_initial_variances():
    ss = build_state_space(ImuModel(gyro=WN(1e-6) + AR1(0.99, 1e-8) + RW(1e-12) + RC(4e-6), accel=ACCEL))
    labels = list(ss.labels)
    kind = [lab.rsplit(".", 1)[1].split("[")[0] for lab in labels]
    zero = initial_sensor_covariance(ss, "zero").p0
    for j, k in enumerate(kind):
        expected = ss.p0[j] if k == "RC" else 0.0  # a random constant is drawn whatever the start
        assert float(zero[j]) == pytest.approx(float(expected))
    assert initial_sensor_covariance(ss, "stationary") is ss
    custom = initial_sensor_covariance(ss, {"gyro": {"RW": 2.5e-9, "AR1": "zero"}}).p0
    for j, (lab, k) in enumerate(zip(labels, kind)):
        if lab.startswith("gyro") and k == "RW":
            assert float(custom[j]) == 2.5e-9
        elif lab.startswith("gyro") and k == "AR1":
            assert float(custom[j]) == 0.0
        else:
            assert float(custom[j]) == float(ss.p0[j])


@pytest.mark.parametrize("rule, msg", [
    ("none", "expected stationary, zero"),
    ({"mag": "zero"}, "keys gyro and/or accel"),
    ({"gyro": {"GM": 1.0}}, "keys among AR1"),
    ({"gyro": {"AR1": -1.0}}, "a variance >= 0"),
    ({"accel": {"RW": float("nan")}}, "a variance >= 0"),
])
def test_bad_sensor_rules_are_refused_naming_the_key(rule, msg):
    with pytest.raises(TorchinsError, match=msg):
        check_sensor_rule(rule, "initial.sensors")
