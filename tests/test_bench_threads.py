"""Intra-op threads of the small-tensor library calls, idle and with another process busy on a core (run with
--benchmark-enable for timings).

Each of the wavelet variance (1e6 samples), `so3.log` (1e5 rotations) and the NEES (500 runs x 200 epochs) runs
at 1 intra-op thread (the library's default) and at 2, with no extra load and with a busy-looping subprocess.
`extra_info` holds the CPU time per call (`time.process_time`, all of this process's threads): on a shared
machine it separates the work from the waiting. The results at 1 and 2 threads agree (checked every round).
"""
import subprocess
import sys
import time

import numpy as np
import pytest
import torch

from torchins import metrics, so3, threads
from torchins.calibration.variance import wavelet_variance
from torchins.results import MonteCarloResult


@pytest.fixture(params=["idle", "busy"])
def load(request):
    """"busy": a subprocess spinning on one core for the test's duration."""
    if request.param == "idle":
        yield "idle"
        return
    spin = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    time.sleep(0.2)  # let it start spinning
    try:
        yield "busy"
    finally:
        spin.kill()
        spin.wait()


def _result(N=500, E=200, seed=0) -> MonteCarloResult:
    rng = np.random.default_rng(seed)
    e = torch.as_tensor(rng.standard_normal((N, E, 6)))
    A = torch.as_tensor(rng.standard_normal((E, 6, 6)))
    cov = (A @ A.mT / 6 + 0.1 * torch.eye(6, dtype=torch.float64)).expand(N, E, 6, 6).contiguous()
    z = torch.zeros(N, E, 0, dtype=torch.float64)
    return MonteCarloResult(times=torch.arange(E, dtype=torch.float64), run_ids=torch.arange(N),
                            position_error=e[..., :3], velocity_error=torch.zeros(N, E, 3, dtype=torch.float64),
                            orientation_error=e[..., 3:], covariance=cov, sensor_states=z, sensor_variances=z)


NAMES = ["wavelet_variance", "so3.log", "nees"]


@pytest.fixture(scope="module")
def cases():
    """{name: (call, its result at one thread, the library's default)}."""
    rng = np.random.default_rng(1)
    x = torch.as_tensor(rng.standard_normal(10**6))
    R = so3.exp(torch.as_tensor(rng.standard_normal((10**5, 3))))
    res = _result()
    calls = {"wavelet_variance": lambda: wavelet_variance(x, 100.0).variance,
             "so3.log": lambda: so3.log(R),
             "nees": lambda: metrics.nees(res)}
    return {name: (fn, fn()) for name, fn in calls.items()}


@pytest.mark.parametrize("n_threads", [1, 2])
@pytest.mark.parametrize("name", NAMES)
def test_bench_small_tensor_calls(benchmark, cases, name, n_threads, load):
    (fn, reference), cpu = cases[name], []

    def timed():
        c0 = time.process_time()
        with threads.intra_op(n_threads):
            out = fn()
        cpu.append(time.process_time() - c0)
        return out

    out = benchmark.pedantic(timed, rounds=5, iterations=1, warmup_rounds=1)
    torch.testing.assert_close(out, reference, rtol=1e-12, atol=0.0)
    benchmark.extra_info.update(threads=n_threads, load=load, cpu_s_per_call_min=min(cpu),
                                cpu_s_per_call_median=float(np.median(cpu)))
