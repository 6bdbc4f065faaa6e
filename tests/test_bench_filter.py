"""Throughput of the Monte-Carlo filter (replicate-steps per second) against the NumPy reference, 24 states.

Run with `python -m pytest tests/test_bench_filter.py --benchmark-enable`; each benchmark stores its
replicate-steps/s in `extra_info`. Without --benchmark-enable every case runs once as a plain test.
The model: gyro WN + 2 AR1 and accel WN + 3 AR1 per axis, 9 + 6 + 9 = 24 states; GNSS position at 1 Hz;
10 s figure-eight at 100 Hz (999 IMU samples; 2 s without --benchmark-enable). End to end: noise sampling,
filter, outputs.
"""
import math

import pytest
import torch
from oracle import oracle_monte_carlo

from torchins.aiding import GNSS
from torchins.generators import figure_eight
from torchins.montecarlo import monte_carlo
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
    assert r.position_error.shape == (B, len(r.times), 3) and len(r.times) == int(traj.duration) and bool(torch.isfinite(r.covariance).all())
    if benchmark.stats is not None:
        benchmark.extra_info["replicate_steps_per_s"] = B * steps(traj) / benchmark.stats.stats.min


def test_bench_numpy_oracle(benchmark, traj):
    truth = ModelNoise(gyro=GYRO, accel=ACCEL)
    n = 2

    r = benchmark.pedantic(lambda: oracle_monte_carlo(traj, truth, MODEL, GNSS_1HZ, n_runs=n, seed=0),
                           rounds=1, iterations=1, warmup_rounds=0)
    assert r.position_error.shape == (n, len(r.times), 3) and len(r.times) == int(traj.duration) and bool(torch.isfinite(r.covariance).all())
    if benchmark.stats is not None:
        benchmark.extra_info["replicate_steps_per_s"] = n * steps(traj) / benchmark.stats.stats.min
