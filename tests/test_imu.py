"""Noise-free IMU readings, mechanisation round trips and the built-in generators."""
from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
import pytest
import torch

from torchins import generators, so3
from torchins.errors import TorchinsError
from torchins.imu import GRAVITY, _compensated_cumsum, _exp_minus_identity, imu_from_trajectory, mechanize, mechanize_step, reference_states
from torchins.trajectory import Trajectory

G_N = torch.tensor([0.0, 0.0, GRAVITY], dtype=torch.float64)


def _round_trip_errors(traj, **kw):
    """Max position (m), velocity (m/s) and attitude (rad) error of mechanising traj's noise-free IMU."""
    gyro, accel = imu_from_trajectory(traj)
    p, v, R = reference_states(traj)
    pm, vm, Rm = mechanize(p[0], v[0], R[0], gyro, accel, traj.dt, **kw)
    assert pm.shape == p.shape and vm.shape == v.shape and Rm.shape == R.shape
    return (float((pm - p).norm(dim=-1).max()), float((vm - v).norm(dim=-1).max()),
            float(so3.log(Rm.transpose(-1, -2) @ R).norm(dim=-1).max()))


# ------------------------------------------------------------------------------------------ closed forms
def test_static_reads_zero_rate_and_one_g_up():
    traj = generators.static(duration=2.0, euler=(0.3, -0.2, 1.0))
    gyro, accel = imu_from_trajectory(traj)
    assert gyro.shape == (199, 3) and accel.shape == (199, 3)
    assert float(gyro.abs().max()) == 0.0
    expected = -(traj.R[0].T @ G_N)
    assert float((accel - expected).abs().max()) < 1e-14
    assert float(accel.norm(dim=-1).sub(GRAVITY).abs().max()) < 1e-13


def test_constant_rate_and_constant_acceleration():
    # R_k = Exp(k dt w) and p = a t^2 / 2: eq. (2) gives w and R_k^T (a - g) (a second difference of a
    # quadratic is exact up to rounding)
    dt, T = 0.01, 500
    w = torch.tensor([0.3, -0.5, 1.2])
    a = torch.tensor([1.0, -2.0, 0.5])
    t = dt * torch.arange(T, dtype=torch.float64)
    R = so3.exp(t[:, None] * w)
    traj = Trajectory(t, 0.5 * t[:, None] ** 2 * a, R)
    gyro, accel = imu_from_trajectory(traj)
    assert float((gyro - w).abs().max()) < 1e-12
    expected = (R[:-2].transpose(-1, -2) @ (a - G_N)[:, None])[..., 0]
    assert float((accel - expected).abs().max()) < 1e-8


def test_exp_minus_identity_keeps_relative_precision():
    theta = torch.tensor([1e-9, 1e-6, 1e-4, 1e-2, 0.3, 2.5, 3.1])
    D = _exp_minus_identity(theta[:, None] * torch.tensor([0.0, 0.0, 1.0]))
    # rotation about z: Exp - I = [[cos-1, -sin, 0], [sin, cos-1, 0], [0, 0, 0]], cos-1 = -2 sin^2(theta/2)
    cm1 = -2 * torch.sin(theta / 2) ** 2
    assert float(((D[:, 0, 0] - cm1) / cm1).abs().max()) < 4e-16 * 4
    assert float(((D[:, 1, 0] - torch.sin(theta)) / torch.sin(theta)).abs().max()) < 4e-16 * 4
    w = torch.randn(50, 3, generator=torch.Generator().manual_seed(0))
    assert float((_exp_minus_identity(w) + torch.eye(3) - so3.exp(w)).abs().max()) < 1e-15


def test_compensated_cumsum_is_exact_to_an_ulp():
    rng = np.random.default_rng(1)
    x = rng.standard_normal(20000) * 1e-3 + 7.0  # mixed magnitudes: large partial sums, small increments
    hi, lo = _compensated_cumsum(torch.from_numpy(x), 0)
    ref = []
    acc = Fraction(0)
    for k, v in enumerate(x):
        acc += Fraction(v)
        if k % 997 == 0 or k == x.size - 1:
            ref.append((k, acc))
    for k, s in ref:
        err = abs(Fraction(float(hi[k])) + Fraction(float(lo[k])) - s)
        assert float(err) <= math.ulp(float(s)), k
    naive = abs(Fraction(float(torch.cumsum(torch.from_numpy(x), 0)[-1])) - ref[-1][1])
    assert float(naive) > 10 * math.ulp(float(ref[-1][1]))  # the plain sum really is worse here


@pytest.fixture(scope="module")
def survey():
    return generators.fixed_wing_survey()


# ------------------------------------------------------------------------------------------ round trips
@pytest.mark.parametrize("make", [lambda: generators.static(duration=5.0, euler=(0.1, 0.2, 0.3)),
                                  lambda: generators.figure_eight(),
                                  lambda: generators.figure_eight(duration=60.0, altitude=30.0,
                                                                  altitude_amplitude=5.0, altitude_period=20.0),
                                  "survey", lambda: generators.car_drive()],
                         ids=["static", "figure_eight", "figure_eight_climbing", "fixed_wing_survey", "car_drive"])
def test_generators_round_trip(make, request):
    traj = request.getfixturevalue("survey") if make == "survey" else make()
    ep, ev, er = _round_trip_errors(traj)
    assert ep <= 1e-9 and ev <= 1e-9 and er <= 1e-9  # measured: survey 8e-11 m, 2.4e-16 rad


def test_smoothed_uav_flight_round_trip(shared_data):
    traj = Trajectory.from_csv(shared_data / "trajectories" / "uav_flight_600s.csv").smooth()
    ep, ev, er = _round_trip_errors(traj)
    assert ep <= 1e-9 and ev <= 1e-9 and er <= 1e-9  # measured 1.4e-10 m, 6e-13 m/s, 4e-16 rad


def test_plain_euler_agrees_but_accumulates_more_rounding():
    traj = generators.figure_eight(duration=40.0, period=20.0)
    ep_c, _, er_c = _round_trip_errors(traj)
    ep_p, _, er_p = _round_trip_errors(traj, compensated=False)
    assert ep_p < 1e-7 and er_p < 1e-12  # same recursion, plain rounding
    assert ep_c <= ep_p and er_c <= er_p


# ------------------------------------------------------------------------------------------ API details
def test_mechanize_step_is_the_euler_formula_and_batches():
    gen = torch.Generator().manual_seed(2)
    p, v, w, f = (torch.randn(4, 3, generator=gen) for _ in range(4))
    R = so3.exp(torch.randn(4, 3, generator=gen))
    dt = 0.02
    p1, v1, R1 = mechanize_step(p, v, R, w, f, dt)
    for i in range(4):  # per-sample numpy reference
        Ri = R[i].numpy()
        assert np.allclose(p1[i].numpy(), p[i].numpy() + v[i].numpy() * dt, atol=1e-15)
        assert np.allclose(v1[i].numpy(), v[i].numpy() + (Ri @ f[i].numpy() + G_N.numpy()) * dt, atol=1e-15)
        assert np.allclose(R1[i].numpy(), Ri @ so3.exp(w[i] * dt).numpy(), atol=1e-15)
    # mechanize over K = 1 gives the same step; over K steps with a batch equals the per-sample runs
    pk, vk, Rk = mechanize(p, v, R, w[:, None], f[:, None], dt)
    assert torch.allclose(pk[:, 1], p1, atol=1e-15) and torch.allclose(vk[:, 1], v1, atol=1e-14)
    assert torch.allclose(Rk[:, 1], R1, atol=1e-15)
    gyro, accel = torch.randn(4, 30, 3, generator=gen), torch.randn(4, 30, 3, generator=gen)
    pb, vb, Rb = mechanize(p, v, R, gyro, accel, dt)
    assert pb.shape == (4, 31, 3) and vb.shape == (4, 31, 3) and Rb.shape == (4, 31, 3, 3)
    for i in (0, 3):
        pi, vi, Ri = mechanize(p[i], v[i], R[i], gyro[i], accel[i], dt)
        assert torch.allclose(pb[i], pi, atol=1e-14) and torch.allclose(Rb[i], Ri, atol=1e-15)
    # broadcasting: one IMU sequence, several initial states
    ps, _, _ = mechanize(p, v, R, gyro[0], accel[0], dt)
    assert ps.shape == (4, 31, 3)


def test_mechanize_is_differentiable():
    gen = torch.Generator().manual_seed(3)
    gyro = torch.randn(1, 6, 3, generator=gen, requires_grad=True)
    accel = torch.randn(1, 6, 3, generator=gen, requires_grad=True)
    p0, v0 = torch.zeros(1, 3), torch.ones(1, 3)
    R0 = so3.exp(torch.tensor([[0.1, 0.2, 0.3]]))

    def final(gy, ac):
        p, v, R = mechanize(p0, v0, R0, gy, ac, 0.1)
        return p[:, -1], v[:, -1], R[:, -1]

    assert torch.autograd.gradcheck(final, (gyro, accel))
    w = torch.randn(2, 3, generator=gen, requires_grad=True)
    f = torch.randn(2, 3, generator=gen, requires_grad=True)
    assert torch.autograd.gradcheck(lambda a, b: mechanize_step(torch.zeros(2, 3), torch.ones(2, 3),
                                                                R0.expand(2, 3, 3), a, b, 0.1), (w, f))


def test_mechanize_rejects_bad_input():
    R0, z = torch.eye(3), torch.zeros(3)
    with pytest.raises(TorchinsError, match=r"mechanize: gyro/accel shapes = .*same number K"):
        mechanize(z, z, R0, torch.zeros(5, 3), torch.zeros(4, 3), 0.01)
    with pytest.raises(TorchinsError, match=r"mechanize: R0.shape = \(3,\): expected a tensor of shape"):
        mechanize(z, z, z, torch.zeros(5, 3), torch.zeros(5, 3), 0.01)
    with pytest.raises(TorchinsError, match=r"mechanize: dt = 0: expected a finite sampling interval"):
        mechanize(z, z, R0, torch.zeros(5, 3), torch.zeros(5, 3), 0)
    with pytest.raises(TorchinsError, match=r"mechanize: batch dimensions do not broadcast"):
        mechanize(torch.zeros(2, 3), z, R0, torch.zeros(3, 5, 3), torch.zeros(3, 5, 3), 0.01)


# ------------------------------------------------------------------------------------------ generators
def test_figure_eight_matches_the_shipped_lemniscate(shared_data):
    ref = Trajectory.from_csv(shared_data / "trajectories" / "lemniscate_600s.csv")
    gen = generators.figure_eight(duration=600.0)
    assert len(gen) == len(ref) and float((gen.t - ref.t).abs().max()) < 1e-9
    assert float((gen.p - ref.p).abs().max()) < 1e-7  # the file has 9 significant digits
    assert float((gen.euler[:, 2] - ref.euler[:, 2]).abs().max()) < 1e-6


@pytest.mark.parametrize("name,fy_max", [("figure_eight", 1e-4), ("survey", 2e-3)])
def test_generators_fly_coordinated_turns(name, fy_max, request):
    # zero sideslip and coordinated bank: no lateral specific force. a_k is centred at t_{k+1}, so compare it
    # with the attitude there (the forward-difference offset alone would give ~jerk * dt).
    traj = request.getfixturevalue("survey") if name == "survey" else generators.figure_eight()
    a = (traj.p[2:] - 2 * traj.p[1:-1] + traj.p[:-2]) / traj.dt**2
    f = (traj.R[1:-1].transpose(-1, -2) @ (a - G_N)[..., None])[..., 0]
    assert float(f[:, 1].abs().max()) < fy_max
    assert float(traj.euler[:, 0].abs().max()) > 0.1  # it does bank


def test_fixed_wing_survey_profile(survey):
    traj = survey
    speed = traj.velocity.norm(dim=-1)
    assert len(traj) == 60001 and float((speed - 18.0).abs().max()) < 1e-4
    assert float(traj.p[0].abs().max()) == 0.0 and float(traj.p[:, 2].min()) == pytest.approx(-100.0, abs=1e-6)
    roll = traj.euler[:, 0]
    assert float(roll.abs().max()) == pytest.approx(math.radians(25.0), abs=1e-9)
    assert float(roll.max()) > 0.4 and float(roll.min()) < -0.4  # turns alternate right and left
    dt = traj.dt
    jerk = (traj.p[3:] - 3 * traj.p[2:-1] + 3 * traj.p[1:-2] - traj.p[:-3]) / dt**3
    gyro, _ = imu_from_trajectory(traj)
    # no acceleration or angular-rate jumps: a jump of 1 m/s^2 would show as a jerk of 100 m/s^3
    assert float(jerk.norm(dim=-1).max()) < 10.0 and float(((gyro[1:] - gyro[:-1]) / dt).norm(dim=-1).max()) < 2.0
    with pytest.raises(TorchinsError, match=r"fixed_wing_survey: climb_rate = 20"):
        generators.fixed_wing_survey(climb_rate=20.0)
    with pytest.raises(TorchinsError, match=r"fixed_wing_survey: roll_time = 50"):
        generators.fixed_wing_survey(roll_time=50.0)
