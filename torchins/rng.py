"""Reproducible random streams indexed by (seed, tag, replicate, time).

Monte-Carlo results must not depend on how the work is split: replicate i gets the same numbers whatever the
batch size, the chunking in time, or which other replicates run beside it. Sequential generators cannot promise
that (a draw's values depend on everything drawn before it), so time is cut into fixed blocks of `block`
samples and each (tag, replicate, block) gets its own generator, seeded by a 64-bit hash of the key. Any window
[t0, t0 + T) is then assembled from its blocks, identically for every chunking.

On CPU each block comes from the compiled xoshiro256++ generator with ziggurat normals of `torchins.native`
(float32 values are the float64 draws rounded), or, where those kernels cannot be built, from numpy's SFC64
generator (ziggurat normals); on CUDA from torch's generator on the device. Values depend on the generator
(native, numpy or CUDA) and on the dtype; within one of them they are bit-for-bit reproducible, whatever the
thread count.
"""
from __future__ import annotations

import ctypes
import zlib
from concurrent.futures import ThreadPoolExecutor
from typing import Sequence

import numpy as np
import torch

from .errors import bad_input

_MASK64 = (1 << 64) - 1
_PARALLEL_MIN = 1 << 18  # values per call above which blocks are drawn in parallel


def _splitmix64(x: int) -> int:
    x = (x + 0x9E3779B97F4A7C15) & _MASK64
    x = ((x ^ (x >> 30)) * 0xBF58476D1CE4E5B9) & _MASK64
    x = ((x ^ (x >> 27)) * 0x94D049BB133111EB) & _MASK64
    return x ^ (x >> 31)


def derive_seed(*keys: int | str) -> int:
    """Hash a tuple of ints and strings into a 63-bit seed (stable across runs, platforms and versions)."""
    h = 0x243F6A8885A308D3
    for k in keys:
        if isinstance(k, str):
            k = zlib.crc32(k.encode()) | (len(k) << 32)
        h = _splitmix64(h ^ (int(k) & _MASK64))
    return h & ((1 << 63) - 1)


def check_seed(seed, where: str = "seed") -> int:
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise bad_input("", where, seed, "a non-negative integer")
    return seed


def native_library():
    """The compiled kernels (`torchins.native.library`), or None."""
    from .native import library

    return library()


def parallel_rows(fill, n_rows: int, size: int) -> None:
    """fill(range) over rows 0..n_rows-1, split across torch's intra-op thread count when the work (`size`
    values) is large; `fill` must release the GIL (numpy generators and the native kernels do)."""
    workers = min(torch.get_num_threads(), n_rows) if size >= _PARALLEL_MIN else 1
    if workers <= 1:
        fill(range(n_rows))
        return
    step = -(-n_rows // workers)
    with ThreadPoolExecutor(workers) as pool:
        list(pool.map(fill, [range(i, min(i + step, n_rows)) for i in range(0, n_rows, step)]))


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
            return torch.from_numpy(self._normal_numpy(ids, t0, T, dtype))
        return self._normal_torch(ids, t0, T, dtype, device)

    def block_keys(self, ids: Sequence[int], t0: int, T: int) -> np.ndarray:
        """(B, nb) uint64 seeds of the blocks covering samples [t0, t0 + T) of replicates `ids`."""
        b0 = t0 // self.block
        b1 = (t0 + T - 1) // self.block + 1 if T else b0
        return np.array([[derive_seed(self.seed, self.tag, i, b) for b in range(b0, b1)] for i in ids],
                        dtype=np.uint64).reshape(len(ids), b1 - b0)

    def _normal_native(self, ids: list, t0: int, T: int, dtype: torch.dtype) -> np.ndarray:
        from .native import pointer

        if dtype not in (torch.float64, torch.float32):
            raise bad_input("NormalStream", "dtype", dtype, "torch.float64 or torch.float32")
        lib = native_library()
        keys = self.block_keys(ids, t0, T)
        out = np.empty((len(ids), T, self.channels), dtype=np.float64)
        i64 = ctypes.c_int64

        def fill(rows: range):
            if len(rows):
                lib.tins_normals(i64(len(rows)), i64(self.channels), i64(self.block), i64(t0), i64(T),
                                 pointer(np.ascontiguousarray(keys[rows.start : rows.stop])), i64(keys.shape[1]),
                                 pointer(out[rows.start : rows.stop]))

        parallel_rows(fill, len(ids), out.size)
        return out if dtype == torch.float64 else out.astype(np.float32)

    def _blocks(self, t0: int, T: int):
        """(block index, slice in the block, slice in the window) of each block overlapping [t0, t0 + T)."""
        out = []
        for b in range(t0 // self.block, (t0 + T - 1) // self.block + 1 if T else t0 // self.block):
            lo, hi = max(t0, b * self.block), min(t0 + T, (b + 1) * self.block)
            out.append((b, slice(lo - b * self.block, hi - b * self.block), slice(lo - t0, hi - t0)))
        return out

    def _normal_numpy(self, ids: list, t0: int, T: int, dtype: torch.dtype) -> np.ndarray:
        # numpy's ziggurat sampler on SFC64 is several times faster than torch.randn on CPU, and it releases
        # the GIL, so large windows are filled by one thread per core (each (replicate, block) has its own
        # generator, so the values do not depend on the thread count).
        np_dtype = {torch.float64: np.float64, torch.float32: np.float32}.get(dtype)
        if np_dtype is None:
            raise bad_input("NormalStream", "dtype", dtype, "torch.float64 or torch.float32")
        out = np.empty((len(ids), T, self.channels), dtype=np_dtype)
        blocks = self._blocks(t0, T)

        def fill(rows: range):
            for r in rows:
                for b, src, dst in blocks:
                    g = np.random.Generator(np.random.SFC64(derive_seed(self.seed, self.tag, ids[r], b)))
                    out[r, dst] = g.standard_normal((self.block, self.channels), dtype=np_dtype)[src]

        parallel_rows(fill, len(ids), out.size)
        return out

    def _normal_torch(self, ids: list, t0: int, T: int, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
        out = torch.empty(len(ids), T, self.channels, dtype=dtype, device=device)
        gen = torch.Generator(device=device)
        blocks = self._blocks(t0, T)
        for r, i in enumerate(ids):
            for b, src, dst in blocks:
                gen.manual_seed(derive_seed(self.seed, self.tag, i, b))
                out[r, dst] = torch.randn(self.block, self.channels, generator=gen, dtype=dtype, device=device)[src]
        return out

    def initial(self, ids: Sequence[int] | torch.Tensor, dtype=torch.float64, device="cpu") -> torch.Tensor:
        """Standard normals `(B, channels)` for quantities drawn once per replicate (initial states)."""
        return NormalStream(self.seed, self.tag + "/initial", self.channels, 1).normal(ids, 0, 1, dtype, device)[:, 0]
