"""The compiled sampler (sampler.c) for the per-axis sums of `torchins.processes`, float64 on the CPU.

One call adds a window of samples of a batch of replicates. With one thread (as the Monte-Carlo engine's
workers run) each block's normals are drawn and consumed chunk by chunk in the L1 cache. With several threads,
replicates are split between them; when there are fewer replicates than threads, the normals of a replicate's
time blocks are drawn by all threads ahead of its sequential recursions, through a small ring of block
buffers. The values are the same bit for bit whatever the thread count.
"""
from __future__ import annotations

import ctypes
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from . import library, pointer

_i64 = ctypes.c_int64
PIECE_BLOCKS = 2  # time blocks per piece of the draw-ahead pipeline
RING_PER_THREAD = 4  # buffers per helper thread
AHEAD = 2  # helpers draw pieces at least this far ahead of the one being consumed


class _Sampler(ctypes.Structure):
    _fields_ = [(f, _i64) for f in ("n_axes", "n_innov", "block", "n_rec", "n_qn", "n_dr", "n_rc", "depth")] + [
        (f, ctypes.c_void_p) for f in ("src", "phi", "sig", "scale", "keep", "qslot", "omega")]


def _check(rc: int):
    if rc != 0:
        raise MemoryError("native sampler: out of memory for its chunk buffers")


class NativeSampler:
    """The primitives of a `_Plan` (torchins.processes.sampling) as sampler.c reads them: for each position k,
    the index of the k-th term of each axis among a row's values (recursive channels, the WN/QN channels, the
    DR terms, the RC terms, then a -0.0 that pads the axes with fewer terms)."""

    def __init__(self, plan, n_axes: int, block: int):
        self.lib = library()
        C, n_dr, n_rc = plan.n_innov, len(plan.dr_omega), len(plan.rc_sigma)
        per_axis = [[] for _ in range(n_axes)]  # value index of each term, in term order (groups are position-major)
        # where each primitive kind's values sit in a row: innovation channels, then DR, then RC terms
        where = {"rec": lambda i: i, "wn": plan.wn_ch.__getitem__, "qn": plan.qn_ch.__getitem__,
                 "dr": lambda i: C + i, "rc": lambda i: C + n_dr + i}
        for kd, runs in plan.groups:
            for a0, a1, i0 in runs:
                for i, ax in enumerate(range(a0, a1), i0):
                    per_axis[ax].append(where[kd](i))
        depth = max((len(t) for t in per_axis), default=0)
        src = np.full((depth, n_axes), C + n_dr + n_rc, dtype=np.int64)
        for ax, t in enumerate(per_axis):
            src[: len(t), ax] = t
        scale, keep, qslot = np.zeros(C), np.zeros(C), np.zeros(C, dtype=np.int64)
        scale[plan.wn_ch] = plan.wn_sigma
        scale[plan.qn_ch] = plan.qn_scale
        keep[plan.qn_ch] = 1.0
        qslot[plan.qn_ch] = np.arange(len(plan.qn_ch))
        arrays = [(src.ravel(), np.int64), (plan.rec_phi, np.float64), (plan.rec_sigma, np.float64),
                  (scale, np.float64), (keep, np.float64), (qslot, np.int64), (plan.dr_omega, np.float64)]
        self._arr = [np.array(v, dtype=dt) for v, dt in arrays]  # kept alive for the C side
        self.n_innov, self.block = C, block
        self.spec = _Sampler(n_axes, C, block, plan.n_rec, len(plan.qn_ch), n_dr, n_rc, depth,
                             *[pointer(x) for x in self._arr])

    def add(self, keys: np.ndarray, t0: int, T: int, rec: np.ndarray, qn_prev: np.ndarray, rc: np.ndarray,
            out: np.ndarray, threads: int = 1) -> None:
        """Add samples [t0, t0 + T) into out (B, T, n_axes) float64; keys (B, nb) uint64 of the innovation
        blocks; rec (B, n_rec), qn_prev (B, n_qn) advanced in place; rc (B, n_rc); all C-contiguous. `threads`
        bounds the threads used (the result does not depend on it)."""
        B = out.shape[0]
        from ..rng import PARALLEL_MIN

        workers = threads if B * T * self.n_innov >= PARALLEL_MIN else 1
        if workers <= 1:
            self._fused(keys, t0, T, rec, qn_prev, rc, out)
        elif B >= workers:
            step = -(-B // workers)

            def part(r: int):
                s = slice(r, r + step)
                self._fused(keys[s], t0, T, rec[s], qn_prev[s], rc[s], out[s])

            with ThreadPoolExecutor(workers) as pool:
                list(pool.map(part, range(0, B, step)))
        else:
            for r in range(B):
                self._pipelined(keys[r], t0, T, rec[r], qn_prev[r], rc[r], out[r], workers)

    def _fused(self, keys, t0, T, rec, qn_prev, rc, out):
        B = out.shape[0]
        _check(self.lib.tins_sample(ctypes.byref(self.spec), _i64(B), _i64(t0), _i64(T), pointer(keys),
                                    _i64(keys.shape[1]), pointer(rec), pointer(qn_prev), pointer(rc),
                                    pointer(out)))

    def add_drawn(self, z: np.ndarray, t0: int, T: int, rec: np.ndarray, qn_prev: np.ndarray, rc: np.ndarray,
                  out: np.ndarray) -> None:
        """`add` for one replicate from its normals z (T, n_innov) of samples [t0, t0 + T), drawn beforehand
        (`NormalStream.normal`); rec (n_rec,), qn_prev (n_qn,) advanced in place; rc (n_rc,); out (T, n_axes)."""
        _check(self.lib.tins_sample_drawn(ctypes.byref(self.spec), _i64(t0), _i64(T), pointer(z),
                                          *(pointer(x) for x in (rec, qn_prev, rc)), pointer(out)))

    def _pipelined(self, keys, t0, T, rec, qn_prev, rc, out, workers):
        """One replicate over `workers` threads. keys (nb,); rec, qn_prev, rc its states; out (T, A).

        Helper threads draw the normals of pieces of PIECE_BLOCKS blocks ahead into a ring of buffers; this
        thread runs the recursions in time order, over a piece's buffer when it is ready, else drawing the
        piece itself (the fused kernel). It waits for a piece being drawn at most about the time it would take
        to compute it, so a helper that the OS does not run (a busy machine) costs little."""
        C, bl = self.n_innov, self.block
        span = PIECE_BLOCKS * bl
        edges = [t0, *range((t0 // span + 1) * span, t0 + T, span), t0 + T]
        pieces = list(zip(edges[:-1], edges[1:]))
        n, b0 = len(pieces), t0 // bl
        workers = min(workers, n)
        ring = min(RING_PER_THREAD * (workers - 1), n)
        if workers <= 1 or ring <= AHEAD:
            self._fused(keys[None], t0, T, rec[None], qn_prev[None], rc[None], out[None])
            return
        bufs = np.empty((ring, span, C))
        cond = threading.Condition()
        st = {"next": 1, "consumed": 0, "stop": False}  # the recursion thread starts on piece 0 itself
        owner = [-1] * ring  # piece being drawn into each buffer, -1 when none
        done = [False] * n

        def claim():
            """The next piece to draw ahead, or None when there are none left: AHEAD pieces or more past the one
            being consumed, so that the recursion thread rarely finds its next piece half drawn (it would draw
            the pieces between itself), and neither unread nor still being written."""
            with cond:
                while not st["stop"]:
                    j = max(st["next"], st["consumed"] + AHEAD)
                    if j >= n:
                        return None
                    if j < st["consumed"] + ring and owner[j % ring] < 0:
                        st["next"], owner[j % ring] = j + 1, j
                        return j
                    cond.wait()
            return None

        def helper():
            while (j := claim()) is not None:
                a, b = pieces[j]
                k0, k1 = a // bl - b0, (b - 1) // bl + 1 - b0
                ok = self.lib.tins_normals(_i64(1), _i64(C), _i64(bl), _i64(a), _i64(b - a), pointer(keys[k0:]),
                                           _i64(k1 - k0), _i64(k1 - k0), pointer(bufs[j % ring]),
                                           _i64(span * C)) == 0
                with cond:  # a failed draw (out of memory) is left to the recursion thread
                    owner[j % ring], done[j] = -1, ok
                    cond.notify_all()

        def fused(a, b):
            k0 = a // bl - b0
            self._fused(keys[None, k0 : (b - 1) // bl + 1 - b0], a, b - a, rec[None], qn_prev[None], rc[None],
                        out[None, a - t0 : b - t0])

        with ThreadPoolExecutor(workers - 1) as pool:
            helpers = [pool.submit(helper) for _ in range(workers - 1)]
            try:
                wait_s = 0.0
                for j, (a, b) in enumerate(pieces):
                    with cond:
                        if not done[j] and owner[j % ring] == j:
                            cond.wait_for(lambda j=j: done[j] or owner[j % ring] != j, timeout=wait_s)
                        ready = done[j]
                        st["next"] = max(st["next"], j + 1)
                    if ready:
                        self.add_drawn(bufs[j % ring, : b - a], a, b - a, rec, qn_prev, rc, out[a - t0 : b - t0])
                    else:
                        tic = time.perf_counter()
                        fused(a, b)
                        wait_s = time.perf_counter() - tic
                    with cond:
                        st["consumed"] = j + 1
                        cond.notify_all()
            finally:
                with cond:
                    st["stop"] = True
                    cond.notify_all()
            for h in helpers:
                h.result()
