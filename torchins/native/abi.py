"""The kernels' calling convention as the Python side sees it: every exported function's argument and result
types (`declare`), and the constants and struct layouts of tins.h that both sides must agree on (`check`).

`check(lib)` compares the values the library reports (`tins_abi`, abi.c) with those of this package, the lane
count `LANES`, the row limit `filter.MAX_ROWS` and the sizes and field offsets of the ctypes structures in
`filter` and `sampling`, and raises `AbiMismatch` naming the first that differs: a library built from other
sources would otherwise read its arguments from the wrong places.
"""
from __future__ import annotations

import ctypes

from ..errors import TorchinsError

ABI_VERSION = 1  # TINS_ABI_VERSION of tins.h

_i64, _p, _int = ctypes.c_int64, ctypes.c_void_p, ctypes.c_int
_RUN = [_p, _p, _i64, _i64, _p, _p, _i64, _p, _p, _p, _i64, _p, _i64, _i64] + [_p] * 6
SIGNATURES = {  # name: (restype, argtypes), as in ekf.c, sampler.c, abi.c
    "tins_ekf_run": (_int, _RUN),
    "tins_ekf_shared_run": (_int, _RUN[:1] + [_p] + _RUN[1:]),
    "tins_ekf_stride": (_i64, [_i64]),
    "tins_lanes": (_i64, []),
    "tins_normals": (_int, [_i64, _i64, _i64, _i64, _i64, _p, _i64, _i64, _p, _i64]),
    "tins_counter_normals": (None, [ctypes.c_uint64, _i64, _i64, _p]),
    "tins_sample": (_int, [_p, _i64, _i64, _i64, _p, _i64, _p, _p, _p, _p]),
    "tins_sample_drawn": (_int, [_p, _i64, _i64, _p, _p, _p, _p, _p]),
    "tins_abi": (_i64, [_p, _i64]),
    "tins_source_id": (ctypes.c_char_p, []),
}
OPTIONAL = {"tins_variant": (ctypes.c_char_p, [])}  # install-time builds only


class AbiMismatch(TorchinsError):
    """The kernel library disagrees with this package on a constant or a struct layout."""


def declare(lib: ctypes.CDLL) -> ctypes.CDLL:
    """Set `restype` and `argtypes` of every kernel function of `lib`; an AttributeError names a missing one."""
    for name, (res, args) in SIGNATURES.items():
        fn = getattr(lib, name)
        fn.restype, fn.argtypes = res, args
    for name, (res, args) in OPTIONAL.items():
        fn = getattr(lib, name, None)
        if fn is not None:
            fn.restype, fn.argtypes = res, args
    return lib


# the fields of each struct of tins.h, in the order tins_abi reports their offsets
FIELDS = {
    "tins_model": ("S", "n", "m", "has_drift", "has_cross", "dt", "g", "phi", "q", "c", "drift", "xq", "chan",
                   "white", "hidx", "hsign", "rdiag"),
    "tins_noise": ("gyro", "accel", "gyro_row", "accel_row"),
    "tins_sampler": ("n_axes", "n_innov", "block", "n_rec", "n_qn", "n_dr", "n_rc", "depth", "src", "phi", "sig",
                     "scale", "keep", "qslot", "omega"),
}


def expected() -> list[tuple[str, int]]:
    """(name, value) of each constant and layout entry in the order of `tins_abi`, from the Python side (-1 for
    a field the ctypes structure lacks)."""
    from . import LANES
    from .filter import MAX_ROWS, _Model, _Noise
    from .sampling import _Sampler

    out = [("ABI version", ABI_VERSION), ("LANES", LANES), ("MAX_ROWS", MAX_ROWS)]
    for cname, st in (("tins_model", _Model), ("tins_noise", _Noise), ("tins_sampler", _Sampler)):
        out.append((f"sizeof({cname})", ctypes.sizeof(st)))
        out += [(f"offset of {cname}.{f}", getattr(st, f).offset if hasattr(st, f) else -1) for f in FIELDS[cname]]
    return out


def reported(lib: ctypes.CDLL) -> list[int]:
    """The values `tins_abi` of `lib` reports (declared first)."""
    n = int(lib.tins_abi(None, 0))
    buf = (ctypes.c_int64 * max(n, 1))()
    lib.tins_abi(ctypes.cast(buf, ctypes.c_void_p), n)
    return list(buf[:n])


def check(lib: ctypes.CDLL, path) -> None:
    """Raise `AbiMismatch` unless `lib` (loaded from `path`, declared) reports this package's constants."""
    want, got = expected(), reported(lib)
    for (name, value), theirs in zip(want, got):
        if value != theirs:
            raise AbiMismatch(f"{path}: the native kernels were built with {name} = {theirs}, torchins expects "
                              f"{value}: refusing to call them (a build from other sources; reinstall torchins)")
    if len(want) != len(got):
        raise AbiMismatch(f"{path}: the native kernels describe {len(got)} constants and layout entries, torchins "
                          f"expects {len(want)}: refusing to call them (a build from other sources; reinstall "
                          "torchins)")
