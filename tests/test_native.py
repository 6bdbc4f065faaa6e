"""The compiled CPU filter against the batched torch filter, on the same draws."""
import numpy as np
import pytest
import torch

from torchins import so3
from torchins.aiding import GNSS
from torchins.ekf import ErrorStateEKF, output_covariance
from torchins.errors import TorchinsError
from torchins.generators import figure_eight
from torchins.montecarlo import monte_carlo
from torchins.native import LANES
from torchins.native.filter import NativeFilter, as_c
from torchins.noise import ModelNoise
from torchins.options import RunOptions
from torchins.processes import AR1, DR, QN, RC, RW, WN
from torchins.statespace import ImuModel, build_state_space

ARRAYS = ("position_error", "velocity_error", "orientation_error", "covariance", "sensor_states", "sensor_variances")
EVERY = ImuModel(gyro=[WN(1e-6) + AR1(0.995, 1e-10) + RW(1e-14), WN(1e-6) + QN(1e-9), WN(2e-6) + RC(1e-8)],
                 accel=[WN(1e-4) + AR1(0.99, 1e-7) + QN(1e-7), WN(1e-4) + DR(1e-7) + AR1(0.9, 1e-6), WN(3e-4)])


@pytest.fixture(autouse=True)
def _needs_native():
    from torchins.native import unavailable

    why = unavailable()
    if why:
        pytest.skip(f"native kernels unavailable: {why}")


def both(traj, truth, model, gnss, n_runs, output_rate, chunk_size):
    return [monte_carlo(traj, truth=truth, filter_model=model, aiding=gnss, n_runs=n_runs, seed=3,
                        output_rate=output_rate, options=RunOptions(backend=b, chunk_size=chunk_size))
            for b in ("torch", "native")]


@pytest.mark.parametrize("case", ["every process, velocity and baro", "no sensor state", "anisotropic accel"])
def test_native_equals_torch(case):
    traj = figure_eight(duration=6.0, freq=100.0, altitude_amplitude=4.0)
    gnss = GNSS(rate=5.0, velocity=True, sigma_vel=0.05, baro=0.5, outages=[(2.0, 3.5)])
    if case.startswith("every"):
        model = EVERY
    elif case == "no sensor state":
        model, gnss = ImuModel(gyro=WN(1e-6), accel=WN(1e-4)), GNSS(rate=1.0)
    else:
        model = ImuModel(gyro=WN(1e-6) + AR1(0.99, 1e-9), accel=[WN(1e-4), WN(4e-4) + RW(1e-10), WN(9e-4)])
    truth = ModelNoise(gyro=model.gyro, accel=model.accel)
    n = LANES + 5  # a full lane group and a padded one
    a, b = both(traj, truth, model, gnss, n_runs=n, output_rate=10.0, chunk_size=n)
    for k in ARRAYS:
        x, y = getattr(a, k), getattr(b, k)
        assert x.shape == y.shape, k
        scale = float(x.abs().max()) if x.numel() else 0.0
        torch.testing.assert_close(y, x, rtol=1e-9, atol=1e-9 * scale, msg=k)
    assert float(b.position_error.abs().max()) > 1e-3
    assert b.metadata["config"]["backend"] == "native" and a.metadata["config"]["backend"] == "torch"


def test_lane_position_does_not_change_a_replicate():
    """Replicate 9 alone, in lane 1 of its group and in the padded last group: bit for bit the same."""
    traj = figure_eight(duration=3.0, freq=100.0)
    truth = ModelNoise(gyro=EVERY.gyro, accel=EVERY.accel)
    gnss = GNSS(rate=2.0)
    kw = dict(truth=truth, filter_model=EVERY, aiding=gnss, seed=8, output_rate=5.0)
    ref = monte_carlo(traj, n_runs=1, options=RunOptions(backend="native", first_run=9), **kw)
    for first, n in ((8, 3), (2, 8), (0, 10)):
        r = monte_carlo(traj, n_runs=n, options=RunOptions(backend="native", first_run=first, chunk_size=n), **kw)
        for k in ARRAYS:
            assert torch.equal(getattr(r, k)[9 - first], getattr(ref, k)[0]), k


def test_backend_choice_and_errors():
    traj = figure_eight(duration=1.0, freq=100.0)
    model = ImuModel(gyro=WN(1e-6), accel=WN(1e-4))
    kw = dict(truth=model, filter_model=model, aiding=GNSS(), n_runs=1, seed=0)
    with pytest.raises(TorchinsError, match="backend 'native' is unavailable: .*float64"):
        monte_carlo(traj, options=RunOptions(dtype=torch.float32, backend="native"), **kw)
    with pytest.raises(TorchinsError, match="backend.*'auto' or 'torch' or 'native'"):
        monte_carlo(traj, options=dict(backend="fast"), **kw)
    r = monte_carlo(traj, options=RunOptions(dtype=torch.float32), **kw)
    assert r.metadata["config"]["backend"] == "torch"  # auto falls back where native cannot run
    r = monte_carlo(traj, **kw)
    assert r.metadata["config"]["backend"] == "native"


# gyro z with a fast-decaying AR1 (phi = 0.5): 333 steps without an update take its lazy decay 0.5^k below the
# kernel's floor (1e-100), where the sensor block is formed and its lazy form restarted
FAST = ImuModel(gyro=[WN(1e-6) + AR1(0.995, 1e-10) + RW(1e-14), WN(1e-6) + QN(1e-9),
                      WN(2e-6) + RC(1e-8) + AR1(0.5, 1e-9)], accel=EVERY.accel)
ROWS = ("pn", "pe", "pd", "vn", "alt")
SIGMAS = (0.5, 0.6, 0.8, 0.05, 0.4)
# the error state's row and the sign of h in it of each measured component
_SELECT = {"pn": (0, 1.0), "pe": (1, 1.0), "pd": (2, 1.0), "vn": (3, 1.0), "alt": (2, -1.0)}


def _rows_matrix(n: int) -> torch.Tensor:
    """H (m, n) of the components ROWS: linear in [p, v], so h(x) = H[:, :6] [p; v]."""
    H = torch.zeros(len(ROWS), n, dtype=torch.float64)
    for i, r in enumerate(ROWS):
        H[i, _SELECT[r][0]] = _SELECT[r][1]
    return H


def _torch_reference(ekf, p, v, R, P0nav, imu, fix_step, y, out_step):
    """The torch filter through the kernel's schedule: step i propagates with imu[i] (T, 6), then applies the
    fixes y[:, j] (B, m) with fix_step[j] == i in order, then records the outputs with out_step == i (step -1:
    before the first sample). Returns the kernel's output arrays (B, E, ...)."""
    st = ekf.initial(p, v, R, P0nav)
    H = _rows_matrix(ekf.n)
    Rm = torch.diag(torch.tensor(SIGMAS, dtype=torch.float64) ** 2)
    B, rec = p.shape[0], []
    for i in range(-1, imu.shape[0]):
        if i >= 0:
            st = ekf.propagate(st, imu[i, :3].expand(B, 3), imu[i, 3:].expand(B, 3))
        for j in np.flatnonzero(fix_step == i):
            st = ekf.innovation_update(st, y[:, j] - torch.cat([st.p, st.v], 1) @ H[:, :6].T, H, Rm)[0]
        for _ in range(int((out_step == i).sum())):
            rec.append(dict(p=st.p, v=st.v, R=st.R, x=st.x, cov=output_covariance(st.nav_covariance()),
                            var=st.sensor_variances()))
    return {k: torch.stack([r[k] for r in rec], 1).numpy() for k in rec[0]}


def test_kernel_schedule_equals_torch_filter():
    """Two fixes at epoch 0 and two at a later step with no propagation between, an outage long enough to restart
    the sensor block's lazy form, and the run split into two calls (bit for bit the same as one call): the
    kernel's outputs equal the torch filter's."""
    dt, g, B, T, split = 0.01, 9.80665, LANES + 2, 400, 370
    ss = build_state_space(FAST)
    S, m = ss.n, len(ROWS)
    gen = torch.Generator().manual_seed(5)
    randn = lambda *shape: torch.randn(*shape, generator=gen, dtype=torch.float64)  # noqa: E731
    t = torch.arange(T, dtype=torch.float64)[:, None] * dt
    phase = torch.tensor([0.0, 1.0, 2.0])
    imu = torch.cat([0.2 * torch.sin(t + phase), torch.tensor([0.3, -0.2, -g]) + 0.5 * torch.cos(2 * t + phase)], 1)
    p, v, R = randn(B, 3), randn(B, 3), so3.exp(0.3 * randn(B, 3))
    P0nav = torch.diag(torch.tensor([1.0, 1, 2, 0.1, 0.1, 0.2, 1e-4, 1e-4, 4e-4], dtype=torch.float64))
    fix_step = np.array([-1, -1, 5, 5, 30, 390], dtype=np.int64)  # none from step 31 to 389: restart at 363
    out_step = np.array([-1, 0, 5, 200, 362, 363, 364, 369, 370, 399], dtype=np.int64)
    y = randn(B, len(fix_step), m)
    ytrue, ynoise = y.mean(0).contiguous(), (y - y.mean(0)).contiguous()
    ekf = ErrorStateEKF(ss, dt, g)
    ref = _torch_reference(ekf, p, v, R, P0nav, imu, fix_step, y, out_step)

    nf = NativeFilter(ss, dt, g, [(_rows_matrix(ekf.n)[:, :9], SIGMAS)])
    P0, x0 = torch.block_diag(P0nav, torch.diag(ss.p0)), ss.x0.expand(B, S)
    z = int(np.flatnonzero(ss.phi.numpy() == 0.5)[0])

    def run(bounds):
        """Outputs of the kernel run in calls over steps [bounds[i], bounds[i + 1]), and the decay d_z of the fast
        state in every lane after each call (the group state's layout in ekf.c: p v R x, then the decays d)."""
        state, E = nf.start(p, v, R, x0, P0), len(out_step)
        o = dict(p=np.empty((B, E, 3)), v=np.empty((B, E, 3)), R=np.empty((B, E, 3, 3)), x=np.empty((B, E, S)),
                 cov=np.empty((B, E, 6, 6)), var=np.empty((B, E, S)))
        decays = []
        for lo, hi in zip(bounds[:-1], bounds[1:]):
            f = (fix_step < hi) & ((fix_step >= lo) | (lo == 0))
            e = (out_step < hi) & ((out_step >= lo) | (lo == 0))
            nf.run(state, B, None, as_c(imu[lo:hi]), fix_step[f] - lo, as_c(ytrue[f]), as_c(ynoise[:, f]),
                   out_step[e] - lo, int(np.argmax(e)), o)
            decays.append(state[:, 15 + S + z].copy())
        return o, decays

    whole, _ = run([0, T])
    parts, decays = run([0, split, T])
    for k, a in whole.items():
        assert np.array_equal(a, parts[k]), k
        np.testing.assert_allclose(a, ref[k], rtol=1e-9, atol=1e-9 * np.abs(ref[k]).max(), err_msg=k)
    # restarted after step 30 + 333: 6 steps later the decay is 0.5^6, not 0.5^339 (both exact powers of 2)
    assert np.all(decays[0] == 0.5**6)
    assert float(np.abs(whole["p"][:, -1] - p.numpy()).max()) > 0.1  # the schedule moved the states
