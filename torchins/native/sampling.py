"""The compiled sampler (sampler.c) for the per-axis sums of `torchins.processes`, float64 on the CPU."""
from __future__ import annotations

import ctypes

import numpy as np

from . import library, pointer

_i64 = ctypes.c_int64
_KIND = {"rec": 0, "wn": 1, "qn": 2, "dr": 3, "rc": 4}


class _Sampler(ctypes.Structure):
    _fields_ = [("n_axes", _i64), ("n_terms", _i64), ("n_innov", _i64), ("block", _i64),
                ("axis", ctypes.c_void_p), ("kind", ctypes.c_void_p), ("slot", ctypes.c_void_p),
                ("slot2", ctypes.c_void_p), ("a", ctypes.c_void_p), ("b", ctypes.c_void_p)]


class NativeSampler:
    """Terms of a `_Plan` (processes.py) in the order the plan adds them: position by position, kind by kind,
    so each axis sums its terms in their order."""

    def __init__(self, plan, n_axes: int, block: int):
        self.lib = library()
        axis, kind, slot, slot2, a, b = [], [], [], [], [], []
        for kd, runs in plan.groups:
            for a0, a1, i0 in runs:
                for k, ax in enumerate(range(a0, a1)):
                    i = i0 + k
                    axis.append(ax)
                    kind.append(_KIND[kd])
                    if kd == "rec":
                        slot.append(i), slot2.append(0), a.append(plan.rec_phi[i]), b.append(plan.rec_sigma[i])
                    elif kd == "wn":
                        slot.append(plan.wn_ch[i]), slot2.append(0), a.append(plan.wn_sigma[i]), b.append(0.0)
                    elif kd == "qn":
                        slot.append(plan.qn_ch[i]), slot2.append(i), a.append(plan.qn_scale[i]), b.append(0.0)
                    elif kd == "dr":
                        slot.append(0), slot2.append(0), a.append(plan.dr_omega[i]), b.append(0.0)
                    else:
                        slot.append(i), slot2.append(0), a.append(0.0), b.append(0.0)
        self._arr = [np.array(v or [0], dtype=dt) for v, dt in ((axis, np.int64), (kind, np.int64),
                                                               (slot, np.int64), (slot2, np.int64),
                                                               (a, np.float64), (b, np.float64))]
        self.n_innov, self.block = plan.n_innov, block
        self.spec = _Sampler(n_axes, len(axis), plan.n_innov, block, *[pointer(x) for x in self._arr])

    def add(self, keys: np.ndarray, t0: int, T: int, rec: np.ndarray, qn_prev: np.ndarray, rc: np.ndarray,
            out: np.ndarray) -> None:
        """Add samples [t0, t0 + T) into out (B, T, n_axes) float64; keys (B, nb) of the innovation blocks;
        rec (B, n_rec), qn_prev (B, n_qn) advanced in place; rc (B, n_rc)."""
        B = out.shape[0]
        scratch = np.empty(max(self.block * self.n_innov, 1))
        f = lambda x: x if x.size else np.zeros((B, 1))  # noqa: E731 - a valid pointer for empty state arrays
        self.lib.tins_sample(ctypes.byref(self.spec), _i64(B), _i64(t0), _i64(T), pointer(keys), _i64(keys.shape[1]),
                             pointer(f(rec)), _i64(rec.shape[1]), pointer(f(qn_prev)), _i64(qn_prev.shape[1]),
                             pointer(f(rc)), _i64(rc.shape[1]), pointer(out), pointer(scratch))
