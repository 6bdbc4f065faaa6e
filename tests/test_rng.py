"""Random streams are reproducible and independent of batch composition and chunking."""
import json
import pathlib

import numpy as np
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


def test_both_generators_are_chunk_invariant(random_path):
    test_window_is_independent_of_chunking_and_batch()
    s = NormalStream(3, "w", channels=2)
    assert torch.equal(s.normal([5], 4000, 200, dtype=torch.float32), s.normal([5], 4000, 200, dtype=torch.float32))


def test_native_normals_are_standard_normal_in_bulk_and_in_the_tail():
    """4e6 draws from the native generator: binned frequencies (chi-square), moments and both tail regions."""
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
    # the tails, where the inverse CDF switches to its other approximations; Poisson 5-sd bounds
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


# ----------------------------------------------------------------------- the native generator in detail
VECTORS = pathlib.Path(__file__).with_name("rng_vectors.json")


def _native():
    import torchins.rng as rng

    lib = rng.native_library()
    if lib is None:
        pytest.skip("native kernels unavailable")
    return lib


def _native_block(lib, key: int, n: int, reference: bool = False) -> "np.ndarray":
    """Values 0..n-1 of the block of `key`: by the window kernel (one channel of a block of n samples) or by
    the kernel of single values (`tins_counter_normals`)."""
    import ctypes

    from torchins.native import pointer

    out = np.empty(n)
    i64 = ctypes.c_int64
    if reference:
        lib.tins_counter_normals(ctypes.c_uint64(key), i64(0), i64(n), pointer(out))
    else:
        keys = np.array([key], dtype=np.uint64)
        assert lib.tins_normals(i64(1), i64(1), i64(n), i64(0), i64(n), pointer(keys), i64(1), i64(1),
                                pointer(out), i64(n)) == 0
    return out


def _vectors() -> list[tuple[int, int, float]]:
    return [(int(k), int(j), float(v)) for k, j, v in json.loads(VECTORS.read_text())["values"]]


def test_shared_vectors_are_the_definition():
    """The table of (key, draw index) -> value was computed once from the definition (`counter_normals`: exact
    integer hashing, scipy's inverse CDF); it still is, and it reaches both tails and both sides of 1/2."""
    from torchins.rng import counter_normals

    vec = _vectors()
    got = np.array([counter_normals(k, j, 1)[0] for k, j, _ in vec])
    want = np.array([v for _, _, v in vec])
    np.testing.assert_allclose(got, want, rtol=1e-15, atol=0)
    assert want.min() < -3 and want.max() > 3 and len(vec) >= 20


def _devices() -> list[str]:
    devs = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])
    mps = getattr(torch.backends, "mps", None)
    return devs + (["mps"] if mps is not None and mps.is_available() else [])


@pytest.mark.parametrize("device", _devices())
def test_torch_definition_draws_the_shared_vectors_on_every_device(device):
    """The torch implementation (the path off the CPU and on a CPU without the kernels), on each device that
    exists here, against the shared table: one block per key, each value at its index in the block."""
    import torchins.rng as rng

    vec = _vectors()
    keys = torch.tensor([rng._as_int64(k) for k, _, _ in vec], dtype=torch.int64, device=device)[:, None]
    step = (torch.tensor([j for _, j, _ in vec], device=device)[:, None] + 1) * rng._as_int64(rng._GAMMA)
    z = torch.special.ndtri(rng._uniforms_for(torch.device(device))(keys, step)).cpu().numpy().ravel()
    np.testing.assert_allclose(z, [v for _, _, v in vec], rtol=1e-15, atol=1e-15)


def test_native_kernel_draws_the_shared_vectors():
    import ctypes

    from torchins.native import pointer

    lib, out = _native(), np.empty(1)
    for k, j, v in _vectors():
        lib.tins_counter_normals(ctypes.c_uint64(k), ctypes.c_int64(j), ctypes.c_int64(1), pointer(out))
        np.testing.assert_allclose(out[0], v, rtol=1e-15, atol=1e-15)


def test_same_seed_same_draws_with_and_without_the_kernels(monkeypatch):
    """The compiled path and the torch path on the CPU draw the same window, to rounding."""
    import torchins.rng as rng

    _native()
    s = NormalStream(11, "both", 5, block=300)
    native = s.normal([0, 3, 8], 250, 700)
    monkeypatch.setattr(rng, "native_library", lambda: None)
    torch.testing.assert_close(s.normal([0, 3, 8], 250, 700), native, rtol=1e-15, atol=1e-15)


def test_meta_device_draws_the_cpu_definition_shapes():
    """On the meta device (no values exist) the torch path builds the same computation: its result has the
    window's shape and dtype; the values of that computation are checked on every real device above."""
    z = NormalStream(1, "m", 2).normal([0, 1], 10, 20, device="meta")
    assert z.shape == (2, 20, 2) and z.device.type == "meta" and z.dtype == torch.float64


def test_native_windows_of_a_block_are_its_values_whatever_the_channel_count():
    import numpy as np

    lib = _native()
    for ch in (1, 3, 7, 15):
        s = NormalStream(4, "win", ch, block=300)
        whole = s.normal([2], 0, 900).numpy()[0]
        keys = s.block_keys([2], 0, 900)[0]
        for b in range(3):  # each block is the reference sequence, row-major (time, channel)
            seq = _native_block(lib, int(keys[b]), -(-300 * ch // 8) * 8, reference=True)[: 300 * ch]
            assert np.array_equal(whole[300 * b : 300 * (b + 1)].ravel(), seq)
        for t0, T in ((0, 1), (5, 61), (64, 64), (250, 500), (299, 2), (1, 898)):
            assert np.array_equal(s.normal([2], t0, T).numpy()[0], whole[t0 : t0 + T])


def test_native_values_are_the_definition_in_bulk():
    """The kernel computes its values in passes (central branch for all, tails compacted): over 20,000 values
    of three keys, starting off a pass boundary, they equal the definition (scipy's ndtri of the same uniforms)
    to one rounding, and values near 0 and in both tails are among them."""
    import ctypes

    import numpy as np

    from torchins.native import pointer
    from torchins.rng import counter_normals

    lib = _native()
    for key in (0, 12345, 2**64 - 59):
        got = np.empty(20_000)
        lib.tins_counter_normals(ctypes.c_uint64(key), ctypes.c_int64(5), ctypes.c_int64(20_000), pointer(got))
        want = counter_normals(key, 5, 20_000)
        np.testing.assert_allclose(got, want, rtol=4e-16, atol=4e-16)
        assert got.min() < -3.5 and got.max() > 3.5 and np.abs(got).min() < 1e-3


def _compile_sampler(tmp_path, extra: list[str]):
    """sampler.c alone, built with the library's flags plus `extra`, or None without a compiler."""
    import ctypes
    import os
    import pathlib
    import shutil
    import subprocess

    import torchins.native as native

    cc = os.environ.get("CC", "cc")
    if shutil.which(cc) is None:
        return None
    src = pathlib.Path(native.__file__).parent / "sampler.c"
    lib = tmp_path / f"sampler{len(list(tmp_path.iterdir()))}.so"
    res = subprocess.run([cc, *native.FLAGS, *extra, str(src), "-o", str(lib), "-lm"], capture_output=True)
    return ctypes.CDLL(str(lib)) if res.returncode == 0 else None


def test_native_values_do_not_depend_on_the_vector_width(tmp_path):
    """The AVX2 and the generic (no SIMD intrinsics) builds draw the values of the library's build."""
    import numpy as np

    lib = _native()
    want = np.concatenate([_native_block(lib, k, 8 * 4096) for k in (3, 99)])
    built = 0
    for extra in (["-mno-avx512f"], ["-mno-avx512f", "-mno-avx2"], ["-mno-avx512f", "-mno-avx2", "-mno-avx"]):
        other = _compile_sampler(tmp_path, extra)
        if other is not None:
            built += 1
            assert np.array_equal(np.concatenate([_native_block(other, k, 8 * 4096) for k in (3, 99)]), want)
    if not built:
        pytest.skip("no C compiler to build the other code paths")


def _native_bulk():
    """4e6 native draws: 250 replicates x 4000 samples x 4 channels, one block each, as (250, 16000) in block
    order (position p = 4 t + c)."""
    _native()
    return NormalStream(12, "bulk", 4).normal(list(range(250)), 0, 4000).numpy().reshape(250, 16000)


def _chi2_normal(x, bins: int) -> float:
    import numpy as np

    edges = stats.norm.ppf(np.linspace(0, 1, bins + 1)[1:-1])
    counts = np.bincount(np.searchsorted(edges, x.ravel()), minlength=bins)
    e = x.size / bins
    return float(((counts - e) ** 2 / e).sum())


def test_native_strided_positions_are_each_standard_normal():
    x = _native_bulk()
    for j in range(8):  # positions j mod 8, 500 000 values each; 50 equiprobable bins: chi-square(49), its 1 - 1e-6 quantile
        lane = x[:, j::8]
        assert _chi2_normal(lane, 50) < stats.chi2.ppf(1 - 1e-6, 49), j
        n = lane.size
        assert abs(lane.mean()) < 5 / n**0.5 and abs(lane.var() - 1) < 5 * (2 / n) ** 0.5, j


def test_native_draws_are_uncorrelated_across_positions():
    """Correlations of values and of squares: adjacent positions, positions j and k mod 8 side by side, and
    positions 8 apart. Each estimate of independent pairs has sd about
    1/sqrt(n); 5 sd bounds."""
    import numpy as np

    x = _native_bulk()

    def corr(a, b):
        return float(np.corrcoef(a.ravel(), b.ravel())[0, 1])

    pairs = [(x[:, :-1], x[:, 1:])]  # neighbours p, p + 1
    pairs += [(x[:, j::8], x[:, k::8]) for j, k in ((0, 1), (0, 7), (3, 4), (2, 6))]
    pairs += [(x[:, j::8][:, :-1], x[:, j::8][:, 1:]) for j in (0, 5)]
    for a, b in pairs:
        bound = 5 / a.size**0.5
        assert abs(corr(a, b)) < bound and abs(corr(a**2, b**2)) < bound


def test_native_values_do_not_depend_on_the_thread_count():
    """Normals and samples of one replicate (split by time blocks) and of several (split by replicates)."""
    from torchins.processes import AR1, QN, RW, WN, Sum

    _native()
    model = Sum([WN(1.0), QN(0.5), AR1(0.9, 1.0), RW(0.01)])
    s = NormalStream(5, "thr", 6)
    got = {}
    n0 = torch.get_num_threads()
    try:
        for threads in (1, 2, 3):
            torch.set_num_threads(threads)
            got[threads] = (s.normal([7], 1000, 60000), s.normal([1, 2, 3], 3, 30000),
                            model.sample([4], 70000, seed=3, tag="thr"), model.sample(3, 30000, seed=3, tag="t"),
                            model.sampler([9], 3, "thr", horizon=200000).next(150000))
    finally:
        torch.set_num_threads(n0)
    for threads in (2, 3):
        assert all(torch.equal(a, b) for a, b in zip(got[threads], got[1])), threads


def test_drawn_and_fused_sampler_kernels_agree():
    """The recursions over normals drawn beforehand (the threaded pipeline's path) equal the kernel that draws
    its own, from any offset."""
    import numpy as np

    import torchins.processes.sampling as P
    from torchins.native.sampling import NativeSampler
    from torchins.processes import AR1, DR, QN, RC, RW, WN, Sum

    _native()
    axes = [Sum([WN(1.0), AR1(0.5, 2.0), QN(0.3), DR(1e-3), RC(4.0)]), Sum([RW(0.1)]), Sum([AR1(0.99, 1.0)] * 9)]
    plan = P._Plan(axes)
    ns = NativeSampler(plan, 3, P.BLOCK)
    stream = NormalStream(8, "k", plan.n_innov)
    t0, T = 1234, 2 * P.BLOCK + 77
    keys = stream.block_keys([0], t0, T)
    init = [np.random.default_rng(0).standard_normal((1, k)) for k in (plan.n_rec, len(plan.qn_ch), len(plan.rc_sigma))]
    fused, drawn = np.zeros((1, T, 3)), np.zeros((1, T, 3))
    s1 = [a.copy() for a in init]
    ns.add(keys, t0, T, *s1, fused)
    s2 = [a.copy() for a in init]
    z = stream.normal([0], t0, T).numpy()[0]
    ns.add_drawn(z, t0, T, *(a[0] for a in s2), drawn[0])
    assert np.array_equal(fused, drawn)
    assert all(np.array_equal(a, b) for a, b in zip(s1, s2))


def test_derive_seeds_equals_derive_seed_elementwise():
    import numpy as np

    from torchins.rng import derive_seeds

    ids = np.array([0, 1, 5, 2**40 + 3, 2**63 + 7, 2**64 - 1], dtype=np.uint64)
    blocks = np.arange(0, 7, dtype=np.int64)
    got = derive_seeds(3, "gyro", ids[:, None], blocks[None])
    assert got.dtype == np.uint64 and got.shape == (6, 7)
    assert all(int(got[i, b]) == derive_seed(3, "gyro", int(ids[i]), b) for i in range(6) for b in range(7))
    # scalars after an array, and strings in any position
    got = derive_seeds("a", ids, "b", 9)
    assert [int(v) for v in got] == [derive_seed("a", int(i), "b", 9) for i in ids]
    assert int(derive_seeds(1, "x", 2)) == derive_seed(1, "x", 2)
    s = NormalStream(2**62, "acc", 3, block=10)
    assert s.block_keys([4, 0], 25, 40).tolist() == [[derive_seed(2**62, "acc", i, b) for b in range(2, 7)]
                                                     for i in (4, 0)]
    with pytest.raises(TorchinsError, match="derive_seeds"):
        derive_seeds(1, np.array([-1, 2]))
    with pytest.raises(TorchinsError, match="derive_seeds"):
        derive_seeds(1, np.array([0.5]))


def _counter(ids, t0, T, channels=3, dtype=torch.float64, seed=7, block=4096):
    return NormalStream(seed, "counter", channels, block)._normal_counter(ids, t0, T, dtype, torch.device("cpu"))


def test_counter_values_follow_their_definition():
    """Draw j of a block is SplitMix64 (the pure-Python `_splitmix64`) of key + j increments, through the
    inverse normal CDF (scipy's) of its top 53 bits; positions on both sides of a block boundary."""
    import numpy as np
    from scipy.special import ndtri

    import torchins.rng as rng

    ids, t0, T, C, bl = [0, 5, 9], 250, 20, 3, 256
    z = _counter(ids, t0, T, C, block=bl).numpy()
    keys = NormalStream(7, "counter", C, bl).block_keys(ids, t0, T)
    want = np.empty_like(z)
    for r in range(len(ids)):
        for t in range(T):
            s = t0 + t
            for c in range(C):
                x = rng._splitmix64((int(keys[r, s // bl - t0 // bl]) + ((s % bl) * C + c) * rng._GAMMA) & rng._MASK64)
                want[r, t, c] = ndtri(((x >> 11) + 0.5) * 2.0**-53)
    np.testing.assert_allclose(z, want, rtol=1e-13, atol=1e-15)
    assert np.array_equal(_counter(ids, t0, T, C, torch.float32, block=bl).numpy(), z.astype(np.float32))


def test_counter_normals_are_standard_normal_and_uncorrelated():
    """3e6 draws: 100 equiprobable bins (chi-square(99), its 1 - 1e-6 quantile), moments and the tail beyond
    4 sd with 5-sd bounds, and correlations (sd about 1/sqrt(n)) between neighbours in time, channel and
    replicate, across a block boundary."""
    import numpy as np

    x = _counter(list(range(200)), 3000, 5000, channels=3).numpy()
    v, n = x.ravel(), x.size
    assert _chi2_normal(v, 100) < stats.chi2.ppf(1 - 1e-6, 99)
    assert abs(v.mean()) < 5 / n**0.5
    assert abs(v.var() - 1) < 5 * (2 / n) ** 0.5
    assert abs((v**4).mean() - 3) < 5 * (96 / n) ** 0.5
    p = 2 * stats.norm.sf(4.0)
    assert abs(int((np.abs(v) > 4.0).sum()) - n * p) < 5 * (n * p) ** 0.5 + 1
    for a, b in ((x[:, :-1], x[:, 1:]), (x[..., 0], x[..., 1]), (x[:-1], x[1:])):
        bound = 5 / a.size**0.5
        assert abs(np.corrcoef(a.ravel(), b.ravel())[0, 1]) < bound
        assert abs(np.corrcoef(a.ravel() ** 2, b.ravel() ** 2)[0, 1]) < bound


def test_counter_windows_do_not_depend_on_chunking_batch_or_piece_size(monkeypatch):
    import torchins.rng as rng

    whole = _counter([1, 2, 3], 0, 9000)
    part = _counter([3, 1], 4000, 5000)
    assert torch.equal(part[0], whole[2, 4000:]) and torch.equal(part[1], whole[0, 4000:])
    monkeypatch.setattr(rng, "_COUNTER_PIECE", 100)  # many row pieces, fewer rows than a piece holds
    assert torch.equal(_counter([1, 2, 3], 0, 9000), whole)


def test_other_devices_draw_without_reading_values_back():
    """Off the CPU a window is a few kernels (no per-replicate loop, no host read): it runs on the meta device."""
    z = NormalStream(1, "meta", 6).normal(list(range(1000)), 100, 5000, dtype=torch.float32, device="meta")
    assert z.shape == (1000, 5000, 6) and z.dtype == torch.float32 and z.device.type == "meta"


def test_counter_uniforms_compiled_off_the_cpu_are_the_eager_bits(monkeypatch):
    """Off the CPU the integer mixing runs through torch.compile; its operations are exact, so the compiled
    and the eager functions must give the same bits (checked here by compiling for the CPU)."""
    import warnings

    import torchins.rng as rng

    keys = torch.from_numpy(NormalStream(3, "c", 4).block_keys(list(range(50)), 4000, 300).view("int64"))
    s = torch.arange(4000, 4300)
    step = ((s % 4096)[:, None] * 4 + torch.arange(4)) * rng._as_int64(rng._GAMMA) + rng._as_int64(rng._GAMMA)
    block = s // 4096 - 4000 // 4096
    eager = rng._uniforms(keys[:, block, None], step)
    monkeypatch.setattr(rng, "_FUSED", {})
    fused = rng._uniforms_for(torch.device("meta"))  # what a GPU gets: the compiled function
    with warnings.catch_warnings():
        warnings.filterwarnings("error", message="torchins: counter-based normals not compiled")  # no fallback
        assert torch.equal(fused(keys[:, block, None], step), eager)
    assert rng._FUSED["meta"] is fused
    assert bool(((eager > 0) & (eager < 1)).all())


def test_monte_carlo_results_do_not_depend_on_the_kernels(tmp_path):
    """A small Monte-Carlo run with the compiled kernels and with TORCHINS_NATIVE=0 (torch filter, torch
    normals): the same errors to rounding."""
    import os
    import subprocess
    import sys

    _native()
    code = ("import numpy as np, sys\n"
            "from torchins.aiding import GNSS\nfrom torchins.generators import figure_eight\n"
            "from torchins.montecarlo import monte_carlo\nfrom torchins.noise import ModelNoise\n"
            "from torchins.processes import AR1, RW, WN\nfrom torchins.statespace import ImuModel\n"
            "m = ImuModel(gyro=WN(1e-6) + AR1(0.99, 1e-9), accel=WN(1e-4) + RW(1e-10))\n"
            "r = monte_carlo(figure_eight(duration=3.0, freq=100.0), truth=ModelNoise(gyro=m.gyro, accel=m.accel),\n"
            "                filter_model=m, aiding=GNSS(rate=1.0), n_runs=3, seed=5, output_rate=10.0)\n"
            "np.save(sys.argv[1], r.position_error.numpy())\n")
    out = {}
    for flag in ("1", "0"):
        env = dict(os.environ, TORCHINS_NATIVE=flag, PYTHONPATH=os.pathsep.join(sys.path))
        res = subprocess.run([sys.executable, "-c", code, str(tmp_path / f"{flag}.npy")], env=env,
                             capture_output=True, text=True)
        assert res.returncode == 0, res.stderr
        out[flag] = np.load(tmp_path / f"{flag}.npy")
    assert float(np.abs(out["1"]).max()) > 1e-3
    np.testing.assert_allclose(out["0"], out["1"], rtol=1e-8, atol=1e-8 * float(np.abs(out["1"]).max()))
