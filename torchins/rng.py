"""Reproducible random streams indexed by (seed, tag, replicate, time).

Monte-Carlo results must not depend on how the work is split: replicate i gets the same numbers whatever the
batch size, the chunking in time, or which other replicates run beside it. Sequential generators cannot promise
that (a draw's values depend on everything drawn before it), so time is cut into fixed blocks of `block`
samples and each (tag, replicate, block) gets its own generator, seeded by a 64-bit hash of the key. Any window
[t0, t0 + T) is then assembled from its blocks, identically for every chunking.

Values depend on the dtype and on the device type (CPU and CUDA generators differ); within one of them they are
bit-for-bit reproducible.
"""
from __future__ import annotations

import zlib
from typing import Sequence

import torch

from .errors import bad_input

_MASK64 = (1 << 64) - 1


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

    def _gen(self, device: torch.device) -> torch.Generator:
        return torch.Generator(device=device)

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
        out = torch.empty(len(ids), T, self.channels, dtype=dtype, device=device)
        if T == 0:
            return out
        gen = self._gen(device)
        b0, b1 = t0 // self.block, (t0 + T - 1) // self.block
        for r, i in enumerate(ids):
            for b in range(b0, b1 + 1):
                gen.manual_seed(derive_seed(self.seed, self.tag, i, b))
                vals = torch.randn(self.block, self.channels, generator=gen, dtype=dtype, device=device)
                lo, hi = max(t0, b * self.block), min(t0 + T, (b + 1) * self.block)
                out[r, lo - t0 : hi - t0] = vals[lo - b * self.block : hi - b * self.block]
        return out

    def initial(self, ids: Sequence[int] | torch.Tensor, dtype=torch.float64, device="cpu") -> torch.Tensor:
        """Standard normals `(B, channels)` for quantities drawn once per replicate (initial states)."""
        return NormalStream(self.seed, self.tag + "/initial", self.channels, 1).normal(ids, 0, 1, dtype, device)[:, 0]
