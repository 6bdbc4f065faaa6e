"""Sampling throughput of a 3-axis WN + 3 AR1 + RW model (run with --benchmark-enable for timings).

Throughput counts output samples B * T * 3 per second. The second benchmark replays pre-drawn normals, to
separate the recursions and sums from the cost of drawing the normals (torchins.rng.NormalStream). The third
times the native generator's vector kernel against its scalar reference in the same process.
"""
import ctypes
import time

import numpy as np
import pytest
import torch

from torchins.processes import AR1, RW, WN, SensorModel, Sum

MODEL = SensorModel(Sum([WN(1e-6), AR1(0.3, 1e-8), AR1(0.99, 1e-9), AR1(0.99999, 1e-12), RW(1e-14)]))
T = 10**6


def _stats_min(benchmark):
    stats = getattr(benchmark, "stats", None)
    return stats.stats.min if stats is not None and getattr(stats, "stats", None) is not None else None


def _report(benchmark, x):
    assert x.shape == (1, T, 3) and x.dtype == torch.float64
    assert bool(torch.isfinite(x).all())
    best = _stats_min(benchmark)
    if best is not None:
        benchmark.extra_info["output_Msamples_per_s"] = x.numel() / best / 1e6
        benchmark.extra_info["threads"] = torch.get_num_threads()


def test_bench_sample_1e6_per_axis(benchmark):
    x = benchmark.pedantic(MODEL.sample, args=(1, T), kwargs=dict(seed=0, tag="bench"), rounds=3, iterations=1)
    _report(benchmark, x)


class _Replay:
    """Stands in for the NormalStream of a sampler: returns slices of normals drawn beforehand."""

    def __init__(self, z):
        self.z = z

    def normal(self, ids, t0, n, dtype, device):
        # a fresh copy, as NormalStream returns on CPU: the sampler works in place on what it gets
        return torch.from_numpy(self.z[:, t0 : t0 + n].numpy().copy())


def test_bench_sample_without_drawing_normals(benchmark):
    s0 = MODEL.sampler([0], 0, "bench")
    z = s0._innov.normal([0], 0, T + 4096, dtype=torch.float64, device="cpu")
    ref = MODEL.sample([0], 2 * 4096, seed=0, tag="bench")  # replaying the same normals gives the same values

    def run():
        s = MODEL.sampler([0], 0, "bench", horizon=T)
        s._innov = _Replay(z)
        s._native = None  # the numpy/torch operations (the compiled sampler draws its own normals)
        return s.next(T)

    x = benchmark.pedantic(run, rounds=3, iterations=1)
    # the compiled sampler's sequential recursion and the blocked scan differ by rounding only
    torch.testing.assert_close(x[:, : ref.shape[1]], ref, rtol=1e-12, atol=1e-12 * float(ref.abs().max()))
    _report(benchmark, x)


def test_bench_native_normals_vector_against_scalar(benchmark):
    """The normals of the first benchmark (15 channels, 245 blocks, one thread) by the window kernel; the kernel
    of single values draws the same values, timed in the same process for the ratio."""
    import torchins.rng as rng
    from torchins.native import pointer

    lib = rng.native_library()
    if lib is None:
        pytest.skip("native kernels unavailable")
    ch, block = 15, 4096
    stream = rng.NormalStream(0, "bench", ch, block)
    keys = stream.block_keys([0], 0, T)
    nb = keys.shape[1]
    vec, ref = np.empty((nb * block, ch)), np.empty((nb, block * ch))
    i64 = ctypes.c_int64

    def vector():
        assert lib.tins_normals(i64(1), i64(ch), i64(block), i64(0), i64(nb * block), pointer(keys), i64(nb),
                                i64(nb), pointer(vec), i64(vec.size)) == 0

    def scalar():
        for b in range(nb):
            lib.tins_counter_normals(ctypes.c_uint64(int(keys[0, b])), i64(0), i64(block * ch), pointer(ref[b]))

    benchmark.pedantic(vector, rounds=3, iterations=1)
    scalar_s = []
    for _ in range(3 if _stats_min(benchmark) is not None else 1):
        tic = time.perf_counter()
        scalar()
        scalar_s.append(time.perf_counter() - tic)
    assert np.array_equal(vec.reshape(nb, block * ch), ref)
    best = _stats_min(benchmark)
    if best is not None:
        benchmark.extra_info["vector_Mnormals_per_s"] = vec.size / best / 1e6
        benchmark.extra_info["scalar_Mnormals_per_s"] = vec.size / min(scalar_s) / 1e6
        benchmark.extra_info["vector_over_scalar"] = min(scalar_s) / best
