"""Random streams are reproducible and independent of batch composition and chunking."""
import pytest
import torch
from scipy import stats

from torchins.errors import TorchinsError
from torchins.rng import NormalStream, derive_seed


def test_window_is_independent_of_chunking_and_batch():
    s = NormalStream(7, "gyro", channels=3, block=64)
    whole = s.normal([0, 1, 2, 3], 0, 300)
    parts = torch.cat([s.normal([0, 1, 2, 3], a, b - a) for a, b in [(0, 5), (5, 64), (64, 200), (200, 300)]], 1)
    assert torch.equal(whole, parts)
    assert torch.equal(s.normal([3, 1], 0, 300), whole[[3, 1]])


def test_tags_seeds_and_replicates_give_independent_standard_normals():
    n = 20000
    a = NormalStream(1, "a", 1, block=4096).normal([0], 0, n)[0, :, 0]
    b = NormalStream(1, "b", 1, block=4096).normal([0], 0, n)[0, :, 0]
    c = NormalStream(2, "a", 1, block=4096).normal([0], 0, n)[0, :, 0]
    d = NormalStream(1, "a", 1, block=4096).normal([1], 0, n)[0, :, 0]
    for x in (a, b, c, d):
        assert stats.kstest(x.numpy(), "norm").pvalue > 1e-4
    # correlation of independent N(0,1) pairs has sd 1/sqrt(n): 5 sd bound
    for x, y in [(a, b), (a, c), (a, d)]:
        assert abs(float(torch.corrcoef(torch.stack((x, y)))[0, 1])) < 5 / n**0.5


def test_derive_seed_is_stable_and_distinguishes_keys():
    assert derive_seed(1, "x", 2) == derive_seed(1, "x", 2)
    assert len({derive_seed(1, "x", i) for i in range(1000)}) == 1000
    assert derive_seed(1, "x") != derive_seed(1, "y")
    assert 0 <= derive_seed(2**70, "z") < 2**63


def test_bad_seed_is_rejected():
    with pytest.raises(TorchinsError, match="seed"):
        NormalStream(-1, "x", 1)
    with pytest.raises(TorchinsError, match="seed"):
        NormalStream(1.5, "x", 1)


@pytest.fixture(params=["native", "numpy"])
def generator(request, monkeypatch):
    import torchins.rng as rng

    if request.param == "native":
        if rng.native_library() is None:
            pytest.skip("native kernels unavailable")
    else:
        monkeypatch.setattr(rng, "native_library", lambda: None)
    return request.param


def test_both_generators_are_chunk_invariant(generator):
    test_window_is_independent_of_chunking_and_batch()
    s = NormalStream(3, "w", channels=2)
    assert torch.equal(s.normal([5], 4000, 200, dtype=torch.float32), s.normal([5], 4000, 200, dtype=torch.float32))


def test_native_normals_are_standard_normal_in_bulk_and_in_the_tail():
    """4e6 draws from the native ziggurat: binned frequencies (chi-square), moments and both tail regions."""
    import numpy as np

    import torchins.rng as rng

    if rng.native_library() is None:
        pytest.skip("native kernels unavailable")
    x = NormalStream(12, "bulk", 4).normal(list(range(250)), 0, 4000).numpy().ravel()
    n = x.size
    # 200 equiprobable bins: the statistic is chi-square(199); its 1 - 1e-6 quantile
    edges = stats.norm.ppf(np.linspace(0, 1, 201)[1:-1])
    counts = np.bincount(np.searchsorted(edges, x), minlength=200)
    chi2 = float(((counts - n / 200) ** 2 / (n / 200)).sum())
    assert chi2 < stats.chi2.ppf(1 - 1e-6, 199)
    # moments: sd of the sample mean 1/sqrt(n), of the variance sqrt(2/n), of the 4th moment sqrt(96/n)
    assert abs(x.mean()) < 5 / n**0.5
    assert abs(x.var() - 1) < 5 * (2 / n) ** 0.5
    assert abs((x**4).mean() - 3) < 5 * (96 / n) ** 0.5
    # the tail beyond the ziggurat's base r = 3.654 is drawn by a separate method; Poisson 5-sd bounds
    for thr in (3.6541528853610088, 4.5):
        p = 2 * stats.norm.sf(thr)
        k = int((np.abs(x) > thr).sum())
        assert abs(k - n * p) < 5 * (n * p) ** 0.5 + 1, thr


def test_float32_native_values_are_rounded_float64_draws():
    import torchins.rng as rng

    if rng.native_library() is None:
        pytest.skip("native kernels unavailable")
    s = NormalStream(1, "r", 3)
    assert torch.equal(s.normal([0, 4], 10, 50, dtype=torch.float32), s.normal([0, 4], 10, 50).float())
