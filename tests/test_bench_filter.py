"""Throughput of the filters (replicate-steps per second).

Run with `python -m pytest tests/test_bench_filter.py --benchmark-enable`; each benchmark stores its
replicate-steps/s in `extra_info`. Without --benchmark-enable every case runs once as a plain test.

End to end (`test_bench_batched_filter`, `test_bench_numpy_oracle`): noise sampling, filter, outputs of
`monte_carlo` and of the NumPy reference. The model: gyro WN + 2 AR1 and accel WN + 3 AR1 per axis,
9 + 6 + 9 = 24 states; GNSS position at 1 Hz; 10 s figure-eight at 100 Hz (999 IMU samples; 2 s without
--benchmark-enable).

The filter alone (`test_bench_filter_vs_dense`): `ErrorStateEKF` against `DenseEKF`, the same filter written
on the full covariance with batched GEMMs, at 15 and 24 states.
"""
import math
import time

import pytest
import torch
from oracle import oracle_monte_carlo

from torchins import so3
from torchins.aiding import GNSS
from torchins.ekf import ErrorStateEKF, InitialError, make_state
from torchins.generators import figure_eight
from torchins.imu import GRAVITY, imu_from_trajectory, reference_states
from torchins.montecarlo import intra_op_threads, monte_carlo
from torchins.noise import ModelNoise
from torchins.options import RunOptions
from torchins.processes import AR1, WN
from torchins.statespace import ImuModel, build_state_space


def gm(tau, sd, f=100.0):
    phi = math.exp(-1.0 / (tau * f))
    return AR1(phi, sd * sd * (1 - phi * phi))


GYRO = WN(1e-6) + gm(5.0, 5e-5) + gm(200.0, 1e-4)
ACCEL = WN(1e-4) + gm(10.0, 2e-3) + gm(100.0, 5e-3) + gm(1000.0, 5e-3)
MODEL = ImuModel(gyro=GYRO, accel=ACCEL)
GNSS_1HZ = GNSS(rate=1.0)


@pytest.fixture
def traj(benchmark):
    """10 s when benchmarking; 2 s when the benchmarks only run once as tests (--benchmark-disable)."""
    return figure_eight(duration=2.0 if benchmark.disabled else 10.0, freq=100.0)


def steps(traj):
    return len(traj) - 2


def test_model_has_24_states():
    assert 9 + build_state_space(MODEL).n == 24


@pytest.mark.parametrize("B,workers,chunk", [(1, 1, None), (64, 1, None), (1024, 1, None), (1024, 2, None),
                                              (1024, None, 256)], ids=["1", "64", "1024", "1024-2workers",
                                                                       "1024-defaults"])
@pytest.mark.parametrize("mode", ["torch", "native", "shared-gain"])
def test_bench_batched_filter(benchmark, traj, B, workers, chunk, mode):
    """B replicates in one batch (workers=1), split over 2 workers, or with the engine's defaults
    (batches of 256 replicates, one worker per core); torch or compiled filter, or the shared-gain mode."""
    if mode != "torch":
        from torchins.native import unavailable

        if unavailable():
            pytest.skip(f"native kernels unavailable: {unavailable()}")
    truth = ModelNoise(gyro=GYRO, accel=ACCEL)
    kw = dict(backend="torch") if mode == "torch" else dict(backend="native", shared_gain=mode == "shared-gain")

    def go():
        return monte_carlo(traj, truth=truth, filter_model=MODEL, aiding=GNSS_1HZ, n_runs=B, seed=0,
                           options=RunOptions(chunk_size=chunk or B, workers=workers, **kw))

    r = benchmark.pedantic(go, rounds=1 if B < 1024 else 2, iterations=1, warmup_rounds=0)
    assert r.position_error.shape == (B, len(r.times), 3) and len(r.times) == int(traj.duration)
    assert bool(torch.isfinite(r.covariance).all())
    if benchmark.stats is not None:
        benchmark.extra_info["replicate_steps_per_s"] = B * steps(traj) / benchmark.stats.stats.min


def test_bench_numpy_oracle(benchmark, traj):
    truth = ModelNoise(gyro=GYRO, accel=ACCEL)
    n = 2

    r = benchmark.pedantic(lambda: oracle_monte_carlo(traj, truth, MODEL, GNSS_1HZ, n_runs=n, seed=0),
                           rounds=1, iterations=1, warmup_rounds=0)
    assert r.position_error.shape == (n, len(r.times), 3) and len(r.times) == int(traj.duration)
    assert bool(torch.isfinite(r.covariance).all())
    if benchmark.stats is not None:
        benchmark.extra_info["replicate_steps_per_s"] = n * steps(traj) / benchmark.stats.stats.min


# --- the filter alone, against a dense batched EKF of the same model ---------------------------------------------
# Both filters run the same loop on the same measured IMU samples and GNSS fixes (position, 1 Hz): propagation at
# every IMU sample, a Joseph-form update at every fix. No noise sampling, no outputs: only the filter's work.

GYRO_15 = WN(1e-6) + gm(200.0, 1e-4)
ACCEL_15 = WN(1e-4) + gm(100.0, 5e-3)
MODELS = {15: ImuModel(gyro=GYRO_15, accel=ACCEL_15), 24: MODEL}
ROWS = ("pn", "pe", "pd")
SIGMA_GNSS = 1.0  # m
_DENSE_RATE: dict = {}  # (states, B) -> replicate-steps/s of the dense filter, for the torch filter's speed-up


class DenseEKF:
    """The baseline: the error-state EKF of `torchins.ekf` written on the full covariance P (B, n, n).

    Every step forms the dense transition F = I + dt A (B, n, n) and the process noise Q (B, n, n) and computes
    P' = F P F^T + Q with two batched GEMMs; updates in Joseph form from a Cholesky factor of the innovation
    covariance; the same feedback and reset. Only what the benchmark models need (no QN cross-covariance).
    """

    def __init__(self, ss, dt: float, g: float):
        assert not ss.has_cross
        self.ss, self.dt, self.g, self.S = ss, dt, g, ss.n
        self.n = 9 + ss.n
        C = ss.selection()
        self.CT = C.T
        F = torch.eye(self.n)
        F[0:3, 3:6] = dt * torch.eye(3)
        F[6:9, 9:] = -dt * C[:3]
        F[9:, 9:] = torch.diag(ss.phi)
        self.F0, self.Ca = F, -dt * C[3:]  # (n, n), (3, S)
        Q = torch.zeros(self.n, self.n)
        Q[6:9, 6:9] = torch.diag(dt * dt * ss.white[:3])
        Q[9:, 9:] = torch.diag(ss.q)
        self.Q0, self.wa = Q, dt * dt * ss.white[3:]

    def start(self, p, v, R, P):
        return p, v, R, self.ss.x0.expand(p.shape[0], self.S), P

    def propagate(self, st, gyro, accel):
        p, v, R, x, P = st
        dt, B = self.dt, p.shape[0]
        e = x @ self.CT
        w, f = gyro - e[:, :3], accel - e[:, 3:]
        E = so3.exp(w * dt)
        F = self.F0.repeat(B, 1, 1)
        F[:, 3:6, 6:9] = -dt * R @ so3.hat(f)
        F[:, 3:6, 9:] = R @ self.Ca
        F[:, 6:9, 6:9] = E.mT
        Q = self.Q0.repeat(B, 1, 1)
        Q[:, 3:6, 3:6] = (R * self.wa) @ R.mT
        P = torch.baddbmm(Q, torch.bmm(F, P), F.mT)
        a = (R @ f[:, :, None])[:, :, 0] + torch.tensor([0.0, 0.0, self.g])
        x = x * self.ss.phi + self.ss.drift if self.ss.has_drift else x * self.ss.phi
        return p + v * dt, v + a * dt, R @ E, x, P

    def update(self, st, y, H, Rm):
        p, v, R, x, P = st
        PH = P @ H.T
        L = torch.linalg.cholesky(H @ PH + Rm)
        K = torch.cholesky_solve(PH.mT, L).mT  # (B, n, m)
        A = torch.eye(self.n) - K @ H
        P = A @ P @ A.mT + K @ Rm @ K.mT
        dx = (K @ (y - p)[:, :, None])[:, :, 0]  # position rows: h(x) = p
        return (p + dx[:, :3], v + dx[:, 3:6], R @ so3.exp(dx[:, 6:9]), x + dx[:, 9:], 0.5 * (P + P.mT))

    @staticmethod
    def covariance(st):
        return st[4]


def _filter_problem(states: int, B: int, duration: float):
    """Filter, measured IMU samples (T, B, 3) x 2, fix epochs and fixes (J, B, 3) and the start of B replicates."""
    traj = figure_eight(duration=duration, freq=100.0)
    gyro, accel = imu_from_trajectory(traj)
    p_ref, v_ref, R_ref = reference_states(traj)
    T = gyro.shape[0]
    gen = torch.Generator().manual_seed(1)
    gyro = gyro[:, None] + 1e-3 * torch.randn(T, B, 3, generator=gen)
    accel = accel[:, None] + 1e-2 * torch.randn(T, B, 3, generator=gen)
    fix_epochs = list(range(100, T + 1, 100))  # 1 Hz; epoch k follows IMU sample k - 1
    fixes = p_ref[fix_epochs][:, None] + SIGMA_GNSS * torch.randn(len(fix_epochs), B, 3, generator=gen)
    start = (p_ref[0].expand(B, 3), v_ref[0].expand(B, 3), R_ref[0].expand(B, 3, 3))
    return build_state_space(MODELS[states]), gyro, accel, fix_epochs, fixes, start


def _run_filter(kind: str, ss, gyro, accel, fix_epochs, fixes, start):
    """The loop: the IMU samples up to each fix propagate (`ErrorStateEKF.propagate_many`: batched over time for
    small batches), every fix updates; returns (final state, full covariance)."""
    ekf = (ErrorStateEKF if kind == "torch" else DenseEKF)(ss, 0.01, GRAVITY)
    B = gyro.shape[1]
    P0 = torch.block_diag(torch.from_numpy(InitialError().covariance()), torch.diag(ss.p0))
    H = torch.zeros(3, ekf.n)
    H[:, :3] = torch.eye(3)
    Rm = SIGMA_GNSS**2 * torch.eye(3)
    if kind == "torch":
        st = make_state(*start, ss.x0.expand(B, ss.n), P0.expand(B, -1, -1))
    else:
        st = ekf.start(*start, P0.expand(B, -1, -1))
    k0 = 0
    for j, k in enumerate([*fix_epochs, gyro.shape[0]]):  # IMU samples k0 .. k - 1 take epoch k0 to epoch k
        if kind == "torch":
            st = ekf.propagate_many(st, gyro[k0:k], accel[k0:k])
        else:
            for i in range(k0, k):
                st = ekf.propagate(st, gyro[i], accel[i])
        if j < len(fix_epochs):
            st = (ekf.innovation_update(st, fixes[j] - st.p, H, Rm)[0] if kind == "torch"
                  else ekf.update(st, fixes[j], H, Rm))
        k0 = k
    return st, st.covariance() if kind == "torch" else st[4]


@pytest.mark.parametrize("B", [1, 64, 1024])
@pytest.mark.parametrize("states", [15, 24])
@pytest.mark.parametrize("kind", ["dense", "torch"])
def test_bench_filter_vs_dense(benchmark, kind, states, B):
    """`ErrorStateEKF` (block-sparse) and the dense baseline, float64, one thread: replicate-steps per second
    and per CPU second; the torch filter's speed-up over the dense one when both ran in this session. 3 s of
    flight (300 IMU samples, 3 fixes) when benchmarking, 1.2 s (120 samples, 1 fix) as a plain test."""
    prob = _filter_problem(states, B, 1.2 if benchmark.disabled else 3.0)
    T = prob[1].shape[0]
    cpu = []

    def go():
        c0 = time.process_time()
        out = _run_filter(kind, *prob)
        cpu.append(time.process_time() - c0)
        return out

    with intra_op_threads(1):
        st, P = benchmark.pedantic(go, rounds=1 if B < 1024 else 2, iterations=1, warmup_rounds=1)
    assert P.shape == (B, 9 + prob[0].n, 9 + prob[0].n) and bool(torch.isfinite(P).all())
    if benchmark.stats is not None:
        rate = B * T / benchmark.stats.stats.min
        benchmark.extra_info["replicate_steps_per_s"] = rate
        benchmark.extra_info["replicate_steps_per_cpu_s"] = B * T / min(cpu)
        if kind == "dense":
            _DENSE_RATE[states, B] = rate
        elif (states, B) in _DENSE_RATE:
            benchmark.extra_info["speedup_vs_dense"] = rate / _DENSE_RATE[states, B]


@pytest.mark.parametrize("states", [15, 24])
def test_dense_baseline_is_the_same_filter(states):
    """The baseline computes what `ErrorStateEKF` computes (else the comparison means nothing): same nominal
    states and covariance after propagations and two updates, to rounding."""
    prob = _filter_problem(states, 3, 2.3)
    (p, v, R, x, _), P = _run_filter("dense", *prob)
    st, P_t = _run_filter("torch", *prob)
    for a, b in ((st.p, p), (st.v, v), (st.R, R), (st.x, x)):
        torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-12)
    scale = P.diagonal(0, 1, 2).sqrt()
    torch.testing.assert_close(P_t / (scale[:, :, None] * scale[:, None]), P / (scale[:, :, None] * scale[:, None]),
                               rtol=0, atol=1e-10)
