"""Sampling throughput of a 3-axis WN + 3 AR1 + RW model (run with --benchmark-enable for timings).

Throughput counts output samples B * T * 3 per second. The second benchmark replays pre-drawn normals, to
separate the recursions and sums from the cost of drawing the normals (torchins.rng.NormalStream).
"""
import torch

from torchins.processes import AR1, RW, WN, SensorModel, Sum

MODEL = SensorModel(Sum([WN(1e-6), AR1(0.3, 1e-8), AR1(0.99, 1e-9), AR1(0.99999, 1e-12), RW(1e-14)]))
T = 10**6


def _report(benchmark, x):
    assert x.shape == (1, T, 3) and x.dtype == torch.float64
    assert bool(torch.isfinite(x).all())
    stats = getattr(benchmark, "stats", None)
    if stats is not None and getattr(stats, "stats", None) is not None:
        benchmark.extra_info["output_Msamples_per_s"] = x.numel() / stats.stats.min / 1e6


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
