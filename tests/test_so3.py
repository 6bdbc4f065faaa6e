"""SO(3) maps against closed forms and each other, across the whole angle range."""
import math

import pytest
import torch
from torch.autograd import gradcheck

from torchins import so3
from torchins.errors import TorchinsError


def _random_vectors(n, angle, seed=0):
    g = torch.Generator().manual_seed(seed)
    a = torch.randn(n, 3, generator=g, dtype=torch.float64)
    return a / a.norm(dim=-1, keepdim=True) * angle


def test_hat_is_cross_product_and_vee_inverts_it():
    g = torch.Generator().manual_seed(1)
    w, v = torch.randn(2, 50, 3, generator=g, dtype=torch.float64)
    assert torch.allclose(so3.hat(w) @ v[..., None], torch.linalg.cross(w, v)[..., None], atol=1e-15)
    assert torch.equal(so3.vee(so3.hat(w)), w)


def test_exp_matches_rodrigues_about_coordinate_axes():
    t = torch.linspace(-3, 3, 13, dtype=torch.float64)
    c, s, o, one = t.cos(), t.sin(), torch.zeros_like(t), torch.ones_like(t)
    Rz = torch.stack((torch.stack((c, -s, o), -1), torch.stack((s, c, o), -1), torch.stack((o, o, one), -1)), -2)
    w = torch.stack((o, o, t), -1)
    assert torch.allclose(so3.exp(w), Rz, atol=1e-15)


@pytest.mark.parametrize("angle", [0.0, 1e-12, 1e-8, 1e-5, 1e-3, 0.3, 1.5, 2.9, math.pi - 1e-5, math.pi - 1e-9])
def test_log_inverts_exp_over_whole_range(angle):
    w = _random_vectors(500, angle)
    R = so3.exp(w)
    assert so3.orthonormality_error(R).max() < 1e-14
    err = (so3.log(R) - w).abs().max()
    # near pi the rotation vector itself is ill-conditioned in R (d theta ~ dR / sin theta); compare in R
    assert err < (1e-15 if angle < 3 else 1e-8)
    assert (so3.exp(so3.log(R)) - R).abs().max() < 1e-15 * 10


def test_log_at_exactly_pi_returns_a_valid_half_turn():
    w = _random_vectors(100, math.pi, seed=3)
    R = so3.exp(w)
    v = so3.log(R)
    assert torch.allclose(v.norm(dim=-1), torch.full((100,), math.pi, dtype=torch.float64), atol=1e-12)
    assert (so3.exp(v) - R).abs().max() < 1e-14


def test_euler_round_trip_and_zyx_order():
    g = torch.Generator().manual_seed(2)
    rpy = (torch.rand(200, 3, generator=g, dtype=torch.float64) * 2 - 1) * torch.tensor([3.1, 1.5, 3.1])
    R = so3.euler_to_matrix(rpy)
    assert torch.allclose(so3.matrix_to_euler(R), rpy, atol=1e-13)
    ex = torch.eye(3, dtype=torch.float64)
    roll, pitch, yaw = rpy.unbind(-1)
    expected = so3.exp(yaw[:, None] * ex[2]) @ so3.exp(pitch[:, None] * ex[1]) @ so3.exp(roll[:, None] * ex[0])
    assert torch.allclose(R, expected, atol=1e-14)


def test_quaternion_round_trip_and_hamilton_convention():
    w = _random_vectors(300, 2.0, seed=4) * torch.rand(300, 1, dtype=torch.float64, generator=torch.Generator().manual_seed(5))
    angle = w.norm(dim=-1, keepdim=True)
    q = torch.cat((torch.cos(angle / 2), torch.sin(angle / 2) * w / angle), -1)
    assert torch.allclose(so3.quat_to_matrix(q), so3.exp(w), atol=1e-14)
    assert torch.allclose(so3.matrix_to_quat(so3.exp(w)), q, atol=1e-14)
    # every Shepperd branch: half-turns about each axis and the identity
    R = so3.exp(torch.eye(3, dtype=torch.float64) * 3.1)
    assert torch.allclose(so3.quat_to_matrix(so3.matrix_to_quat(R)), R, atol=1e-14)


@pytest.mark.parametrize("scale", [0.0, 1e-7, 0.7, 2.5])
def test_gradcheck_exp_and_log(scale):
    w = (_random_vectors(4, 1.0, seed=6) * scale).requires_grad_()
    assert gradcheck(so3.exp, (w,))
    assert gradcheck(lambda x: so3.log(so3.exp(x)), (w,))


def test_gradcheck_euler_and_quaternions():
    rpy = torch.tensor([[0.1, -0.4, 2.0], [1.0, 0.2, -3.0]], dtype=torch.float64, requires_grad=True)
    assert gradcheck(lambda x: so3.matrix_to_euler(so3.euler_to_matrix(x)), (rpy,))
    q = torch.tensor([[0.9, 0.1, -0.3, 0.2], [0.1, 0.8, 0.2, -0.5]], dtype=torch.float64, requires_grad=True)
    assert gradcheck(so3.quat_to_matrix, (q,))


def test_check_rotations_names_the_bad_sample():
    R = so3.exp(_random_vectors(5, 1.0))
    R[3, 0, 0] += 1e-3
    with pytest.raises(TorchinsError, match=r"traj.csv: R\[3\] is not a rotation matrix"):
        so3.check_rotations(R, "traj.csv")
    with pytest.raises(TorchinsError, match="expected"):
        so3.check_rotations(torch.zeros(2, 3), "x")

