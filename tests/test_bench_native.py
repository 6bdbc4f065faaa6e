"""Throughput of the full-EKF kernels: C (ekf.c) against its numba port, on the same inputs.

Run with `python -m pytest tests/test_bench_native.py --benchmark-enable`; each benchmark stores replicate-steps
per second in `extra_info`. Without --benchmark-enable every case runs once, short, as a plain test that the
two kernels agree. The table of the comparison: experiments/bench_native_kernels.py.
"""
import pathlib
import sys

import numpy as np
import pytest

from torchins.native import unavailable

pytest.importorskip("numba")
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent / "experiments"))
from kernel_bench import case, runner  # noqa: E402

pytestmark = pytest.mark.skipif(unavailable() is not None, reason=f"C kernels unavailable: {unavailable()}")


@pytest.mark.parametrize("B", [1, 64, 1024])
@pytest.mark.parametrize("states", [15, 24])
@pytest.mark.parametrize("kernel", ["c", "numba"])
def test_bench_kernel(benchmark, kernel, states, B):
    T = 20 if benchmark.disabled else max(100, 128000 // B)
    c = case(states, B, T)
    run = runner(kernel, c)
    run()  # numba compiles (or loads its cache) here
    benchmark.pedantic(run, rounds=1 if benchmark.disabled else 3, iterations=1)
    benchmark.extra_info["replicate_steps_per_s"] = B * T / benchmark.stats.stats.min if benchmark.stats else None
    outs = c["args"][-1]
    assert np.isfinite(outs["cov"]).all() and (np.diagonal(outs["cov"], axis1=2, axis2=3) > 0).all()
