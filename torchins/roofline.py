"""Kernels, memory traffic and arithmetic of one step of the batched torch filter, counted without running it.

A GPU runs the torch filter (`torchins.ekf`) as a sequence of kernels, each streaming its operands through
device memory. At the batch sizes that fill a GPU the operands no longer fit its caches (the navigation rows of
P alone take 1.7 KB per replicate in float64, 113 MB at B = 65536), so an eager step takes at least

    max(bytes moved / memory bandwidth, kernels x launch latency),

and B over that is a ceiling on replicate-steps per second. `step_cost` traces one propagation and one GNSS
update on the meta device (shapes and strides, no values: any batch size costs nothing) under a dispatch mode
that sees every aten operation. Each operation that is not a view counts as one kernel that reads its inputs
and writes its outputs once, each tensor by its distinct elements (so a broadcast constant counts once). Matrix
products are counted by torch's flop counter; the other operations at one flop per output element.

A fused (compiled) step moves less. No step that keeps the filter state in device memory between steps moves
less than `StepCost.state_bytes`: the state a propagation reads and writes (p, v, R, x and the navigation rows
of P; the sensor block is lazy, see `torchins.ekf.FilterState`) and its IMU sample. Going past
bandwidth / state_bytes needs a kernel that loops over time with the state on chip.

The trace also shows that a step never reads a value back to the host, which would stall a GPU and break
CUDA-graph capture: the meta device has no values, so such a read raises.
"""
from __future__ import annotations

__all__ = ["OpCount", "StepCost", "step_cost"]

from dataclasses import dataclass

import torch
from torch.utils._python_dispatch import TorchDispatchMode
from torch.utils._pytree import tree_leaves
from torch.utils.flop_counter import FlopCounterMode

from .aiding import GNSS
from .ekf import NAV, ErrorStateEKF
from .errors import bad_input

_VIEWS = frozenset({"alias", "as_strided", "detach", "diagonal", "expand", "permute", "select", "slice", "split",
                    "split_with_sizes", "squeeze", "t", "transpose", "unbind", "unsqueeze", "view",
                    "_unsafe_view", "_reshape_alias"})
_SIZE_QUERIES = frozenset({"sym_size", "sym_stride", "sym_numel", "sym_storage_offset", "is_contiguous", "dim"})
_PRODUCTS = frozenset({"mm", "bmm", "addmm", "baddbmm"})  # what torch's flop counter counts


@dataclass(frozen=True)
class OpCount:
    """Cost of one call, per replicate: kernels (non-view aten operations, each at least one launch in eager
    mode), bytes (read + written) and flops."""

    kernels: int
    bytes: float
    flops: float

    def __add__(self, other: "OpCount") -> "OpCount":
        return OpCount(self.kernels + other.kernels, self.bytes + other.bytes, self.flops + other.flops)

    def __mul__(self, a: float) -> "OpCount":
        return OpCount(self.kernels * a, self.bytes * a, self.flops * a)


@dataclass(frozen=True)
class StepCost:
    """Costs of the torch filter at batch size `batch`: `propagate` (one IMU step), `update` (one GNSS fix, one
    per `fix_every` steps), `state_bytes` (per replicate, see the module docstring); in the shared-gain mode
    `nominal` (a replicate's IMU step) and `correct` (its fix), besides one replicate's full filter."""

    batch: int
    states: int
    dtype: torch.dtype
    propagate: OpCount
    update: OpCount
    nominal: OpCount
    correct: OpCount
    fix_every: int
    state_bytes: float

    def per_step(self, shared_gain: bool = False) -> OpCount:
        """Per replicate and IMU step, the update's share included (kernels: per step, for the whole batch)."""
        f = 1.0 / self.fix_every
        full = self.propagate + self.update * f
        if not shared_gain:
            return full
        # the reference replicate's full filter adds its kernels, and bytes and flops for one replicate only
        c = self.nominal + self.correct * f
        return OpCount(c.kernels + full.kernels, c.bytes + full.bytes / self.batch, c.flops + full.flops / self.batch)

    def bound(self, bandwidth: float, launch: float = 0.0, shared_gain: bool = False) -> float:
        """Ceiling (replicate-steps/s) of the eager step at memory `bandwidth` (bytes/s) and `launch` latency
        (s per kernel)."""
        c = self.per_step(shared_gain)
        return self.batch / max(self.batch * c.bytes / bandwidth, c.kernels * launch)

    def fused_bound(self, bandwidth: float) -> float:
        """Ceiling (replicate-steps/s) of any step that reads and writes its state in memory once per step."""
        return bandwidth / self.state_bytes


class _Counter(TorchDispatchMode):
    def __init__(self):
        super().__init__()
        self.kernels, self.bytes, self.elements = 0, 0, 0

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        out = func(*args, **(kwargs or {}))
        name = func._overloadpacket.__name__
        if name not in _VIEWS and name not in _SIZE_QUERIES:
            self.kernels += 1
            tensors = [t for t in tree_leaves((args, kwargs, out)) if isinstance(t, torch.Tensor)]
            self.bytes += sum(_distinct_bytes(t) for t in tensors)
            if name not in _PRODUCTS:
                self.elements += sum(t.numel() for t in tree_leaves(out) if isinstance(t, torch.Tensor))
        return out


def _distinct_bytes(t: torch.Tensor) -> int:
    """Bytes of the distinct elements of a tensor (a broadcast dimension, stride 0, holds one)."""
    n = 1
    for size, stride in zip(t.shape, t.stride()):
        n *= size if stride else min(size, 1)
    return n * t.element_size()


def _count(fn, batch: int) -> tuple:
    c = _Counter()
    with FlopCounterMode(display=False) as flops, c:
        out = fn()
    return out, OpCount(c.kernels, c.bytes / batch, (flops.get_total_flops() + c.elements) / batch)


def step_cost(model=None, batch: int = 65536, dtype: torch.dtype = torch.float64, dt: float = 0.01,
              aiding=None, fix_every: int = 100) -> StepCost:
    """Costs of one propagation and one update of the torch filter for `model` (an `ImuModel`, default the
    24-state benchmark model of `torchins.bench.filter_model`) at `batch` replicates, IMU period `dt` (s), and a
    constant-Jacobian aiding source `aiding` (default `GNSS()`: position) measuring once every `fix_every` IMU steps."""
    from .bench import filter_model
    from .statespace import build_state_space

    if not isinstance(batch, int) or batch < 1:
        raise bad_input("step_cost", "batch", batch, "a positive integer")
    if not isinstance(fix_every, int) or fix_every < 1:
        raise bad_input("step_cost", "fix_every", fix_every, "a positive integer")
    ekf = ErrorStateEKF(build_state_space(filter_model(24) if model is None else model, dtype), dt, 9.81)
    ekf = ekf.to("meta")
    kw = dict(dtype=dtype, device="meta")
    p, v, gyro, accel = (torch.empty(batch, 3, **kw) for _ in range(4))  # (B, 3) m, m/s, rad/s, m/s^2
    R = torch.empty(batch, 3, 3, **kw)
    st = ekf.initial(p, v, R, torch.empty(NAV, NAV, **kw))
    st, prop = _count(lambda: ekf.propagate(st, gyro, accel), batch)
    aiding = GNSS() if aiding is None else aiding
    m = len(aiding.rows())
    H = ekf.measurement_matrix(aiding)
    Rm = torch.empty(m, m, **kw)
    y = torch.empty(batch, m, **kw)
    _, upd = _count(lambda: ekf.update(st, aiding, y, Rm, H), batch)
    _, nominal = _count(lambda: ekf.propagate_nominal(st, gyro, accel), batch)
    K = torch.empty(1, ekf.n, m, **kw)
    _, correct = _count(lambda: ekf.feedback(st, K, y - aiding.h(st.p, st.v, st.R)), batch)
    words = 2 * (3 + 3 + 9 + ekf.S + NAV * ekf.n) + 6
    return StepCost(batch, ekf.n, dtype, prop, upd, nominal, correct, fix_every, words * torch.finfo(dtype).bits / 8)
