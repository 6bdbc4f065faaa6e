"""How a Monte-Carlo run executes: device, precision, batching, threads, backend. None of it is physics.

Results depend on these only through rounding (dtype, backend, compile, batching on some CPUs), except
`shared_gain` (an approximation, see `monte_carlo`) and `first_run` (which replicates run).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
import torch

from .errors import bad_input, from_fields

__all__ = ["BACKENDS", "RunOptions", "as_options"]

BACKENDS = ("auto", "torch", "native")
WHERE = "RunOptions"


def _count(name: str, v, lo: int, none: bool = False):
    if v is None and none:
        return None
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
        raise bad_input(WHERE, name, v, f"an integer >= {lo}" + (" or None" if none else ""))
    return int(v)


@dataclass(frozen=True)
class RunOptions:
    """Execution policy of `torchins.monte_carlo` (validated on construction; frozen).

    None of these fields changes the results beyond rounding: they say where and how the work runs.

    Args:
        device: where the torch filter computes ("cpu", "cuda", "cuda:1", a `torch.device`).
        dtype: torch.float64 (default) or torch.float32.
        chunk_size: replicates per batch (memory: about chunk_size x (9 + S)^2 values per batch).
        time_chunk: IMU samples per noise chunk (memory only: chunk_size x time_chunk x 6 noise values).
        workers: batches stepped concurrently (threads) on the CPU; None: one per CPU core. Runs are split into at
            least that many batches (at most chunk_size each). Workers never wait for each other, unlike intra-op
            threads, whose per-operation synchronisation is costly on these tiny per-replicate matrices.
        threads: intra-op threads per worker; None: `torchins.threads.policy()` (1, unless an enclosing
            `torchins.threads.intra_op` block asks for more). The caller's setting is restored on return.
        backend: "torch" (batched torch filter: any device and dtype, differentiable), "native" (the compiled CPU
            filter of `torchins.native`, float64; an error where it cannot run) or "auto" (native where it can run,
            else torch). Both give the same results up to rounding (about 1e-12 relative).
        compile: torch backend: step with `torch.compile`d propagation (fused kernels; on CUDA also captured as CUDA
            graphs). The first batch pays the compilation (about 10 s on a CPU); batches then run one at a time
            unless `workers` says otherwise.
        progress: None (a stderr line on long interactive runs), True, False, or a callable(done_runs, total_runs).
        divergence: "raise" (a TorchinsError naming the first replicate whose state or covariance turns non-finite,
            and when) or "record" (such replicates run on, their outputs non-finite from then on).
        first_run: id of the first replicate (replicates first_run, first_run + 1, ...).
        shared_gain: covariance-analysis mode (either backend), see `torchins.monte_carlo`.

    Raises:
        TorchinsError: a field out of its range or of the wrong type (the message names it).

    Example:
        >>> RunOptions(backend="torch", chunk_size=64).workers is None
        True
    """

    device: str | torch.device = "cpu"
    dtype: torch.dtype = torch.float64
    chunk_size: int = 256
    time_chunk: int = 1000
    workers: int | None = None
    threads: int | None = None
    backend: str = "auto"
    compile: bool = False
    progress: bool | Callable | None = None
    divergence: str = "raise"
    first_run: int = 0
    shared_gain: bool = False

    def __post_init__(self):
        try:
            device = torch.device(self.device)
        except (RuntimeError, TypeError):
            raise bad_input(WHERE, "device", self.device, "a torch device such as 'cpu' or 'cuda:0'") from None
        object.__setattr__(self, "device", device)
        if self.dtype not in (torch.float64, torch.float32):
            raise bad_input(WHERE, "dtype", self.dtype, "torch.float64 or torch.float32")
        for k, lo, none in (("chunk_size", 1, False), ("time_chunk", 1, False), ("workers", 1, True),
                            ("threads", 1, True), ("first_run", 0, False)):
            object.__setattr__(self, k, _count(k, getattr(self, k), lo, none))
        if self.backend not in BACKENDS:
            raise bad_input(WHERE, "backend", self.backend, " or ".join(repr(b) for b in BACKENDS))
        for k in ("compile", "shared_gain"):
            if not isinstance(getattr(self, k), bool):
                raise bad_input(WHERE, k, getattr(self, k), "True or False")
        if self.compile and (self.backend == "native" or self.shared_gain):
            raise bad_input(WHERE, "compile", True, "backend 'torch' or 'auto' without shared_gain (the native "
                            "filter is compiled already)")
        if not (self.progress is None or isinstance(self.progress, bool) or callable(self.progress)):
            raise bad_input(WHERE, "progress", self.progress, "None, True, False or a callable(done, total)")
        if self.divergence not in ("raise", "record"):
            raise bad_input(WHERE, "divergence", self.divergence, "'raise' or 'record'")


def as_options(options: RunOptions | dict | None) -> RunOptions:
    """`RunOptions` from None (the defaults), a `RunOptions` or a dict of its fields."""
    if options is None:
        return RunOptions()
    if isinstance(options, RunOptions):
        return options
    if isinstance(options, dict):
        return from_fields(RunOptions, options)
    raise bad_input("monte_carlo", "options", options, "a RunOptions(...), a dict of its fields or None")
