"""The step-cost model of torchins.roofline, and what its meta-device trace shows about the torch filter: it
runs on any device without reading values back to the host."""
import dataclasses
import math

import pytest
import torch

from torchins import roofline, so3
from torchins.bench import filter_model
from torchins.ekf import ErrorStateEKF, output_covariance
from torchins.errors import TorchinsError
from torchins.statespace import build_state_space


def test_counts_of_closed_form_operations():
    B, n = 1000, 5
    a, b = (torch.empty(*s, dtype=torch.float32, device="meta") for s in ((B, 3), (3,)))
    _, c = roofline._count(lambda: a + b, B)
    # reads a (B x 3) and the broadcast b (3) once, writes B x 3; one flop per output element
    assert c.kernels == 1
    assert c.bytes == pytest.approx((2 * B * 3 + 3) * 4 / B)
    assert c.flops == pytest.approx(3.0)
    X = torch.empty(B, n, n, dtype=torch.float64, device="meta")
    _, c = roofline._count(lambda: torch.bmm(X, X.mT).permute(1, 2, 0), B)  # the view is not a kernel
    assert c.kernels == 1
    assert c.bytes == pytest.approx(3 * n * n * 8)  # X read twice (both operands), the product written
    assert c.flops == pytest.approx(2 * n**3)


def test_filter_moves_its_state_and_scales_with_the_batch():
    small, large = roofline.step_cost(batch=4096), roofline.step_cost(batch=65536)
    assert large.states == 24 and large.propagate.kernels == small.propagate.kernels > 0
    # every operand of a step is per replicate: bytes per replicate do not depend on the batch size
    for k in ("propagate", "update"):
        assert getattr(large, k).bytes == pytest.approx(getattr(small, k).bytes, rel=1e-3)
    # a step reads and writes at least its state (p, v, R, x: 15 + 9 words; nav rows of P: 9 x 24) and the IMU
    assert large.state_bytes == 8 * (2 * (3 + 3 + 9 + 15 + 9 * 24) + 6)
    assert large.propagate.bytes > large.state_bytes
    single = roofline.step_cost(batch=65536, dtype=torch.float32)
    assert single.propagate.bytes == pytest.approx(large.propagate.bytes / 2, rel=1e-3)
    assert single.fused_bound(1e12) == pytest.approx(2 * large.fused_bound(1e12))


def test_bound_is_the_slower_of_memory_and_launches():
    c = roofline.step_cost(batch=1000, fix_every=10)
    per = c.per_step()
    assert per.kernels == pytest.approx(c.propagate.kernels + c.update.kernels / 10)
    assert c.bound(1e12) == pytest.approx(1e12 / per.bytes)
    slow_launch = 1.0  # s per kernel: launches dominate
    assert c.bound(1e12, slow_launch) == pytest.approx(1000 / (per.kernels * slow_launch))
    with pytest.raises(TorchinsError, match="batch"):
        roofline.step_cost(batch=0)
    with pytest.raises(TorchinsError, match="fix_every"):
        roofline.step_cost(fix_every=0.5)


def test_filter_copies_to_another_device_whole():
    ekf = ErrorStateEKF(build_state_space(filter_model(24)), 0.01, 9.81).to("meta")
    on_cpu = [k for k, v in vars(ekf).items() if isinstance(v, torch.Tensor) and v.device.type != "meta"]
    on_cpu += [f.name for f in dataclasses.fields(ekf.ss)
               if isinstance(getattr(ekf.ss, f.name), torch.Tensor) and getattr(ekf.ss, f.name).device.type != "meta"]
    assert on_cpu == []


def test_outputs_of_an_epoch_need_no_host_read():
    """What `monte_carlo` records at an output epoch, on the meta device: a host read would raise."""
    B = 16
    ekf = ErrorStateEKF(build_state_space(filter_model(24)), 0.01, 9.81).to("meta")
    kw = dict(dtype=torch.float64, device="meta")
    st = ekf.initial(torch.empty(B, 3, **kw), torch.empty(B, 3, **kw), torch.empty(B, 3, 3, **kw),
                     torch.empty(9, 9, **kw))
    st = ekf.propagate(st, torch.empty(B, 3, **kw), torch.empty(B, 3, **kw))
    assert output_covariance(st.nav_covariance()).shape == (B, 6, 6)
    assert so3.log(st.R.mT @ st.R).shape == (B, 3)
    assert st.sensor_variances().shape == (B, 15)
    assert not math.isnan(roofline.step_cost(batch=B).update.bytes)


def test_shared_gain_step_moves_a_replicate_nominal_state_only():
    c = roofline.step_cost(batch=65536)
    shared, full = c.per_step(shared_gain=True), c.per_step()
    # per replicate: the nominal state (p, v, R, x: 30 words) and the IMU sample, a few times over; the
    # covariance traffic is the reference replicate's, spread over the batch
    assert 8 * 2 * 30 < shared.bytes < full.bytes / 10
    assert shared.kernels > c.propagate.kernels + c.nominal.kernels - 1  # the reference's full step besides
    assert c.bound(1e12, shared_gain=True) > 10 * c.bound(1e12)
