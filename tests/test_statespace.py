"""State-space form of the sensor-error processes: exact second moments, timing, gradients, bad input."""
import numpy as np
import pytest
import torch

from torchins.errors import TorchinsError
from torchins.processes import AR1, DR, QN, RC, RW, WN, SensorModel
from torchins.statespace import ImuModel, as_imu_model, build_state_space, error_autocovariance

N = 12
i, j = np.meshgrid(np.arange(N), np.arange(N), indexing="ij")


def closed_form(proc) -> np.ndarray:
    """Covariance of x_0..x_{N-1} of one process, from its defining recursion (processes module docstring)."""
    if isinstance(proc, WN):
        return proc.sigma2 * np.eye(N)
    if isinstance(proc, AR1):
        return proc.sigma2 / (1 - proc.phi**2) * proc.phi ** np.abs(i - j)
    if isinstance(proc, RW):  # x_t = sum_{s<=t} e_s
        return proc.gamma2 * (np.minimum(i, j) + 1.0)
    if isinstance(proc, RC):
        return proc.sigma2 * np.ones((N, N))
    if isinstance(proc, QN):  # sqrt(q2)(u_t - u_{t-1})
        return proc.q2 * (2 * np.eye(N) - np.eye(N, k=1) - np.eye(N, k=-1))
    if isinstance(proc, DR):
        return np.zeros((N, N))
    raise AssertionError(proc)


PROCS = [WN(2e-4), AR1(0.9, 3e-5), AR1(0.3, 1e-3), RW(4e-7), RC(5e-3), QN(7e-5), DR(1e-3)]


@pytest.mark.parametrize("proc", PROCS, ids=repr)
def test_each_process_has_its_exact_autocovariance(proc):
    ss = build_state_space(ImuModel(gyro=proc, accel=WN(1.0)))
    for ch in (0, 2):
        got = error_autocovariance(ss, ch, N).numpy()
        np.testing.assert_allclose(got, closed_form(proc), rtol=1e-12, atol=1e-18)


def test_sum_of_processes_adds_autocovariances_and_axes_are_separate():
    model = [WN(1e-4) + AR1(0.95, 1e-6) + QN(3e-5) + RW(1e-8), AR1(0.5, 2e-5), WN(3e-3)]
    ss = build_state_space(ImuModel(gyro=WN(1.0), accel=model))
    want = [sum(closed_form(p) for p in axis) for axis in SensorModel(model).axes]
    for a in range(3):
        np.testing.assert_allclose(error_autocovariance(ss, 3 + a, N).numpy(), want[a], rtol=1e-12, atol=1e-20)
    assert ss.labels == ("accel.x.AR1[0]", "accel.x.QN[0]", "accel.x.RW[0]", "accel.y.AR1[0]")
    assert ss.channel.tolist() == [3, 3, 3, 4]
    C = ss.selection()
    assert C.shape == (6, 4) and C[3].tolist() == [1.0, -1.0, 1.0, 0.0] and C[4].tolist() == [0, 0, 0, 1.0]


def simulate_process(proc, u: np.ndarray, init: float) -> np.ndarray:
    """Sample path of the process recursion itself from innovations u (N,) and initial draw `init`."""
    x = np.zeros(N)
    prev = init
    for t in range(N):
        if isinstance(proc, AR1):
            prev = proc.phi * prev + np.sqrt(proc.sigma2) * u[t]
            x[t] = prev
        elif isinstance(proc, RW):
            prev = prev + np.sqrt(proc.gamma2) * u[t]
            x[t] = prev
        elif isinstance(proc, QN):
            x[t] = np.sqrt(proc.q2) * (u[t] - prev)
            prev = u[t]
        elif isinstance(proc, DR):
            prev = prev + proc.omega
            x[t] = prev
    return x


@pytest.mark.parametrize("proc", [AR1(0.8, 2e-3), RW(3e-4), QN(5e-3), DR(0.25)], ids=repr)
def test_state_recursion_reproduces_sample_paths(proc):
    """Same innovations through the state-space recursion give the same error at every sample (timing)."""
    rng = np.random.default_rng(3)
    u, x_m1 = rng.standard_normal(N), rng.standard_normal()
    # x_{-1}: AR1 from its stationary law, u_{-1} for QN, zero for RW and DR
    init = {AR1: lambda: np.sqrt(proc.sigma2 / (1 - proc.phi**2)) * x_m1, QN: lambda: x_m1}.get(type(proc), float)()
    want = simulate_process(proc, u, init)
    ss = build_state_space(ImuModel(gyro=proc, accel=WN(1.0)))
    phi, c, drift = float(ss.phi[0]), float(ss.c[0]), float(ss.drift[0])
    # state at epoch 0 (the value corrupting sample 0) and the innovation carried into each next state
    if isinstance(proc, AR1):
        x, eta, white = proc.phi * init + np.sqrt(proc.sigma2) * u[0], np.sqrt(proc.sigma2) * u[1:], 0 * u
    elif isinstance(proc, RW):
        x, eta, white = np.sqrt(proc.gamma2) * u[0], np.sqrt(proc.gamma2) * u[1:], 0 * u
    elif isinstance(proc, QN):
        x, eta, white = np.sqrt(proc.q2) * x_m1, np.sqrt(proc.q2) * u[:-1], np.sqrt(proc.q2) * u
    else:
        x, eta, white = float(ss.x0[0]), 0 * u[1:], 0 * u
    got = []
    for t in range(N):
        got.append(c * x + white[t])
        if t < N - 1:
            x = phi * x + drift + eta[t]
    np.testing.assert_allclose(got, want, rtol=1e-13, atol=1e-15)


def test_autocovariance_differentiates_in_the_parameters():
    def f(phi, s2, w):
        ss = build_state_space(ImuModel(gyro=WN(w) + AR1(phi, s2), accel=WN(1.0)))
        return error_autocovariance(ss, 1, 5)

    args = tuple(torch.tensor(v, dtype=torch.float64, requires_grad=True) for v in (0.7, 0.3, 0.2))
    assert torch.autograd.gradcheck(f, args)


def test_bad_input():
    with pytest.raises(TorchinsError, match="unset"):
        build_state_space(ImuModel(gyro=AR1(), accel=WN(1.0)))
    with pytest.raises(TorchinsError, match="gyro"):
        ImuModel(gyro=3.0, accel=WN(1.0))
    with pytest.raises(TorchinsError, match="filter_model"):
        as_imu_model("WN", "monte_carlo", "filter_model")
    assert as_imu_model(("WN(1)", "WN(2)"), "x", "y") == ImuModel(gyro=WN(1.0), accel=WN(2.0))
