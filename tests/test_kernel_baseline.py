"""The vectorised NumPy EKF that the kernel benchmark (experiments/kernel_bench.py) uses as its baseline is the
filter of torchins.ekf: on the same inputs its final positions and covariances equal the torch filter's."""
import pathlib
import sys

import numpy as np
import pytest

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent / "experiments"))
from kernel_bench import case, runner  # noqa: E402


@pytest.mark.parametrize("states", [15, 24])
def test_numpy_baseline_is_the_torch_filter(states):
    c = case(states, B=3, T=250)
    p_np, P_np = runner("numpy", c)()
    p_t, P_t = runner("torch", c)()
    np.testing.assert_allclose(p_np, p_t, rtol=1e-9, atol=1e-9 * np.abs(p_t).max())
    np.testing.assert_allclose(P_np, P_t, rtol=1e-7, atol=1e-9 * np.abs(P_t).max())
