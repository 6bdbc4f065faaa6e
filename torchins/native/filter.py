"""The compiled error-state EKF (ekf.c) behind the interface the time loop needs.

`NativeFilter(ss, dt, g, measurements)` holds the model constants, one kernel model per measurement (its rows
and noise); `start` packs the initial states of B replicates into groups of `LANES` (the last group padded with
copies of the last replicate, whose results are discarded); `run` steps a time chunk with the fixes of one
measurement and writes the outputs of its output epochs. All arrays are float64 numpy.

The kernel measures components of position and velocity: row r of a measurement reads sign_r * x[idx_r] of the
error state with idx_r < 6 and sign_r = +-1 (GNSS position/velocity, barometric altitude = -down).
"""
from __future__ import annotations

import ctypes

import numpy as np
import torch

from ..errors import TorchinsError
from . import LANES, library, pointer, unavailable

_c_i64 = ctypes.c_int64
_ptr = ctypes.c_void_p


class _Model(ctypes.Structure):
    _fields_ = [("S", _c_i64), ("n", _c_i64), ("m", _c_i64), ("has_drift", _c_i64), ("has_cross", _c_i64),
                ("dt", ctypes.c_double), ("g", ctypes.c_double),
                ("phi", _ptr), ("q", _ptr), ("c", _ptr), ("drift", _ptr), ("xq", _ptr), ("chan", _ptr),
                ("white", _ptr), ("hidx", _ptr), ("hsign", _ptr), ("rdiag", _ptr)]


class _Noise(ctypes.Structure):
    _fields_ = [("gyro", _ptr), ("accel", _ptr), ("gyro_row", _c_i64), ("accel_row", _c_i64)]


def _noise_view(x: torch.Tensor) -> tuple:
    """(array, pointer, row stride) of a float64 CPU tensor (B, T, 3) whose samples are contiguous rows of 3
    (the batch dimension may be strided, as in a slice of a longer buffer), else of a contiguous copy; the
    array is what the pointer reads, to be kept alive while it is used."""
    if x.dtype != torch.float64 or x.device.type != "cpu" or x.stride(2) != 1 or (x.shape[1] > 1 and x.stride(1) != 3):
        x = x.to(device="cpu", dtype=torch.float64).contiguous()
    return x, ctypes.c_void_p(x.data_ptr()), x.stride(0)


MAX_ROWS = 8  # measurement rows per fix handled by the kernel: TINS_MAX_ROWS of tins.h (checked at load)


SUPPORTED = "the compiled filter supports GNSS position/velocity and barometer rows"


def kernel_rows(H) -> tuple | None:
    """(idx (m,) int64, sign (m,) float64) of a constant Jacobian H (m, 9) whose every row reads one position or
    velocity component with sign +-1, else None."""
    H = np.asarray(torch.as_tensor(H).detach().cpu(), dtype=np.float64)
    if H.ndim != 2 or H.shape[1] != 9:
        return None
    nz = H != 0
    if not (nz.sum(1) == 1).all() or nz[:, 6:].any():
        return None
    idx = nz.argmax(1)
    sign = H[np.arange(len(H)), idx]
    return (idx.astype(np.int64), sign) if np.all(np.abs(sign) == 1.0) else None


def measurement_why_not(m) -> str | None:
    """None when the kernel can process measurement `m` (a `torchins.aiding.Measurement`), else why."""
    if not m.constant_jacobian:
        why = "its Jacobian depends on the state"
    elif m.native_rows() is None:
        why = "it has no rows the compiled filter knows"
    elif len(m.rows()) > MAX_ROWS:
        return f"{m.name}: more than {MAX_ROWS} measurement rows per fix"
    else:
        return None
    return f"{m.name}: {why}; {SUPPORTED}"


def why_not(ss, dtype, device, aiding=()) -> str | None:
    """None when the native filter can run this request (state space `ss`, dtype, device, the measurements
    `aiding`), else the reason."""
    if torch.device(device).type != "cpu":
        return f"the native filter runs on the CPU (device {device} requested)"
    if dtype != torch.float64:
        return f"the native filter computes in float64 ({dtype} requested)"
    if any(isinstance(t, torch.Tensor) and t.requires_grad for t in (ss.phi, ss.q, ss.white, ss.cross, ss.drift)):
        return "the filter model's parameters require gradients (only the torch filter is differentiable)"
    for m in aiding:
        why = measurement_why_not(m)
        if why:
            return why
    if ss.n > 1 and not bool((ss.channel[1:] >= ss.channel[:-1]).all()):
        return "the state space does not number its states channel by channel"
    return unavailable()


class NativeFilter:
    """Constants of the compiled filter for one `StateSpace`, IMU period dt (s), gravity g (m/s^2) and the
    measurements `measurements`: (H (m, 9) constant Jacobian of [dp, dv, dtheta], sigmas (m,) standard deviations
    of the rows' white noise) pairs, one kernel model each; dtype and device are those of the request (an error
    says why the native filter cannot serve it)."""

    def __init__(self, ss, dt: float, g: float, measurements, dtype=torch.float64, device="cpu"):
        why = why_not(ss, dtype, device)
        rows = [kernel_rows(H) for H, _ in measurements]
        if why is None and any(r is None for r in rows):
            why = f"a measurement's rows are not position or velocity components; {SUPPORTED}"
        if why is None and any(len(r[0]) > MAX_ROWS for r in rows):
            why = f"more than {MAX_ROWS} measurement rows per fix"
        if why:
            raise TorchinsError(f"monte_carlo: backend 'native' is unavailable: {why}")
        self.lib = library()
        f64 = lambda t: np.ascontiguousarray(np.asarray(torch.as_tensor(t).detach().cpu(), dtype=np.float64))  # noqa: E731
        self.S = ss.n
        self.n = 9 + self.S
        self._arrays = dict(
            phi=f64(ss.phi), q=f64(ss.q), c=f64(ss.c), drift=f64(ss.drift),
            xq=f64(ss.c.abs() * ss.cross), chan=np.ascontiguousarray(ss.channel.cpu().numpy(), dtype=np.int64),
            white=f64(ss.white),
        )
        process = [pointer(self._arrays[k]) for k in ("phi", "q", "c", "drift", "xq", "chan", "white")]
        self._rows = [(idx, sign, np.asarray(sig, dtype=np.float64) ** 2)
                      for (idx, sign), (_, sig) in zip(rows, measurements)]
        self.models = [_Model(self.S, self.n, len(idx), int(ss.has_drift), int(ss.has_cross), float(dt), float(g),
                              *process, pointer(idx), pointer(sign), pointer(rdiag))
                       for idx, sign, rdiag in self._rows]
        self.stride = int(self.lib.tins_ekf_stride(_c_i64(self.S)))

    def start(self, p: torch.Tensor, v: torch.Tensor, R: torch.Tensor, x: torch.Tensor, P: torch.Tensor) -> np.ndarray:
        """Group state (ng, stride, LANES) from p (B, 3), v (B, 3), R (B, 3, 3), x (B, S), P (n, n) common; the
        sensor block's lazy form starts at P itself (decay 1, accumulated noise 0, see ekf.c)."""
        B = p.shape[0]
        ng = -(-B // LANES)
        lazy = torch.cat([torch.ones(self.S), torch.zeros(self.S)]).to(p).expand(B, 2 * self.S)
        cols = torch.cat([p, v, R.reshape(B, 9), x.reshape(B, self.S), lazy,
                          P.reshape(1, -1).expand(B, self.n * self.n)], 1).to(torch.float64)  # (B, stride)
        pad = ng * LANES - B
        if pad:
            cols = torch.cat([cols, cols[-1:].expand(pad, -1)], 0)
        return aligned_copy(cols.reshape(ng, LANES, self.stride).permute(0, 2, 1).cpu().numpy())

    def finite(self, state: np.ndarray, B: int) -> np.ndarray:
        """(B,) bool: whether every state and covariance entry of each replicate is finite."""
        ok = np.isfinite(state).all(axis=1).reshape(-1)
        return ok[:B]

    def run(self, state: np.ndarray, B: int, noise, imu: np.ndarray, fix_step: np.ndarray,
            ytrue: np.ndarray, ynoise: np.ndarray, out_step: np.ndarray, e0: int, outs: dict,
            shared_ref: np.ndarray | None = None, model: int = 0) -> None:
        """Steps 0..T-1 (see ekf.c `tins_ekf_run`): noise a (gyro, accel) pair of (B, T, 3) tensors (rad/s,
        m/s^2; read in place when their rows of 3 are contiguous) or None, imu (T, 6); fixes at steps fix_step (J,)
        with ytrue (J, m) and ynoise (B, J, m); outputs at steps out_step, written into `outs` (B, E, ...)
        from epoch index e0. Step -1 means before the first sample. With `shared_ref` (the group state of the
        noise-free reference replicate, from `start`), the shared-gain mode (`tins_ekf_shared_run`). The fixes
        are those of measurement number `model`."""
        T = imu.shape[0]
        E = outs["p"].shape[1]
        head = [ctypes.byref(self.models[model])] + ([] if shared_ref is None else [pointer(shared_ref)])
        fn = self.lib.tins_ekf_run if shared_ref is None else self.lib.tins_ekf_shared_run
        if noise is None:
            nz = None
        else:
            # (views held in this frame until the kernel returns: a contiguous copy would else be freed)
            (_g, gp, gr), (_a, ap, ar) = _noise_view(noise[0]), _noise_view(noise[1])
            nz = _Noise(gp, ap, gr, ar)
        args = head + [pointer(state), _c_i64(B), _c_i64(T), None if nz is None else ctypes.byref(nz), pointer(imu),
                _c_i64(len(fix_step)), pointer(fix_step), pointer(ytrue), pointer(ynoise),
                _c_i64(len(out_step)), pointer(out_step), _c_i64(E), _c_i64(e0)]
        args += [pointer(outs[k]) for k in ("p", "v", "R", "x", "cov", "var")]
        if fn(*args) != 0:
            raise MemoryError("native filter: scratch allocation failed")


def aligned_copy(a: np.ndarray) -> np.ndarray:
    """C-contiguous float64 copy of `a` starting on a 64-byte boundary (the kernels' vector loads then never
    straddle two cache lines)."""
    buf = np.empty(a.size + 8)
    off = (-buf.ctypes.data % 64) // 8
    out = buf[off : off + a.size].reshape(a.shape)
    out[...] = a
    return out


def as_c(a, dtype=np.float64) -> np.ndarray:
    """C-contiguous numpy array (a copy only where needed) of a tensor or array."""
    return np.ascontiguousarray(np.asarray(a.detach().cpu() if isinstance(a, torch.Tensor) else a, dtype=dtype))
