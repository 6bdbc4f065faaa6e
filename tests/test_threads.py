"""Thread policy: library calls run on one intra-op thread, explicit requests win, nothing leaks out of a call,
and blocks in concurrent Python threads leave every thread (and threads started later) at its own count."""
import threading

import numpy as np
import pytest
import torch

from torchins import metrics, navigation_errors, so3, threads
from torchins.aiding import GNSS
from torchins.budget import error_budget
from torchins.calibration.gmwm import gmwm
from torchins.calibration.variance import allan_variance, wavelet_variance
from torchins.errors import TorchinsError
from torchins.generators import figure_eight
from torchins.montecarlo import monte_carlo
from torchins.options import RunOptions
from torchins.processes import AR1, RW, WN
from torchins.statespace import ImuModel

MODEL = ImuModel(gyro=WN(1e-6) + AR1(0.99, 1e-10), accel=WN(1e-4) + RW(1e-12))
PROCESS = 2  # the count the process runs at in these tests: any count other than the library's


@pytest.fixture(autouse=True)
def process_count():
    """Run each test with the process at PROCESS threads (seed of new threads included), restore after."""
    before = torch.get_num_threads()
    torch.set_num_threads(PROCESS)
    yield
    torch.set_num_threads(before)


def _fresh_thread_count() -> int:
    out = []
    t = threading.Thread(target=lambda: out.append(torch.get_num_threads()))
    t.start()
    t.join()
    return out[0]


def test_policy_default_explicit_and_bad_counts():
    assert threads.policy() == threads.LIBRARY_THREADS == 1
    assert threads.policy(3) == 3
    with threads.intra_op(3) as n:
        assert n == 3 == torch.get_num_threads() == threads.policy()
        with threads.intra_op() as m:  # a library block inside an explicit one keeps the caller's count
            assert m == 3 == torch.get_num_threads()
    with threads.intra_op() as n:
        assert n == 1 == torch.get_num_threads()
    assert torch.get_num_threads() == PROCESS
    for bad in (0, -1, 1.5, True, "2"):
        with pytest.raises(TorchinsError, match=r"wavelet_variance: threads = .*expected an integer >= 1"):
            wavelet_variance(np.arange(64.0), 1.0, threads=bad)


def test_library_call_runs_on_the_policy_count_and_restores():
    seen = []
    probe = threads.library_call(lambda: seen.append(torch.get_num_threads()))
    probe()
    with threads.intra_op(2):
        probe()
    assert seen == [1, 2] and torch.get_num_threads() == PROCESS


def test_a_block_restores_after_an_exception():
    with pytest.raises(RuntimeError):
        with threads.intra_op(3):
            raise RuntimeError("inside")
    assert torch.get_num_threads() == PROCESS and threads.policy() == 1


@pytest.mark.parametrize("first_out", ["main", "other"])
def test_overlapping_blocks_in_two_threads(first_out):
    """Two library blocks overlap in two Python threads: each runs at its own count throughout; afterwards the
    main thread and threads started later are back at the process count, whichever block closed first."""
    entered, main_done, other_done = threading.Barrier(2), threading.Event(), threading.Event()
    seen = {}

    def other():
        with threads.intra_op(3):
            entered.wait()
            seen["other_in"] = torch.get_num_threads()
            if first_out == "main":
                main_done.wait()
        other_done.set()
        seen["other_after"] = torch.get_num_threads()

    t = threading.Thread(target=other)
    with threads.intra_op():
        t.start()
        entered.wait()
        if first_out == "other":
            other_done.wait()
        seen["main_in"] = torch.get_num_threads()
    main_done.set()
    t.join()
    assert seen["main_in"] == 1 and seen["other_in"] == 3
    assert torch.get_num_threads() == PROCESS and _fresh_thread_count() == PROCESS
    # the other thread was started inside the main block: torch seeded it with 1, which its block restores
    # when it closes first; when it closes last it is left at the count the first block found
    assert seen["other_after"] == (1 if first_out == "other" else PROCESS)


def test_pool_workers_run_one_thread():
    from torchins.study.executor import process_pool

    with process_pool(1) as pool:
        assert pool.submit(threads.current).result(timeout=300) == 1


@pytest.fixture(scope="module")
def flight():
    return figure_eight(duration=3.0, freq=50.0, altitude_amplitude=3.0)


def _entry_points(flight):
    rng = np.random.default_rng(0)
    x = rng.standard_normal((2, 4096))
    R = so3.exp(torch.as_tensor(rng.standard_normal((64, 3))))
    gnss = GNSS(rate=1.0)
    res = monte_carlo(flight, truth=MODEL, filter_model=MODEL, aiding=gnss, n_runs=2, seed=3,
                      options=RunOptions(workers=2, chunk_size=1, backend="torch"))
    return {
        "wavelet_variance": lambda: wavelet_variance(x, 100.0),
        "wavelet_variance robust": lambda: wavelet_variance(x[0], 100.0, robust=True),
        "allan_variance": lambda: allan_variance(x, 100.0),
        "gmwm": lambda: gmwm(x[0], WN(1.0), freq=100.0, n_starts=4),
        "so3.log": lambda: so3.log(R),
        "metrics.nees": lambda: metrics.nees(res),
        "metrics.average_nees": lambda: metrics.average_nees(res),
        "metrics.coverage": lambda: metrics.coverage(res),
        "navigation_errors.components": lambda: navigation_errors.components(res),
        "monte_carlo": lambda: monte_carlo(flight, truth=MODEL, filter_model=MODEL, aiding=gnss, n_runs=2, seed=3,
                                           options=RunOptions(workers=2, chunk_size=1)),
        "monte_carlo threads=2": lambda: monte_carlo(flight, truth=MODEL, filter_model=MODEL, aiding=gnss,
                                                     n_runs=1, seed=3, options=RunOptions(threads=2)),
        "error_budget": lambda: error_budget(flight, truth=MODEL, filter_model=MODEL, gnss=gnss),
    }


def test_entry_points_leave_the_count_unchanged(flight):
    for name, call in _entry_points(flight).items():
        call()
        assert torch.get_num_threads() == PROCESS, name
        assert _fresh_thread_count() == PROCESS, name
