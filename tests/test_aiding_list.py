"""Several aiding sources in one run: sequential updates in list order, each source with its own plan, on every
filter (torch, shared-gain, native), and a state-dependent measurement through the autodiff Jacobian."""
import numpy as np
import pytest
import torch
from body_velocity import BodyVelocity
from oracle import oracle_monte_carlo

from torchins import so3
from torchins.aiding import GNSS, Measurement, MeasurementPlan
from torchins.ekf import InitialError
from torchins.errors import TorchinsError
from torchins.generators import figure_eight
from torchins.montecarlo import monte_carlo
from torchins.native import LANES
from torchins.noise import ModelNoise
from torchins.options import RunOptions
from torchins.processes import AR1, DR, RW, WN
from torchins.rng import NormalStream
from torchins.statespace import ImuModel

ARRAYS = ("position_error", "velocity_error", "orientation_error", "covariance", "sensor_states", "sensor_variances")
MODEL = ImuModel(gyro=WN(1e-6) + AR1(0.995, 1e-10) + RW(1e-14), accel=WN(1e-4) + AR1(0.99, 1e-7))


class VelocityFix(Measurement):
    """NED velocity (m/s) on the fix epochs of `receiver` (rate, outages), as its own source. Its noise is the
    receiver's velocity stream, so that beside GNSS position fixes at the same epochs it is
    GNSS(velocity=True) split into two updates."""

    name = "velocity-fix"
    constant_jacobian = True

    def __init__(self, receiver: GNSS):
        self.receiver = receiver

    def rows(self):
        return ("vn", "ve", "vd")

    def sigmas(self):
        return (self.receiver.sigma_vel,) * 3

    def plan(self, reference):
        p = self.receiver.plan(reference)
        return MeasurementPlan(epochs=p.epochs, index=p.index, rows=self.rows())

    def truth(self, reference, epochs):
        return reference.v[torch.as_tensor(epochs)]

    def h(self, p, v, R):
        return v

    def native_rows(self):
        return self.rows()

    def noise(self, seed, ids, index, dtype=torch.float64, device="cpu"):
        index = np.asarray(index, dtype=np.int64)
        if not len(index):
            return torch.zeros(len(ids), 0, 3, dtype=dtype, device=device)
        z = NormalStream(seed, "aiding/gnss-velocity", 3, block=256).normal(ids, int(index[0]),
                                                                            int(index[-1] - index[0]) + 1, dtype)
        return z[:, torch.as_tensor(index - index[0])] * self.receiver.sigma_vel


def _close(a, b, rtol):
    for k in ARRAYS:
        x, y = getattr(a, k), getattr(b, k)
        torch.testing.assert_close(y, x, rtol=rtol, atol=rtol * float(x.abs().max()), msg=k)


@pytest.fixture(scope="module")
def traj():
    return figure_eight(duration=6.0, freq=100.0, altitude_amplitude=4.0)


@pytest.mark.parametrize("shared_gain", [False, True])
def test_sequential_updates_match_the_joint_one(traj, backend, shared_gain):
    """GNSS position then VelocityFix at the same epochs, one after the other, against GNSS(velocity=True) in one
    update, on the same draws. For independent noises and a linear h the two are the same Kalman update; here they
    differ only through the attitude feedback, R Exp(dtheta_1) Exp(dtheta_2) against R Exp(dtheta_1 + dtheta_2),
    a difference of second order in the corrections (|dtheta| <~ the 0.01 rad initial attitude sigma), so the
    outputs agree to about 1e-2 of their largest value (the covariance, which sees the attitude only through F, far
    closer); a source left out or applied twice would differ at order 1."""
    joint = GNSS(rate=2.0, velocity=True, sigma_vel=0.05, outages=[(2.0, 3.5)])
    position = GNSS(rate=2.0, outages=[(2.0, 3.5)])
    truth = ModelNoise(gyro=MODEL.gyro, accel=MODEL.accel)
    kw = dict(truth=truth, filter_model=MODEL, n_runs=LANES + 2, seed=5, output_rate=10.0)
    torch_ = RunOptions(backend="torch", shared_gain=shared_gain)
    a = monte_carlo(traj, aiding=joint, options=torch_, **kw)
    b = monte_carlo(traj, aiding=[position, VelocityFix(joint)], options=dict(backend=backend, shared_gain=shared_gain),
                    **kw)
    assert b.metadata["config"]["backend"] == backend
    for k in ARRAYS:
        x, y = getattr(a, k), getattr(b, k)
        torch.testing.assert_close(y, x, rtol=0, atol=1e-2 * float(x.abs().max()), msg=k)
    gnss_only = monte_carlo(traj, aiding=position, options=torch_, **kw)
    assert float((gnss_only.velocity_error - a.velocity_error).abs().max()) > 0.1 * float(a.velocity_error.abs().max())


@pytest.mark.parametrize("shared_gain", [False, True])
def test_sources_at_different_rates_on_the_compiled_filter(traj, shared_gain):
    """A 5 Hz velocity source applied before 1 Hz GNSS fixes (list order), with an outage of only the GNSS: the
    compiled filter, which splits its chunks at the second source's epochs, equals the torch filter."""
    from torchins.native import unavailable

    if unavailable():
        pytest.skip(f"native kernels unavailable: {unavailable()}")
    vel = VelocityFix(GNSS(rate=5.0, sigma_vel=0.2))
    aiding = [vel, GNSS(rate=1.0, baro=0.5, outages=[(1.5, 4.2)])]
    truth = ModelNoise(gyro=MODEL.gyro, accel=MODEL.accel)
    kw = dict(truth=truth, filter_model=MODEL, n_runs=LANES + 3, seed=9, output_rate=20.0)
    native = RunOptions(backend="native", shared_gain=shared_gain, time_chunk=70)
    ours = monte_carlo(traj, aiding=aiding, options=native, **kw)
    ref = monte_carlo(traj, aiding=aiding, options=dict(backend="torch", shared_gain=shared_gain, time_chunk=70), **kw)
    _close(ref, ours, 1e-9)
    # in another order the updates at the common epochs differ
    other = monte_carlo(traj, aiding=aiding[::-1], options=native, **kw)
    assert float((other.position_error - ours.position_error).abs().max()) > 1e-12


def test_sequential_updates_equal_the_oracle(traj, backend):
    """Velocity at 5 Hz and GNSS position + baro at 1 Hz with an outage, in that order: the batched filter equals
    the independent NumPy filter (tests/oracle.py), which applies the same sources one after the other."""
    aiding = [VelocityFix(GNSS(rate=5.0, sigma_vel=0.2)), GNSS(rate=1.0, baro=0.5, outages=[(1.5, 4.2)])]
    truth = ModelNoise(gyro=MODEL.gyro, accel=MODEL.accel)
    kw = dict(n_runs=3, seed=6, output_rate=10.0)
    ours = monte_carlo(traj, truth=truth, filter_model=MODEL, aiding=aiding, options=RunOptions(backend=backend), **kw)
    ref = oracle_monte_carlo(traj, truth, MODEL, aiding, **kw)
    _close(ref, ours, 1e-8)
    assert float(ours.position_error.abs().max()) > 1e-3


def test_autodiff_jacobian_of_body_velocity_is_the_closed_form():
    """H of h = R^T v at the nominal state: d/d dv = R^T, d/d dtheta = [R^T v]x (R_true = R Exp(dtheta))."""
    gen = torch.Generator().manual_seed(1)
    p, v = torch.randn(4, 3, generator=gen), torch.randn(4, 3, generator=gen)
    R = so3.exp(torch.randn(4, 3, generator=gen))
    h, H = BodyVelocity(10.0, 0.1).predict(p, v, R)
    body = (R.mT @ v[:, :, None])[:, :, 0]
    torch.testing.assert_close(h, body)
    torch.testing.assert_close(H[:, :, 0:3], torch.zeros(4, 3, 3))
    torch.testing.assert_close(H[:, :, 3:6], R.mT)
    torch.testing.assert_close(H[:, :, 6:9], so3.hat(body))


def test_body_velocity_keeps_a_true_model_filter_consistent():
    """GNSS at 1 Hz with an outage plus a 10 Hz body-frame velocity, filter model = truth: each replicate's
    time-averaged NEES of [position, attitude] has expectation 6 (chi-square, 6 dof, at every epoch), so their mean
    over 120 independent replicates lies within 5 standard errors of 6 (5, not 3: the per-replicate averages are
    right-skewed, see test_consistency)."""
    traj = figure_eight(duration=30.0, freq=100.0, altitude_amplitude=4.0)
    model = ImuModel(gyro=WN(1e-6) + AR1(0.9995, 4e-12), accel=WN(1e-4) + AR1(0.999, 1e-8))
    truth = ModelNoise(gyro=model.gyro, accel=model.accel)
    gnss = GNSS(rate=1.0, outages=[(10.0, 25.0)])
    kw = dict(truth=truth, filter_model=model, seed=17, output_rate=1.0, p0=InitialError(1.0, 0.1, 0.01))
    aided = monte_carlo(traj, aiding=[gnss, BodyVelocity(10.0, 0.05)], n_runs=120, **kw)
    assert aided.metadata["config"]["backend"] == "torch"  # auto: the compiled filter cannot run it
    e = torch.cat([aided.position_error, aided.orientation_error], -1)
    q = torch.einsum("nei,neij,nej->ne", e, torch.linalg.inv(aided.covariance), e).numpy().mean(1)
    se = q.std(ddof=1) / np.sqrt(len(q))
    assert abs(q.mean() - 6.0) < 5 * se, (q.mean(), se)
    alone = monte_carlo(traj, aiding=gnss, n_runs=1, **kw)
    end = int(np.searchsorted(aided.times.numpy(), 25.0)) - 1  # the last output epoch in the outage
    var = [float(r.covariance[0, end, :3, :3].trace()) for r in (aided, alone)]
    assert var[0] < var[1], var  # the velocity aiding slows the position error growth in the outage


def test_shared_gain_with_a_state_dependent_jacobian_on_a_noise_free_replicate(monkeypatch, traj):
    """No noise anywhere and no initial error: every replicate is the reference, so the shared-gain outputs equal
    the full filter's with a measurement whose H depends on the attitude (the filter model's known accelerometer
    drift makes the errors and corrections non-zero)."""
    zero = lambda self, seed, ids, index, dtype=torch.float64, device="cpu": torch.zeros(  # noqa: E731
        len(ids), len(index), len(self.sigmas()), dtype=dtype)
    monkeypatch.setattr(GNSS, "noise", zero)
    monkeypatch.setattr(BodyVelocity, "noise", zero)
    aiding = [GNSS(rate=1.0, outages=[(2.0, 4.5)]), BodyVelocity(20.0, 0.05)]
    drifting = ImuModel(gyro=MODEL.gyro, accel=WN(1e-4) + DR(1e-7) + AR1(0.99, 1e-7))
    kw = dict(truth=ImuModel(gyro=WN(0.0), accel=WN(0.0)), filter_model=drifting, aiding=aiding, n_runs=3, seed=4,
              output_rate=10.0, p0=InitialError(0.0, 0.0, 0.0))
    full = monte_carlo(traj, **kw)
    shared = monte_carlo(traj, options=RunOptions(shared_gain=True), **kw)
    _close(full, shared, 1e-10)
    assert float(full.position_error.abs().max()) > 1e-6


def test_the_compiled_filter_names_the_measurement_it_cannot_run(traj):
    from torchins.native import unavailable

    if unavailable():
        pytest.skip(f"native kernels unavailable: {unavailable()}")
    with pytest.raises(TorchinsError, match="body-velocity: its Jacobian depends on the state; the compiled filter "
                                            "supports GNSS position/velocity and barometer rows"):
        monte_carlo(traj, truth=MODEL, filter_model=MODEL, aiding=[GNSS(), BodyVelocity(10.0, 0.1)], n_runs=1,
                    seed=0, options=RunOptions(backend="native"))
    with pytest.raises(TorchinsError, match="distinct names"):
        monte_carlo(traj, truth=MODEL, filter_model=MODEL, aiding=[GNSS(), GNSS(rate=2.0)], n_runs=1, seed=0)
