"""A noise source cut from several static recordings of one sensor (the noise-source interface of
`torchins.noise`): replicate i draws its whole window from one recording, chosen by (seed, tag, i).

    pool = RecordingPool([StaticNoise.from_npz(p) for p in paths])
    res = monte_carlo(trajectory, truth=pool, filter_model=model, aiding=gnss, n_runs=100, seed=0)
"""
from __future__ import annotations

__all__ = ["RecordingPool"]

from typing import Sequence

import numpy as np
import torch

from .errors import TorchinsError
from .rng import derive_seeds


class RecordingPool:
    """Noise cut from several static recordings of the same sensor: replicate i draws its window from
    recording `derive_seed(seed, "static-pool", tag, i) % K`, then as `torchins.noise.StaticNoise` does.

    recordings: `StaticNoise` sources at one rate. `open` has the noise-source signature (see `torchins.noise`).
    """

    def __init__(self, recordings: Sequence):
        self.recordings = list(recordings)
        rates = {r.freq for r in self.recordings}
        if len(rates) != 1:
            raise TorchinsError(f"static recordings at different rates {sorted(rates)}: expected one rate")
        self.freq = rates.pop()

    def __repr__(self):
        return f"RecordingPool({', '.join(r.gyro.name for r in self.recordings)})"

    @property
    def n_samples(self) -> int:
        return min(r.n_samples for r in self.recordings)

    def assignment(self, ids, seed: int, tag: str = "imu") -> list[int]:
        """Index of the recording each replicate id of `ids` draws from."""
        keys = np.array([int(i) for i in ids], dtype=np.uint64)
        return (derive_seeds(seed, "static-pool", tag, keys) % np.uint64(len(self.recordings))).tolist()

    def open(self, ids, seed, n_samples, dtype=torch.float64, device="cpu", freq=None, tag="imu"):
        ids = list(ids)
        which = self.assignment(ids, seed, tag)
        parts = []
        for k, rec in enumerate(self.recordings):
            pos = [j for j, w in enumerate(which) if w == k]
            if pos:
                parts.append((pos, rec.open([ids[j] for j in pos], seed, n_samples, dtype, device, freq=freq,
                                            tag=tag)))
        order = torch.tensor([j for pos, _ in parts for j in pos], dtype=torch.long)
        return _PoolStream(parts, torch.argsort(order))


class _PoolStream:
    """The recordings' streams of one batch, their rows put back in the batch's replicate order."""

    def __init__(self, parts, inverse):
        self.parts, self.inverse = parts, inverse

    def next(self, T: int):
        outs = [s.next(T) for _, s in self.parts]
        g = torch.cat([o[0] for o in outs], 0)
        a = torch.cat([o[1] for o in outs], 0)
        inv = self.inverse.to(g.device)
        return g[inv], a[inv]
