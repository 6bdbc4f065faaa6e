"""The sampling engine of per-axis sums of processes (`Sum.sampler`, `SensorModel.sampler`).

Replicate i is a function of (seed, tag, i) only, bit for bit, whatever the batch it runs in and however the
time axis is chunked. Each term is drawn as its sampler primitive (`Process.sampler_term`: `Recursion`,
`White`, `Difference`, `Ramp`, `Constant`); all randomness comes from `torchins.rng.NormalStream`:

- innovations: `NormalStream(seed, tag, C)` with one channel per `Recursion` (AR1, RW: axis-major, term order),
  then one per `White` or `Difference` (WN, QN: same order);
- initial values: `NormalStream(seed, tag, C0).initial(ids)` with one channel per `Recursion` with an initial
  law, `Difference` and `Constant` (AR1 x_{-1} from the stationary law, QN u_{-1}, RC value: axis-major, term
  order).

Recursions run over blocks of 4096 samples aligned to absolute time with elementwise operations only (one
rounding each, no fused multiply-add, no reductions), so the floating-point operations applied to each sample
never depend on the chunking or the batch. On the CPU in float64 the compiled sampler
(`torchins.native.sampling`) computes the same values when the kernels are built.
"""
from __future__ import annotations

__all__ = ["BLOCK", "ProcessStream", "check_ids", "ids_or_count"]

import operator
from typing import Iterable

import numpy as np
import torch

from ..errors import TorchinsError, bad_input
from ..rng import NormalStream, check_seed, native_library
from ..threads import current
from .base import SAMPLER_PRIMITIVES
from .sum import Sum

_K1 = 64  # inner block: sequential steps vectorised over all inner blocks
_K2 = 64  # inner blocks per block
BLOCK = _K1 * _K2  # recursion block (samples), aligned to absolute time
_UNIT = 1 << 22  # normals generated per work unit on the CPU (memory bound: 32 MiB in float64, cache-sized)
_UNIT_DEVICE = 1 << 27  # on a GPU (1 GiB): each unit's scan is ~400 kernel launches, so units must be large


def check_ids(ids: Iterable[int], where: str) -> list[int]:
    """Replicate ids as a list of non-negative ints (from a sequence, range or 1-D tensor/array)."""
    if hasattr(ids, "tolist") and not isinstance(ids, (list, tuple)):
        ids = ids.tolist()
    if isinstance(ids, (int, str, bytes)) or not isinstance(ids, Iterable):
        raise bad_input(where, "ids", ids, "a sequence of non-negative replicate ids")
    out = []
    for i in ids:
        try:
            if isinstance(i, bool):
                raise TypeError
            v = operator.index(i)
        except TypeError:
            raise bad_input(where, "ids", i, "non-negative integer replicate ids") from None
        if v < 0:
            raise bad_input(where, "ids", v, "non-negative integer replicate ids")
        out.append(v)
    return out


def ids_or_count(ids):
    """A number of series n as the ids 0..n-1; other values unchanged (checked later)."""
    if isinstance(ids, int) and not isinstance(ids, bool):
        if ids < 0:
            raise bad_input("sample", "n_series", ids, "a non-negative number of series or a list of ids")
        return list(range(ids))
    return ids


def _powers(base: torch.Tensor, n: int) -> torch.Tensor:
    """(n + 1, R) powers base^0 .. base^n by doubling: elementwise products only, about log2(n) roundings."""
    p = torch.empty((n + 1,) + base.shape, dtype=base.dtype, device=base.device)
    p[0] = 1.0
    if n >= 1:
        p[1] = base
    m = 1
    while m < n:
        hi = min(2 * m, n)
        torch.mul(p[1 : hi - m + 1], p[m], out=p[m + 1 : hi + 1])
        m = hi
    return p


class _Ops:
    """The few array operations of the sampler, for numpy arrays (CPU) or torch tensors (other devices).

    numpy runs the CPU work on the calling thread: these are many medium-sized elementwise ops, which torch's
    intra-op threads slow down badly when other processes share the cores (`_ops_for` picks the backend). Both
    backends round each IEEE multiply and add the same way, so the results are identical bit for bit.
    """

    def __init__(self, numpy_backend: bool):
        self.np = numpy_backend
        self.mul = np.multiply if numpy_backend else torch.mul
        self.add = np.add if numpy_backend else torch.add
        self.sub = np.subtract if numpy_backend else torch.sub
        self.empty_like = np.empty_like if numpy_backend else torch.empty_like

    def wrap(self, t: torch.Tensor):
        """The backend's array for tensor `t`, sharing its memory (a numpy view of a CPU tensor, or `t`)."""
        return t.numpy() if self.np else t

    def cast(self, a, like):
        """`a` in the dtype of `like`."""
        return a.astype(like.dtype, copy=False) if self.np else a.to(like.dtype)

    def tile(self, a, reps: int):
        """(N, reps * M) copies of the rows of `a` (N, M) laid end to end."""
        return np.tile(a, (1, reps)) if self.np else a.repeat(1, reps)

    def permuted(self, a, dims):
        """A contiguous copy of `a` with its axes in the order `dims` (a copy even where a view would do)."""
        if self.np:
            return np.array(a.transpose(dims), order="C", copy=True)
        return a.permute(dims).clone(memory_format=torch.contiguous_format)

    def step_major(self, zv):
        """(K1, Bg, n, K2, R) lanes of the blocks zv (Bg, n, K2, K1, R): a contiguous copy for numpy, whose ops
        are slow along short strided rows; a view for torch, which handles them well and saves the copy."""
        return self.permuted(zv, (3, 0, 1, 2, 4)) if self.np else zv.permute(3, 0, 1, 2, 4)

    def view(self, a, shape):
        """`a` reshaped without a copy (an error if that is impossible), so that writes reach `a`."""
        return np.reshape(a, shape, copy=False) if self.np else a.view(shape)


_NUMPY_OPS, _TORCH_OPS = _Ops(True), _Ops(False)


def _ops_for(device: torch.device) -> _Ops:
    # single-threaded torch is a little faster than numpy on these strided ops; with several intra-op threads
    # it is much slower as soon as other processes compete for the cores
    return _NUMPY_OPS if device.type == "cpu" and current() > 1 else _TORCH_OPS


def _ar_scan(z, R: int, p1, psub, xi, scale):
    """Run x_t = phi x_{t-1} + z_t on channels [0, R) of z (Bg, n*BLOCK, C), from states xi (Bg, R), and write
    scale * x_t (scale: (R,)) in their place.

    All arrays are numpy arrays or all torch tensors. p1 (K1 + 1, R): phi^k; psub (K2 + 1, R): phi^(K1 j).
    Returns the state x at the end (Bg, R). Time is cut into BLOCK-aligned blocks of K2 inner blocks of K1
    samples: (1) the zero-state recursion inside every inner block, stepping k = 1..K1-1 over all inner blocks
    at once; (2) the same across inner blocks with phi^K1; (3) block to block, sequentially, with phi^BLOCK;
    (4) each sample adds phi^(k+1) times the state entering its inner block. Every step is an elementwise
    multiply or add, so each sample's result is independent of how many blocks and replicates are processed
    together. numpy works on a step-major copy of the lanes (`_Ops.step_major`) and multiplies by powers laid
    out like its rows, so that its ops run along long contiguous rows.
    """
    ops = _NUMPY_OPS if isinstance(z, np.ndarray) else _TORCH_OPS
    mul, add = ops.mul, ops.add
    Bg, nS, C = z.shape
    n = nS // BLOCK
    zv = ops.view(z, (Bg, n, _K2, _K1, C))[..., :R]
    e = ops.step_major(zv)  # (K1, Bg, n, K2, R)
    p1_rows = ops.tile(p1, _K2).reshape(_K1 + 1, _K2, R)  # phi^k for each sample of one step of (1) and (4)
    tmp = ops.permuted(e[0], (0, 1, 2, 3))  # scratch (Bg, n, K2, R)
    for k in range(1, _K1):
        mul(e[k - 1], p1_rows[1], out=tmp)
        add(e[k], tmp, out=e[k])
    v = ops.permuted(e[_K1 - 1], (2, 0, 1, 3))  # (K2, Bg, n, R) inner-block end values
    tmp2 = ops.empty_like(v[0])
    for j in range(1, _K2):
        mul(v[j - 1], psub[1], out=tmp2)
        add(v[j], tmp2, out=v[j])
    s_in = ops.empty_like(v[0])  # (Bg, n, R) state entering each block
    s = xi
    for i in range(n):
        s_in[:, i] = s
        s = mul(s, psub[_K2])
        add(s, v[_K2 - 1, :, i], out=s)
    g = ops.empty_like(v)  # (K2, Bg, n, R) state entering each inner block
    g[0] = s_in
    mul(psub[1:_K2].reshape(_K2 - 1, 1, 1, R), s_in, out=g[1:])
    add(g[1:], v[:-1], out=g[1:])
    g = ops.permuted(g, (1, 2, 0, 3))  # (Bg, n, K2, R)
    scale_rows = ops.tile(scale.reshape(1, R), _K2).reshape(_K2, R)
    for k in range(_K1):  # writes the results back into z (in place where e is a view of z)
        mul(g, p1_rows[k + 1], out=tmp)
        add(e[k], tmp, out=tmp)
        mul(tmp, scale_rows, out=zv[:, :, :, k])
    return s


class _Plan:
    """Channel layout and constants of per-axis sums.

    Each axis is the list of its terms' sampler primitives (`Process.sampler_term`), in term order. Channels are
    numbered position-major (primitive 0 of every axis, then primitive 1, ...), so that the same term of
    identically structured axes occupies consecutive channels and is applied to all axes in one operation.
    `groups` lists, position by position, (kind, runs) with runs (axis0, axis1, index0) of consecutive axes
    whose table entries (and channels) are consecutive; each axis is thus summed in its term order. Initial
    values: `rec_init` holds per recursion None or (channel, divisor, zero_start), `qn_init` and `rc_init`
    (channel, zero_start); zero_start values are 0 unless the stream is stationary.
    """

    KINDS = ("rec", "wn", "qn", "dr", "rc")

    def __init__(self, axes: list[Sum]):
        prims = []  # per axis: (process, primitive) in term order
        for a in axes:
            row = []
            for p in a.terms:
                if not p.is_set:
                    raise TorchinsError(f"{p!r}: all parameters must be set before sampling (got {a!r})")
                ts = p.sampler_term()
                for t in ts if isinstance(ts, tuple) else (ts,):
                    if not isinstance(t, SAMPLER_PRIMITIVES):
                        raise bad_input(f"{p.name}.sampler_term", "primitive", t,
                                        "Recursion, White, Difference, Ramp or Constant")
                    row.append((p, t))
            prims.append(row)
        self.rec_phi, self.rec_sigma, self.rec_init = [], [], []
        self.wn_ch, self.wn_sigma, self.qn_ch, self.qn_init, self.qn_scale = [], [], [], [], []
        self.dr_omega, self.rc_init, self.rc_sigma = [], [], []
        members = []  # (position, kind, axis, table index)
        n_init = 0
        depth = max((len(a) for a in prims), default=0)
        for k in range(depth):
            for ax, a in enumerate(prims):
                if k >= len(a):
                    continue
                p, t = a[k]
                kind = t.kind
                if kind == "rec":
                    i = len(self.rec_phi)
                    self.rec_phi.append(t.phi)
                    self.rec_sigma.append(t.sigma)
                    self.rec_init.append(None if t.init_div is None else (n_init, t.init_div, p.zero_start))
                    n_init += t.init_div is not None
                elif kind == "wn":
                    i = len(self.wn_sigma)
                    self.wn_sigma.append(t.sigma)
                elif kind == "qn":
                    i = len(self.qn_scale)
                    self.qn_scale.append(t.scale)
                    self.qn_init.append((n_init, p.zero_start))
                    n_init += 1
                elif kind == "dr":
                    i = len(self.dr_omega)
                    self.dr_omega.append(t.omega)
                else:  # rc
                    i = len(self.rc_sigma)
                    self.rc_sigma.append(t.sigma)
                    self.rc_init.append((n_init, p.zero_start))
                    n_init += 1
                members.append((k, kind, ax, i))
        self.n_rec = len(self.rec_phi)
        # WN and QN innovations follow the recursive lanes, in the same traversal order
        n_other = 0
        order = sorted((m for m in members if m[1] in ("wn", "qn")), key=lambda m: (m[0], m[2]))
        for _, kind, _, _ in order:
            (self.wn_ch if kind == "wn" else self.qn_ch).append(self.n_rec + n_other)
            n_other += 1
        self.n_innov, self.n_init = self.n_rec + n_other, n_init
        self.groups = []
        for k in range(depth):
            for kind in self.KINDS:
                ms = [(ax, i) for (kk, kd, ax, i) in members if kk == k and kd == kind]
                runs = []
                for ax, i in ms:
                    if runs and runs[-1][1] == ax and runs[-1][2] + (ax - runs[-1][0]) == i:
                        runs[-1][1] = ax + 1
                    else:
                        runs.append([ax, ax + 1, i])
                if runs:
                    self.groups.append((kind, [tuple(r) for r in runs]))


class ProcessStream:
    """Streaming sampler of per-axis sums for replicates `ids` (made by `Sum.sampler`/`SensorModel.sampler`).

    `next(T)` returns the next T samples, (B, T, n_axes) or (B, T) for a single `Sum`; `t` counts the samples
    returned so far. Work proceeds in BLOCK-aligned blocks; values computed ahead wait in a buffer.
    """

    def __init__(self, axes: list[Sum], ids: Iterable[int], seed: int, tag: str, dtype: torch.dtype,
                 device: str | torch.device, stationary: bool,
                 horizon: int | None, squeeze: bool):
        self.ids = tuple(check_ids(ids, "sampler"))
        self.seed = check_seed(seed)
        if not isinstance(tag, str) or not tag:
            raise bad_input("sampler", "tag", tag, "a non-empty string naming the random stream")
        if dtype not in (torch.float64, torch.float32):
            raise bad_input("sampler", "dtype", dtype, "torch.float64 or torch.float32")
        if horizon is not None and (isinstance(horizon, bool) or not isinstance(horizon, int) or horizon < 0):
            raise bad_input("sampler", "horizon", horizon, "None or a non-negative number of samples")
        self.tag, self.dtype, self.device = tag, dtype, torch.device(device)
        self.stationary, self.horizon, self._squeeze = bool(stationary), horizon, squeeze
        self.plan = plan = _Plan(axes)
        self.n_axes = len(axes)
        self.t = 0  # samples returned
        self._computed = 0  # samples computed (a multiple of BLOCK)
        self._buf = None
        self._pos = 0
        B, kw = len(self.ids), dict(dtype=dtype, device=self.device)
        self._innov = NormalStream(seed, tag, plan.n_innov) if plan.n_innov else None
        z0 = NormalStream(seed, tag, plan.n_init).initial(self.ids, **kw) if plan.n_init else None
        phi = torch.tensor(plan.rec_phi, **kw)
        self._p1 = _powers(phi, _K1)
        self._psub = _powers(self._p1[_K1], _K2)
        self._sig = torch.tensor(plan.rec_sigma, **kw)
        self._wn = torch.tensor(plan.wn_sigma, **kw)
        self._qn = torch.tensor(plan.qn_scale, **kw)
        self._dr = torch.tensor(plan.dr_omega, dtype=torch.float64, device=self.device)
        self._xi = torch.zeros(B, plan.n_rec, **kw)  # recursion states in units of the innovation sd
        for r, init in enumerate(plan.rec_init):
            if init is not None and (self.stationary or not init[2]):
                self._xi[:, r] = z0[:, init[0]] / init[1]
        self._qn_prev = torch.zeros(B, len(plan.qn_init), **kw)  # u_{t-1} of each Difference term
        self._rc = torch.zeros(B, len(plan.rc_init), **kw)  # value of each Constant term
        for j, (c, zero_start) in enumerate(plan.qn_init):
            if self.stationary or not zero_start:
                self._qn_prev[:, j] = z0[:, c]
        for j, (c, zero_start) in enumerate(plan.rc_init):
            if self.stationary or not zero_start:
                torch.mul(z0[:, c], plan.rc_sigma[j], out=self._rc[:, j])
        self._native = None
        if self.device.type == "cpu" and dtype == torch.float64 and native_library() is not None:
            from ..native.sampling import NativeSampler

            self._native = NativeSampler(plan, self.n_axes, BLOCK)

    @property
    def batch_size(self) -> int:
        return len(self.ids)

    def next(self, T: int) -> torch.Tensor:
        """The next `T` samples: (B, T, n_axes), or (B, T) from `Sum.sampler`, in dtype on device."""
        if isinstance(T, bool) or not isinstance(T, int) or T < 0:
            raise bad_input("sampler.next", "T", T, "a non-negative number of samples")
        pieces, need = [], T
        while need > 0:
            if self._buf is None or self._pos == self._buf.shape[1]:
                self._refill(need)
            take = min(need, self._buf.shape[1] - self._pos)
            pieces.append(self._buf[:, self._pos : self._pos + take])
            self._pos += take
            need -= take
        self.t += T
        if not pieces:
            out = torch.empty(len(self.ids), 0, self.n_axes, dtype=self.dtype, device=self.device)
        elif len(pieces) == 1:
            out = pieces[0] if pieces[0].shape[1] == self._buf.shape[1] else pieces[0].clone()
        else:
            out = torch.cat(pieces, 1)
        return out[..., 0] if self._squeeze else out

    def _refill(self, need: int):
        B, C = len(self.ids), max(self.plan.n_innov, 1)
        unit = _UNIT if self.device.type == "cpu" else _UNIT_DEVICE
        n_max = max(1, unit // (max(B, 1) * BLOCK * C))
        want = need
        if self.horizon is not None:
            want = max(need, self.horizon - self._computed)
        n = min(n_max, -(-want // BLOCK))
        rows = max(1, unit // (n * BLOCK * C))  # replicates per work unit
        length = n * BLOCK
        if self._native is not None:
            # the compiled sampler keeps no normals and works at any offset: the whole request is one unit
            # (its buffer is what `next` returns), nothing past the horizon is computed
            length, rows = max(length, -(-need // BLOCK) * BLOCK), B
            if self.horizon is not None:
                length = min(length, want)
        keep = length
        if self._native is None and self.horizon is not None and 0 < self.horizon - self._computed < length:
            # the scan computes whole blocks, but nothing past the horizon is read: it is not stored (on a GPU,
            # a block of a million replicates would be 100 GB)
            keep = self.horizon - self._computed
        shape = (B, keep, self.n_axes)
        if _ops_for(self.device) is _NUMPY_OPS:  # keeps torch's intra-op threads out of the CPU path
            buf = torch.from_numpy(np.zeros(shape, dtype=np.float64 if self.dtype == torch.float64 else np.float32))
        else:
            buf = torch.zeros(shape, dtype=self.dtype, device=self.device)
        for r0 in range(0, B, rows):
            self._compute(buf[r0 : r0 + rows], r0, self._computed, length)
        self._computed += length
        self._buf, self._pos = buf, 0

    def _compute_native(self, out: torch.Tensor, rows: slice, t0: int):
        """`_compute` by the compiled sampler: its own normals (`NormalStream` keys), sequential recursions,
        over torch's intra-op thread count (`NativeSampler.add`; the values do not depend on it)."""
        ids = self.ids[rows]
        nS = out.shape[1]
        keys = self._innov.block_keys(ids, t0, nS) if self._innov is not None else np.zeros((len(ids), 1), np.uint64)
        parts = [np.ascontiguousarray(a[rows].numpy()) for a in (self._xi, self._qn_prev, self._rc)]
        # (the kernels' pointer() checks that every array, the output buffer included, is C-contiguous)
        self._native.add(keys, t0, nS, *parts, out.numpy(), threads=current())
        self._xi[rows] = torch.from_numpy(parts[0])
        self._qn_prev[rows] = torch.from_numpy(parts[1])

    def _compute(self, out: torch.Tensor, r0: int, t0: int, n_scan: int | None = None):
        """Add samples [t0, t0 + nS) of replicates ids[r0:r0 + Bg] into `out` (Bg, nS, n_axes), zero on entry;
        advances their states (past n_scan >= nS samples, whole blocks, of which the first nS are kept). With
        several torch threads on CPU the work runs in numpy on views of the same memory (see `_Ops`)."""
        plan = self.plan
        Bg, nS = out.shape[0], out.shape[1]
        rows = slice(r0, r0 + Bg)
        if self._native is not None:
            self._compute_native(out, rows, t0)
            return
        n_scan = nS if n_scan is None else n_scan
        z = self._innov.normal(self.ids[rows], t0, n_scan, dtype=self.dtype, device=self.device) if plan.n_innov \
            else None
        ops = _ops_for(self.device)
        a = ops.wrap
        out, xi, qn_prev, rc = a(out), a(self._xi), a(self._qn_prev), a(self._rc)
        z = a(z) if z is not None else None
        mul, add = ops.mul, ops.add
        R = plan.n_rec
        if R:
            xi[rows] = _ar_scan(z, R, a(self._p1), a(self._psub), xi[rows], a(self._sig))
        z = z[:, :nS] if z is not None else None
        for kind, runs in plan.groups:
            for a0, a1, i0 in runs:
                i1 = i0 + a1 - a0
                oa = out[:, :, a0:a1]
                if kind == "rec":
                    add(oa, z[:, :, i0:i1], out=oa)
                elif kind == "wn":
                    c0 = plan.wn_ch[i0]
                    add(oa, mul(z[:, :, c0 : c0 + a1 - a0], a(self._wn[i0:i1])), out=oa)
                elif kind == "qn":
                    c0 = plan.qn_ch[i0]
                    u = z[:, :, c0 : c0 + a1 - a0]
                    d = ops.empty_like(oa)
                    ops.sub(u[:, :1], qn_prev[rows, None, i0:i1], out=d[:, :1])
                    ops.sub(u[:, 1:], u[:, :-1], out=d[:, 1:])
                    mul(d, a(self._qn[i0:i1]), out=d)
                    add(oa, d, out=oa)
                    qn_prev[rows, i0:i1] = u[:, -1]
                elif kind == "dr":
                    steps = a(torch.arange(t0 + 1, t0 + nS + 1, dtype=torch.float64, device=self.device))
                    add(oa, ops.cast(mul(steps[:, None], a(self._dr[i0:i1])), oa), out=oa)
                else:  # rc
                    add(oa, rc[rows, None, i0:i1], out=oa)
