"""Error-state EKF: exact noise-free mechanisation, error dynamics against the nonlinear system, update algebra."""
import numpy as np
import pytest
import torch

from torchins import so3
from torchins.aiding import GNSS
from torchins.ekf import NAV, ErrorStateEKF, InitialError, initial_covariance, make_state
from torchins.errors import TorchinsError
from torchins.generators import figure_eight
from torchins.imu import GRAVITY, imu_from_trajectory, mechanize_step, reference_states
from torchins.montecarlo import intra_op_threads
from torchins.processes import AR1, DR, QN, RC, RW, WN
from torchins.statespace import ImuModel, build_state_space

DT = 0.01
MODEL = ImuModel(gyro=WN(1e-6) + AR1(0.99, 1e-9) + RW(1e-12) + QN(1e-8),
                 accel=[WN(1e-4) + AR1(0.9, 1e-6) + DR(1e-5) + QN(1e-6), RC(1e-3), WN(1e-4) + AR1(0.5, 1e-5)])


@pytest.fixture(autouse=True)
def _one_thread():
    """These batches are tiny: intra-op threads only add synchronisation."""
    with intra_op_threads(1):
        yield


def make_filter(model=MODEL):
    return ErrorStateEKF(build_state_space(model), DT, GRAVITY)


def test_noise_free_imu_reproduces_the_trajectory():
    traj = figure_eight(duration=30.0, freq=100.0, altitude_amplitude=5.0)
    gyro, accel = imu_from_trajectory(traj)
    p, v, R = reference_states(traj)
    ekf = make_filter(ImuModel(gyro=WN(1e-6), accel=WN(1e-4)))
    B = 2
    st = ekf.initial(p[:1].expand(B, 3), v[:1].expand(B, 3), R[:1].expand(B, 3, 3), torch.eye(9))
    worst = 0.0
    for k in range(gyro.shape[0]):
        st = ekf.propagate(st, gyro[k].expand(B, 3), accel[k].expand(B, 3))
        worst = max(worst, float((st.p - p[k + 1]).abs().max()), float((st.R - R[k + 1]).abs().max()) * 100)
    assert worst < 1e-7
    np.testing.assert_allclose(st.v.numpy(), v[-1:].expand(B, 3).numpy(), atol=1e-9)


def dense_F(ekf, R, f, dRt):
    B, S = R.shape[0], ekf.S
    F = torch.zeros(B, NAV + S, NAV + S)
    F[:, :NAV, :NAV], F[:, :NAV, NAV:] = ekf.transition_nav(R, f, dRt), ekf.transition_sensor(R)
    F[:, NAV:, NAV:] = torch.diag(ekf.ss.phi)
    return F


def one_step_error(ekf, omega, delta, B=4, seed=0):
    """(error after one step of the nonlinear system, F @ error before) for error vectors delta (B, n)."""
    g = torch.Generator().manual_seed(seed)
    R = so3.exp(torch.randn(B, 3, generator=g))
    p, v = 10 * torch.randn(B, 3, generator=g), 5 * torch.randn(B, 3, generator=g)
    w = omega * torch.randn(B, 3, generator=g)
    f = torch.tensor([0.5, -0.3, -9.5]) + torch.randn(B, 3, generator=g)
    x = 1e-2 * torch.randn(B, ekf.S, generator=g)
    e = x @ ekf.C.T  # true sensor errors
    dp, dv, dth, dx = delta[:, 0:3], delta[:, 3:6], delta[:, 6:9], delta[:, 9:]
    # truth = estimate (+) error
    st = make_state(p - dp, v - dv, R @ so3.exp(-dth), x - dx, torch.eye(ekf.n).expand(B, -1, -1))
    st1 = ekf.propagate(st, w + e[:, :3], f + e[:, 3:])
    p1, v1, R1 = mechanize_step(p, v, R, w, f, DT, GRAVITY)
    x1 = x * ekf.ss.phi + ekf.ss.drift
    err1 = torch.cat([p1 - st1.p, v1 - st1.v, so3.log(st1.R.mT @ R1), x1 - st1.x], 1)
    w_hat, f_hat = ekf.corrected(st, w + e[:, :3], f + e[:, 3:])
    F = dense_F(ekf, st.R, f_hat, so3.exp(w_hat * DT).mT)
    return err1, (F @ delta[:, :, None])[:, :, 0]


@pytest.mark.parametrize("scale", [1e-4, 1e-5])
def test_navigation_error_dynamics_match_the_nonlinear_system(scale):
    """Fast rotation, navigation errors only: F is exact to second order in the error."""
    ekf = make_filter()
    B = 4
    delta = torch.zeros(B, ekf.n)
    delta[:, :NAV] = scale * torch.randn(B, NAV, generator=torch.Generator().manual_seed(1))
    got, want = one_step_error(ekf, 1.0, delta, B)
    assert float((got - want).abs().max()) < 50 * scale**2
    assert float(want[:, 3:9].abs().min()) > scale * 1e-3  # the check is not vacuous


def test_sensor_error_columns_match_the_nonlinear_system():
    """Slow rotation (the Jacobian of Exp is taken as I): every column of F, sensor states included."""
    ekf = make_filter()
    B, scale = 4, 1e-5
    delta = scale * torch.randn(B, ekf.n, generator=torch.Generator().manual_seed(2))
    got, want = one_step_error(ekf, 1e-3, delta, B)
    assert float((got - want).abs().max()) < 50 * scale**2 + 1e-5 * DT * scale


def test_covariance_propagation_equals_dense_product_with_process_noise():
    """Steps of P' = F P F^T + G W G^T, with G and W written out densely (QN couples white noise and its state)."""
    ekf = make_filter()
    B, n, S = 3, ekf.n, ekf.S
    g = torch.Generator().manual_seed(4)
    A = torch.randn(B, n, n, generator=g)
    P = A @ A.mT / n
    ss = ekf.ss
    C = ss.selection()
    # noise vector [w (6 channels), eta (S)]: Var w = white, Var eta = q, Cov(eta_j, w_c(j)) = cross_j
    W = torch.zeros(6 + S, 6 + S)
    W[:6, :6] = torch.diag(ss.white)
    W[6:, 6:] = torch.diag(ss.q)
    W[:6, 6:] = C.abs() * ss.cross
    W[6:, :6] = W[:6, 6:].T
    st = make_state(torch.zeros(B, 3), torch.zeros(B, 3), so3.exp(torch.randn(B, 3, generator=g)), torch.zeros(B, S), P)
    for _ in range(4):
        w, f = torch.randn(B, 3, generator=g), torch.randn(B, 3, generator=g)
        R = st.R
        w_hat, f_hat = ekf.corrected(st, w, f)  # the DR state makes the estimated errors non-zero
        F = dense_F(ekf, R, f_hat, so3.exp(w_hat * DT).mT)
        G = torch.zeros(B, n, 6 + S)
        G[:, 3:6, 3:6] = -DT * R
        G[:, 6:9, 0:3] = -DT * torch.eye(3)
        G[:, NAV:, 6:] = torch.eye(S)
        P = F @ P @ F.mT + G @ W @ G.mT
        st = ekf.propagate(st, w, f)
        torch.testing.assert_close(st.covariance(), P, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(st.sensor_variances().numpy(), torch.diagonal(P, dim1=1, dim2=2)[:, NAV:].numpy(),
                                   rtol=1e-12)


def test_joseph_update_matches_the_kalman_formulas():
    ekf = make_filter()
    B, n = 3, ekf.n
    g = torch.Generator().manual_seed(5)
    A = torch.randn(B, n, n, generator=g)
    P = A @ A.mT / n + 0.1 * torch.eye(n)
    R = so3.exp(0.1 * torch.randn(B, 3, generator=g))
    st = make_state(torch.randn(B, 3, generator=g), torch.randn(B, 3, generator=g), R, torch.zeros(B, ekf.S), P)
    gnss = GNSS(velocity=True, baro=0.5)  # rows pn, pe, pd, vn, ve, vd, alt
    H = ekf.measurement_matrix(gnss)
    Rm = torch.diag(torch.tensor([1.0, 1.0, 4.0, 0.01, 0.01, 0.02, 0.25]))
    y = torch.randn(B, 7, generator=g)
    st1 = ekf.update(st, gnss, y, Rm, H)[0]
    # the batched-Jacobian path gives the same update
    torch.testing.assert_close(ekf.update(st, gnss, y, Rm)[0].covariance(), st1.covariance(), rtol=1e-12, atol=1e-14)
    for b in range(B):
        Pb = P[b].numpy()
        Hn, Rn = H.numpy(), Rm.numpy()
        K = Pb @ Hn.T @ np.linalg.inv(Hn @ Pb @ Hn.T + Rn)
        h = np.concatenate([st.p[b].numpy(), st.v[b].numpy(), [-st.p[b, 2].item()]])
        dx = K @ (y[b].numpy() - h)
        np.testing.assert_allclose(st1.covariance()[b].numpy(), (np.eye(n) - K @ Hn) @ Pb, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(st1.p[b].numpy(), st.p[b].numpy() + dx[0:3], rtol=1e-12)
        np.testing.assert_allclose(st1.v[b].numpy(), st.v[b].numpy() + dx[3:6], rtol=1e-12)
        np.testing.assert_allclose(so3.log(st.R[b].mT @ st1.R[b]).numpy(), dx[6:9], rtol=1e-10)
        np.testing.assert_allclose(st1.x[b].numpy(), dx[9:], rtol=1e-12, atol=1e-300)


def test_failed_factorisation_poisons_only_that_replicate():
    ekf = make_filter(ImuModel(gyro=WN(1e-6), accel=WN(1e-4)))
    P = torch.eye(9).repeat(2, 1, 1)
    P[1, 0, 0] = -10.0  # innovation covariance not positive definite
    st = make_state(torch.zeros(2, 3), torch.zeros(2, 3), torch.eye(3).repeat(2, 1, 1), torch.zeros(2, 0), P)
    st1 = ekf.update(st, GNSS(), torch.ones(2, 3), torch.eye(3), ekf.measurement_matrix(GNSS()))[0]
    assert st1.finite().tolist() == [True, False]


def test_initial_covariance_arguments():
    P = initial_covariance(InitialError(position=2.0, velocity=(0.1, 0.2, 0.3), attitude=0.01))
    np.testing.assert_allclose(np.diag(P), [4, 4, 4, 0.01, 0.04, 0.09, 1e-4, 1e-4, 1e-4])
    np.testing.assert_array_equal(initial_covariance(dict(position=1.0)), initial_covariance(InitialError()))
    Q = np.eye(9)
    Q[0, 1] = Q[1, 0] = 2.0  # symmetric, eigenvalue -1
    with pytest.raises(TorchinsError, match="positive semi-definite"):
        initial_covariance(Q)
    with pytest.raises(TorchinsError, match="9, 9"):
        initial_covariance(np.eye(6))
    with pytest.raises(TorchinsError, match="position"):
        InitialError(position=-1.0).covariance()
    with pytest.raises(TorchinsError, match="InitialError"):
        initial_covariance(dict(heading=1.0))
