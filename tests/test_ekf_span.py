"""Propagation batched over time (`ErrorStateEKF.propagate_span`, `propagate_many`) against sample by sample."""
import pytest
import torch

from torchins import ekf as ekf_module
from torchins import so3
from torchins.ekf import ErrorStateEKF, make_state
from torchins.imu import GRAVITY
from torchins.montecarlo import intra_op_threads
from torchins.processes import AR1, DR, QN, RC, RW, WN
from torchins.statespace import ImuModel, build_state_space

DT = 0.01
# every process type, a QN cross-covariance, a drift and accel white noise that differs between axes
FULL = ImuModel(gyro=WN(1e-6) + AR1(0.99, 1e-9) + RW(1e-12) + QN(1e-8),
                accel=[WN(1e-4) + AR1(0.9, 1e-6) + DR(1e-5) + QN(1e-6), RC(1e-3), WN(1e-4) + AR1(0.5, 1e-5)])
MODELS = {"full": FULL, "ar1": ImuModel(gyro=WN(1e-6) + AR1(0.999, 1e-10), accel=WN(1e-4) + AR1(0.99, 1e-6)),
          "white": ImuModel(gyro=WN(1e-6), accel=WN(1e-4))}


@pytest.fixture(autouse=True)
def _one_thread():
    with intra_op_threads(1):
        yield


def problem(ss, B, T, seed=0, dtype=torch.float64):
    """A filter state with a random dense covariance (an updated filter's correlations) and T IMU samples of a
    manoeuvring vehicle (rotation rates up to about 1 rad/s)."""
    g = torch.Generator().manual_seed(seed)
    n = 9 + ss.n
    A = torch.randn(B, n, n, generator=g) * torch.logspace(-0.5, -3, n)[:, None]  # sd from 0.3 down to 1e-3
    P = A @ A.mT / n
    st = make_state(10 * torch.randn(B, 3, generator=g), torch.randn(B, 3, generator=g),
                    so3.exp(torch.randn(B, 3, generator=g)), 1e-3 * torch.randn(B, ss.n, generator=g), P)
    gyro = 0.5 * torch.randn(T, B, 3, generator=g)
    accel = torch.randn(T, B, 3, generator=g) + torch.tensor([0.0, 0.0, -GRAVITY])
    return st._replace(**{k: v.to(dtype) for k, v in st._asdict().items()}), gyro.to(dtype), accel.to(dtype)


def stepwise(ekf, st, gyro, accel):
    for k in range(gyro.shape[0]):
        st = ekf.propagate(st, gyro[k], accel[k])
    return st


def assert_same_filter(a, b, rtol):
    """Same nominal states; same covariance, as correlations scaled by the standard deviations of `a`."""
    for k in ("p", "v", "R", "x"):
        torch.testing.assert_close(getattr(b, k), getattr(a, k), rtol=rtol, atol=rtol, msg=k)
    Pa, Pb = a.covariance(), b.covariance()
    s = Pa.diagonal(0, 1, 2).sqrt()
    scale = s[:, :, None] * s[:, None]
    torch.testing.assert_close(Pb / scale, Pa / scale, rtol=0, atol=rtol)
    torch.testing.assert_close(b.sensor_variances(), a.sensor_variances(), rtol=rtol, atol=0)


@pytest.mark.parametrize("model", list(MODELS))
@pytest.mark.parametrize("T", [1, 2, 37, 100])
def test_span_is_the_stepwise_filter(model, T):
    """T samples at once give the filter of T calls of `propagate` to rounding (an odd T leaves samples over
    at levels of the composition tree)."""
    ekf = ErrorStateEKF(build_state_space(MODELS[model]), DT, GRAVITY)
    st, gyro, accel = problem(ekf.ss, 3, T)
    assert_same_filter(stepwise(ekf, st, gyro, accel), ekf.propagate_span(st, gyro, accel), 1e-12)


def test_many_splits_into_pieces_and_switches_to_steps(monkeypatch):
    """`propagate_many` in pieces of a few samples, and sample by sample above the batch limit, is the same
    filter; no samples leave the state unchanged."""
    ekf = ErrorStateEKF(build_state_space(FULL), DT, GRAVITY)
    st, gyro, accel = problem(ekf.ss, 4, 23)
    ref = stepwise(ekf, st, gyro, accel)
    monkeypatch.setattr(ekf_module, "SPAN_ELEMENTS", 5 * 4 * ekf.n**2)  # pieces of 5 samples
    assert_same_filter(ref, ekf.propagate_many(st, gyro, accel), 1e-12)
    monkeypatch.setattr(ekf_module, "SPAN_BATCH_ELEMENTS", 3 * ekf.n**2)
    assert_same_filter(ref, ekf.propagate_many(st, gyro, accel), 0)
    assert ekf.propagate_many(st, gyro[:0], accel[:0]) is st


def test_span_float32_follows_float64():
    ss = build_state_space(MODELS["ar1"])
    ekf64, ekf32 = ErrorStateEKF(ss, DT, GRAVITY), ErrorStateEKF(build_state_space(MODELS["ar1"], torch.float32),
                                                                DT, GRAVITY)
    st, gyro, accel = problem(ss, 2, 50)
    st32, g32, a32 = problem(ss, 2, 50, dtype=torch.float32)
    a, b = ekf64.propagate_span(st, gyro, accel), ekf32.propagate_span(st32, g32, a32)
    assert b.Pn.dtype == torch.float32
    torch.testing.assert_close(b.covariance().double(), a.covariance(), rtol=1e-4, atol=1e-4 * float(a.Pn.abs().max()))


def test_span_gradients_are_the_stepwise_gradients():
    """The gradient of a loss on the propagated covariance and state with respect to the model parameters and
    the IMU samples is that of the stepwise filter."""
    phi = torch.tensor(0.995, requires_grad=True)
    q = torch.tensor(1e-6, requires_grad=True)
    wn = torch.tensor(1e-4, requires_grad=True)
    model = ImuModel(gyro=WN(1e-6) + AR1(0.999, 1e-10), accel=WN(wn) + AR1(phi, q))
    st, gyro, accel = problem(build_state_space(model), 2, 30)
    accel.requires_grad_(True)
    leaves = (phi, q, wn, accel)

    def grads(fn):
        ekf = ErrorStateEKF(build_state_space(model), DT, GRAVITY)  # a graph of its own
        out = fn(ekf, st, gyro, accel)
        loss = out.covariance().diagonal(0, 1, 2)[:, :9].log().sum() + (out.v * out.p).sum()
        return torch.autograd.grad(loss, leaves)

    for a, b in zip(grads(stepwise), grads(ErrorStateEKF.propagate_span)):
        torch.testing.assert_close(b, a, rtol=1e-9, atol=1e-12 * float(a.abs().max()))


def test_nominal_many_is_the_stepwise_nominal(monkeypatch):
    """The nominal state alone (the shared-gain replicates), in pieces of 7 samples, is that of
    `propagate_nominal` sample by sample; the covariance fields are kept."""
    ekf = ErrorStateEKF(build_state_space(FULL), DT, GRAVITY)
    st, gyro, accel = problem(ekf.ss, 5, 40)
    ref = st
    for k in range(gyro.shape[0]):
        ref = ekf.propagate_nominal(ref, gyro[k], accel[k])
    monkeypatch.setattr(ekf_module, "SPAN_ELEMENTS", 7 * 9 * 5)
    out = ekf.propagate_nominal_many(st, gyro, accel)
    for k in ("p", "v", "R", "x"):
        torch.testing.assert_close(getattr(out, k), getattr(ref, k), rtol=1e-12, atol=1e-12, msg=k)
    assert out.Pn is st.Pn and out.Pss_ref is st.Pss_ref
