"""The numba port of the compiled filter (experiments/numba_ekf.py: numba evaluated as the fast path, kept with its
benchmark) against the C kernel, on the same inputs."""
import os
import pathlib
import stat
import subprocess
import sys

import numpy as np
import pytest
import torch

pytest.importorskip("numba")

EXPERIMENTS = pathlib.Path(__file__).resolve().parent.parent / "experiments"
sys.path.insert(0, str(EXPERIMENTS))

from torchins import so3  # noqa: E402
from torchins.ekf import ErrorStateEKF  # noqa: E402
from torchins.native import LANES, unavailable  # noqa: E402
from torchins.native.filter import NativeFilter, as_c  # noqa: E402
from torchins.processes import AR1, DR, QN, RC, RW, WN  # noqa: E402
from torchins.statespace import ImuModel, build_state_space  # noqa: E402

# every process kind, a cross-covariance (QN), drift (DR) and a fast AR1 whose decay restarts the lazy form
MODEL = ImuModel(gyro=[WN(1e-6) + AR1(0.995, 1e-10) + RW(1e-14), WN(1e-6) + QN(1e-9), WN(2e-6) + RC(1e-8) + AR1(0.5, 1e-9)],
                 accel=[WN(1e-4) + AR1(0.99, 1e-7) + QN(1e-7), WN(1e-4) + DR(1e-7) + AR1(0.9, 1e-6), WN(3e-4)])
ROWS = ("pn", "pe", "pd", "vn", "alt")
SIGMAS = (0.5, 0.6, 0.8, 0.05, 0.4)


def problem(B=LANES + 3, T=400):
    """A NativeFilter and the inputs of its `run`: random initial states, a smooth IMU signal (T, 6), IMU noise
    (B, T, 3) x 2, fixes at steps with repeats, before the first sample and across an outage."""
    dt, g = 0.01, 9.80665
    ss = build_state_space(MODEL)
    gen = torch.Generator().manual_seed(7)
    randn = lambda *shape: torch.randn(*shape, generator=gen, dtype=torch.float64)  # noqa: E731
    t = torch.arange(T, dtype=torch.float64)[:, None] * dt
    phase = torch.tensor([0.0, 1.0, 2.0])
    imu = torch.cat([0.2 * torch.sin(t + phase), torch.tensor([0.3, -0.2, -g]) + 0.5 * torch.cos(2 * t + phase)], 1)
    noise = (1e-3 * randn(B, T, 3), 1e-2 * randn(B, T, 3))
    p, v, R = randn(B, 3), randn(B, 3), so3.exp(0.3 * randn(B, 3))
    P0nav = torch.diag(torch.tensor([1.0, 1, 2, 0.1, 0.1, 0.2, 1e-4, 1e-4, 4e-4], dtype=torch.float64))
    fix_step = np.array([-1, -1, 5, 5, 30, 390], dtype=np.int64)
    out_step = np.array([-1, 0, 5, 200, 362, 363, 369, 399], dtype=np.int64)
    y = randn(B, len(fix_step), len(ROWS))
    ekf = ErrorStateEKF(ss, dt, g)
    nf = NativeFilter(ss, dt, g, [(ekf.measurement_matrix(ROWS)[:, :9], SIGMAS)])
    start = (p, v, R, ss.x0.expand(B, ss.n), torch.block_diag(P0nav, torch.diag(ss.p0)))
    return nf, start, dict(noise=noise, imu=as_c(imu), fix_step=fix_step, ytrue=as_c(y.mean(0)),
                           ynoise=as_c(y - y.mean(0)), out_step=out_step)


def outputs(nf, B, E):
    S = nf.S
    return dict(p=np.empty((B, E, 3)), v=np.empty((B, E, 3)), R=np.empty((B, E, 3, 3)), x=np.empty((B, E, S)),
                cov=np.empty((B, E, 6, 6)), var=np.empty((B, E, S)))


def run_split(runner, nf, start, a, bounds):
    """Outputs and final group state of `runner` (the C `NativeFilter.run` or `numba_ekf.run`) over the calls
    [bounds[i], bounds[i + 1])."""
    B, fix_step, out_step = start[0].shape[0], a["fix_step"], a["out_step"]
    state, o = nf.start(*start), outputs(nf, B, len(out_step))
    for lo, hi in zip(bounds[:-1], bounds[1:]):
        f = (fix_step < hi) & ((fix_step >= lo) | (lo == 0))
        e = (out_step < hi) & ((out_step >= lo) | (lo == 0))
        noise = tuple(x[:, lo:hi] for x in a["noise"])
        runner(state, B, noise, a["imu"][lo:hi], fix_step[f] - lo, as_c(a["ytrue"][f]), as_c(a["ynoise"][:, f]),
               out_step[e] - lo, int(np.argmax(e)), o)
    return o, state


@pytest.mark.skipif(unavailable() is not None, reason=f"C kernels unavailable: {unavailable()}")
def test_numba_kernel_equals_c_kernel():
    import numba_ekf

    nf, start, a = problem()
    c_out, c_state = run_split(nf.run, nf, start, a, [0, 400])
    n_out, n_state = run_split(lambda *args: numba_ekf.run(nf, *args), nf, start, a, [0, 370, 400])
    assert float(np.abs(c_out["p"][:, -1] - start[0].numpy()).max()) > 0.1  # the run moved the states
    for k, x in c_out.items():
        np.testing.assert_allclose(n_out[k], x, rtol=1e-12, atol=1e-12 * np.abs(x).max(), err_msg=k)
    np.testing.assert_allclose(n_state, c_state, rtol=1e-12, atol=1e-12 * np.abs(c_state).max())


def test_numba_cache_folder_is_private(tmp_path):
    """numba's cache is made 0700 inside TORCHINS_CACHE; a planted folder others may write is refused."""
    env = dict(os.environ, TORCHINS_CACHE=str(tmp_path / "c"), PYTHONPATH=os.pathsep.join(sys.path))
    code = f"import sys; sys.path.insert(0, {str(EXPERIMENTS)!r}); import numba, numba_ekf as m; print(numba.config.CACHE_DIR)"
    res = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    folder = tmp_path / "c" / "numba"
    assert res.stdout.strip() == str(folder)
    assert stat.S_IMODE(os.stat(folder).st_mode) == 0o700

    planted = tmp_path / "p"
    (planted / "numba").mkdir(parents=True, mode=0o700)
    os.chmod(planted / "numba", 0o777)
    env["TORCHINS_CACHE"] = str(planted)
    res = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert res.returncode != 0
    assert f"{planted / 'numba'}: the kernel cache folder is writable by others (mode 777)" in res.stderr
