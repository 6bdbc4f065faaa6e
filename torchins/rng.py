"""Reproducible random streams indexed by (seed, tag, replicate, time).

Monte-Carlo results must not depend on how the work is split: replicate i gets the same numbers whatever the
batch size, the chunking in time, or which other replicates run beside it. Sequential generators cannot promise
that (a draw's values depend on everything drawn before it), so time is cut into fixed blocks of `block`
samples and each (tag, replicate, block) gets its own generator, seeded by a 64-bit hash of the key. Any window
[t0, t0 + T) is then assembled from its blocks, identically for every chunking.

Every device draws the same numbers, from one counter-based definition: draw j of a block (j = sample in the
block x channels + channel) is a hash of its key and j, u = ((mix64(key + (j + 1) gamma) >> 11) + 1/2) 2^-53
(mix64 and gamma those of SplitMix64: a 53-bit uniform on (0, 1)), and the normal is the inverse normal CDF of u
(|z| < 8.3), computed in float64 (`counter_normals` is that definition for single values). On the CPU the
compiled generator of `torchins.native` (sampler.c) computes it; elsewhere, and on a CPU without those kernels,
a few elementwise torch kernels compute a whole window of every replicate at once. They agree to rounding
(the inverse CDF is Cephes' algorithm in both; tests/rng_vectors.json holds values of the definition that both
are checked against); float32 values are the float64 draws rounded. Large CPU windows are filled by torch's
intra-op thread count (`torch.get_num_threads()`): by replicates, or by time blocks when there are fewer
replicates than threads; the values do not depend on it.
"""
from __future__ import annotations

__all__ = ["GENERATOR", "NormalStream", "PARALLEL_MIN", "check_seed", "counter_normals", "derive_seed",
           "derive_seeds", "native_library", "parallel_tiles"]

import ctypes
import threading
import zlib
from concurrent.futures import ThreadPoolExecutor
from typing import Sequence

import numpy as np
import torch

from .errors import bad_input

_MASK64 = (1 << 64) - 1
_MASK63 = (1 << 63) - 1
_GAMMA = 0x9E3779B97F4A7C15  # SplitMix64's increment
_M1, _M2 = 0xBF58476D1CE4E5B9, 0x94D049BB133111EB  # and the multipliers of its output function
_SEED0 = 0x243F6A8885A308D3
PARALLEL_MIN = 1 << 18  # values per call from which the work is split across threads


def _mix64_int(x: int) -> int:
    """SplitMix64's output function of a uint64 Python int."""
    x = ((x ^ (x >> 30)) * _M1) & _MASK64
    x = ((x ^ (x >> 27)) * _M2) & _MASK64
    return x ^ (x >> 31)


def _splitmix64(x: int) -> int:
    return _mix64_int((x + _GAMMA) & _MASK64)


_COUNTER_PIECE = 1 << 22  # values per piece of a counter-generator window (CPU)
_COUNTER_PIECE_DEVICE = 1 << 26  # off the CPU: few launches per window


def _as_int64(x: int) -> int:
    """The int64 with the bits of the uint64 x (torch has no uint64 arithmetic; int64 wraps alike)."""
    return x - (1 << 64) if x >= 1 << 63 else x


def _shr(x: torch.Tensor, k: int) -> torch.Tensor:
    """Logical right shift of int64 bits (torch's >> is arithmetic on signed integers)."""
    return (x >> k) & ((1 << (64 - k)) - 1)


def _mix64(x: torch.Tensor) -> torch.Tensor:
    """The SplitMix64 output function of `_splitmix64` on int64 tensors (wrapping products)."""
    x = (x ^ _shr(x, 30)) * _as_int64(_M1)
    x = (x ^ _shr(x, 27)) * _as_int64(_M2)
    return x ^ _shr(x, 31)


def _uniforms(keys: torch.Tensor, step: torch.Tensor) -> torch.Tensor:
    """Uniforms on (0, 1) (53 bits, float64) of the counter-based generator: SplitMix64 of state keys + step
    (int64, broadcast: block seeds (R, T, 1), draw increments (T, C)), its top 53 bits plus one half."""
    return (_shr(_mix64(keys + step), 11).to(torch.float64) + 0.5) * 2.0**-53


_FUSED: dict = {}
_FUSED_LOCK = threading.Lock()


def _uniforms_for(device: torch.device):
    """`_uniforms`, fused into one kernel by torch.compile off the CPU (eager it is ~20 passes over memory). Its
    operations are exact (integer arithmetic, exact conversions), so both give the same bits; where
    compilation fails, the eager function with a warning."""
    if device.type == "cpu":
        return _uniforms
    if device.type not in _FUSED:
        compiled = torch.compile(_uniforms, dynamic=True)

        def fused(keys, step):
            try:
                with _FUSED_LOCK:  # compilation is not thread-safe (batches may run on worker threads)
                    return compiled(keys, step)
            except Exception as e:  # noqa: BLE001 (any compiler failure: the eager path gives the same values)
                import warnings

                warnings.warn(f"torchins: counter-based normals not compiled on {device.type} ({e}); running eager", stacklevel=2)
                _FUSED[device.type] = _uniforms
                return _uniforms(keys, step)

        _FUSED[device.type] = fused
    return _FUSED[device.type]


def _key_int(k: int | str) -> int:
    return zlib.crc32(k.encode()) | (len(k) << 32) if isinstance(k, str) else int(k) & _MASK64


def _chain(h: int, keys) -> int:
    for k in keys:
        h = _splitmix64(h ^ _key_int(k))
    return h


GENERATOR = "counter"  # the name of the definition above, recorded with results that depend on it


def counter_normals(key: int, j0: int, n: int) -> np.ndarray:
    """Values j0 .. j0 + n - 1 (float64 (n,)) of the block of `key` (a uint64 block seed, `NormalStream.block_keys`)
    by the definition in the module docstring: exact integer hashing, then the inverse CDF of scipy (Cephes)."""
    from scipy.special import ndtri

    u = [(((_mix64_int((int(key) + (j + 1) * _GAMMA) & _MASK64)) >> 11) + 0.5) * 2.0**-53 for j in range(j0, j0 + n)]
    return ndtri(np.array(u, dtype=np.float64))


def derive_seed(*keys: int | str) -> int:
    """Hash a tuple of ints and strings into a 63-bit seed (stable across runs, platforms and versions)."""
    return _chain(_SEED0, keys) & _MASK63


def _splitmix64_array(x: np.ndarray) -> np.ndarray:
    """`_splitmix64` of a uint64 array, through the int64 tensor function `_mix64` (the same bits)."""
    x = torch.from_numpy(np.ascontiguousarray(x, dtype=np.uint64).view(np.int64))
    return _mix64(x + _as_int64(_GAMMA)).numpy().view(np.uint64)


def derive_seeds(*keys) -> np.ndarray:
    """`derive_seed` elementwise over broadcast keys: each an int, a str or an array of non-negative integers
    (below 2**64); returns a uint64 array of the broadcast shape, equal to `derive_seed` of each tuple."""
    n = 0  # the leading scalars are hashed once, in Python
    while n < len(keys) and isinstance(keys[n], (int, str, np.integer)):
        n += 1
    h = np.array([_chain(_SEED0, keys[:n])], dtype=np.uint64)
    arrays = []
    for k in keys[n:]:
        if isinstance(k, (int, str, np.integer)):
            k = np.uint64(_key_int(k))
        k = np.asarray(k)
        if k.dtype != np.uint64:
            if k.size and (k.dtype.kind not in "iu" or int(k.min()) < 0):
                raise bad_input("derive_seeds", "keys", k.dtype, "ints, strings or arrays of non-negative ints")
            k = k.astype(np.uint64)
        arrays.append(k)
    shape = np.broadcast_shapes(*(a.shape for a in arrays))
    for k in arrays:
        h = _splitmix64_array(h ^ np.atleast_1d(k))
    return (h & np.uint64(_MASK63)).reshape(shape)


def check_seed(seed, where: str = "seed") -> int:
    """`seed` if it is an integer in [0, 2**64) (the streams hash 64 bits: a larger one would repeat a smaller
    one), else a TorchinsError naming `where`."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= int(seed) <= _MASK64:
        raise bad_input("", where, seed, "an integer in [0, 2**64)")
    return int(seed)


def native_library():
    """The compiled kernels (`torchins.native.library`), or None."""
    from .native import library

    return library()


def _workers(size: int, n_items: int) -> int:
    return min(torch.get_num_threads(), n_items) if size >= PARALLEL_MIN else 1


def _split(n: int, parts: int) -> list[range]:
    step = -(-n // parts)
    return [range(i, min(i + step, n)) for i in range(0, n, step)]


def _run(tasks) -> None:
    """Run the zero-argument callables `tasks`, one thread each when there are several."""
    if len(tasks) <= 1:
        for t in tasks:
            t()
        return
    with ThreadPoolExecutor(len(tasks)) as pool:
        for f in [pool.submit(t) for t in tasks]:
            f.result()


def parallel_tiles(fill, n_rows: int, n_cols: int, size: int) -> None:
    """fill(rows, cols) over the ranges of a n_rows x n_cols grid of independent work items (replicates x
    time blocks), split across torch's intra-op thread count when the work (`size` values) is large: by rows
    when there are enough of them, else by columns; `fill` must release the GIL."""
    if not n_rows or not n_cols:
        return
    w = _workers(size, n_rows * n_cols)
    if n_rows >= w:
        tiles = [(r, range(n_cols)) for r in _split(n_rows, w)]
    else:
        tiles = [(range(n_rows), c) for c in _split(n_cols, w)]
    _run([lambda t=t: fill(*t) for t in tiles])


class NormalStream:
    """Standard normal samples `(B, T, channels)` for replicates `ids` over samples `[t0, t0 + T)`.

    `seed` and `tag` name the stream: two streams with different tags are independent. `block` is the time
    block length; chunking aligned on it costs nothing extra, other windows regenerate the partial blocks.
    """

    def __init__(self, seed: int, tag: str, channels: int, block: int = 4096):
        self.seed = check_seed(seed)
        self.tag = tag
        self.channels = int(channels)
        self.block = int(block)

    def normal(
        self,
        ids: Sequence[int] | torch.Tensor,
        t0: int,
        T: int,
        dtype: torch.dtype = torch.float64,
        device: torch.device | str = "cpu",
    ) -> torch.Tensor:
        device = torch.device(device)
        ids = [int(i) for i in (ids.tolist() if isinstance(ids, torch.Tensor) else ids)]
        if device.type == "cpu":
            if native_library() is not None:
                return torch.from_numpy(self._normal_native(ids, t0, T, dtype))
        return self._normal_counter(ids, t0, T, dtype, device)

    def block_keys(self, ids: Sequence[int], t0: int, T: int) -> np.ndarray:
        """(B, nb) uint64 seeds of the blocks covering samples [t0, t0 + T) of replicates `ids`."""
        b0 = t0 // self.block
        b1 = (t0 + T - 1) // self.block + 1 if T else b0
        ids = np.array([int(i) & _MASK64 for i in ids], dtype=np.uint64).reshape(-1, 1)
        return np.ascontiguousarray(derive_seeds(self.seed, self.tag, ids, np.arange(b0, b1, dtype=np.uint64)[None]))

    def _normal_native(self, ids: list, t0: int, T: int, dtype: torch.dtype) -> np.ndarray:
        from .native import pointer

        if dtype not in (torch.float64, torch.float32):
            raise bad_input("NormalStream", "dtype", dtype, "torch.float64 or torch.float32")
        lib = native_library()
        keys = self.block_keys(ids, t0, T)
        B, nb, C, bl = len(ids), keys.shape[1], self.channels, self.block
        out = np.empty((B, T, C), dtype=np.float64)
        i64 = ctypes.c_int64

        def fill(rows: range, blocks: range):
            # samples [a, b) of the window: those of blocks b0 + blocks.start .. b0 + blocks.stop - 1
            a = max(t0, (t0 // bl + blocks.start) * bl)
            b = min(t0 + T, (t0 // bl + blocks.stop) * bl)
            if len(rows) and b > a:  # (the views passed keep keys and out, which outlive the call, in use)
                if lib.tins_normals(i64(len(rows)), i64(C), i64(bl), i64(a), i64(b - a),
                                    pointer(keys[rows.start, blocks.start :]), i64(len(blocks)), i64(nb),
                                    pointer(out[rows.start, a - t0 :]), i64(T * C)) != 0:
                    raise MemoryError("native normals: out of memory for the chunk buffer")

        parallel_tiles(fill, B, nb, out.size)
        return out if dtype == torch.float64 else out.astype(np.float32)

    def _normal_counter(self, ids: list, t0: int, T: int, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
        """(B, T, channels) normals of the counter-based generator (module docstring), on any device."""
        if dtype not in (torch.float64, torch.float32):
            raise bad_input("NormalStream", "dtype", dtype, "torch.float64 or torch.float32")
        C, device = self.channels, torch.device(device)
        keys = torch.from_numpy(self.block_keys(ids, t0, T).view(np.int64)).to(device)  # (B, nb) block seeds
        s = torch.arange(t0, t0 + T, device=device)  # absolute sample index (T,)
        block = s // self.block - t0 // self.block  # (T,) column of keys
        # (draw number in the block + 1) increments: the counter part of SplitMix64's state for that draw (T, C)
        step = ((s % self.block)[:, None] * C + torch.arange(1, C + 1, device=device)) * _as_int64(_GAMMA)
        out = torch.empty(len(ids), T, C, dtype=dtype, device=device)
        piece = _COUNTER_PIECE if device.type == "cpu" else _COUNTER_PIECE_DEVICE
        rows = max(1, piece // max(T * C, 1))  # bounds the int64 temporaries
        uniforms = _uniforms_for(device)
        for r in range(0, len(ids), rows):
            out[r : r + rows] = torch.special.ndtri(uniforms(keys[r : r + rows, block, None], step))
        return out

    def initial(self, ids: Sequence[int] | torch.Tensor, dtype=torch.float64, device="cpu") -> torch.Tensor:
        """Standard normals `(B, channels)` for quantities drawn once per replicate (initial states)."""
        return NormalStream(self.seed, self.tag + "/initial", self.channels, 1).normal(ids, 0, 1, dtype, device)[:, 0]
