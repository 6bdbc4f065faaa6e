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
