"""Compiled CPU kernels, built from the C sources beside this file on first use.

The batched torch code runs everywhere (any device, differentiable), but on a CPU its per-replicate matrices are
so small that every torch operation costs more in dispatch and memory traffic than in arithmetic. These kernels
run the same computations replicate by replicate in C, eight replicates per SIMD lane group, so that a
replicate's state stays in the L1 cache for a whole time chunk.

The library is compiled once per source version, compiler and CPU with the system C compiler (`$CC`, a
command line, default `cc`) and cached in a private folder, checked before anything is loaded from it
(`torchins.native.cache`: owner, mode, checksum). No compiler, a failed build, or `TORCHINS_NATIVE=0` leave
`library()` returning None and the torch code in charge; `unavailable()` says why. A cache another user could
write raises `cache.UnsafeCache` (a `TorchinsError`) instead: running without the kernels would hide the
problem behind a slower run, and loading from it would run that user's code.
"""
from __future__ import annotations

import ctypes
import hashlib
import os
import pathlib
import platform
import subprocess
import sys
import threading

from . import cache

_HERE = pathlib.Path(__file__).resolve().parent
FLAGS = ["-O3", "-march=native", "-std=c11", "-fPIC", "-shared", "-fno-math-errno", "-fno-trapping-math"]
LANES = 8  # replicates per SIMD group; must match TINS_L in the sources

_lock = threading.Lock()
_state: dict = {}


def _sources() -> list[pathlib.Path]:
    return sorted(_HERE.glob("*.c")) + sorted(_HERE.glob("*.h"))


def _cpu_id() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith(("flags", "Features", "model name")):
                    return line
    except OSError:
        pass
    return platform.processor()


def _build() -> ctypes.CDLL:
    cc = cache.compiler()
    srcs = _sources()
    h = hashlib.sha256()
    for s in srcs:
        h.update(s.name.encode() + b"\0" + s.read_bytes())
    version = subprocess.run([*cc, "--version"], capture_output=True, text=True).stdout
    h.update(" ".join(cc + FLAGS).encode() + version.encode() + _cpu_id().encode() + platform.machine().encode())
    lib = cache.cache_dir() / f"torchins-native-{h.hexdigest()[:20]}.so"
    return cache.load(lib, lambda: cache.build(cc, FLAGS, srcs, lib))


def library() -> ctypes.CDLL | None:
    """The compiled kernels, or None when they cannot be used here (see `unavailable`)."""
    with _lock:
        if "lib" not in _state:
            if os.environ.get("TORCHINS_NATIVE", "1").strip().lower() in ("0", "false", "no", "off"):
                _state.update(lib=None, why=DISABLED)
            elif sys.byteorder != "little":
                _state.update(lib=None, why="native kernels assume a little-endian CPU")
            else:
                try:
                    _state.update(lib=_build(), why=None)
                except (OSError, RuntimeError, subprocess.SubprocessError) as e:
                    _state.update(lib=None, why=str(e))
        return _state["lib"]


def unavailable() -> str | None:
    """Why `library()` is None (None when the kernels are available)."""
    library()
    return _state["why"]


DISABLED = "disabled by TORCHINS_NATIVE"


def note_fallback(stream=None) -> None:
    """Say once per process, on stderr, that the compiled kernels cannot be used here, why, and the fix: the
    torch filter and sampler that take over are several times slower (they draw the same random numbers).
    Silent when the kernels work or `TORCHINS_NATIVE=0` asked for the portable path."""
    why = unavailable()
    if why is None or why == DISABLED or _state.get("noted"):
        return
    _state["noted"] = True
    (stream or sys.stderr).write(f"torchins: compiled CPU kernels unavailable ({why}); running the slower torch "
                                 "filter: install a C compiler (or set CC), or set TORCHINS_NATIVE=0 to choose "
                                 "this path and silence this line\n")


_SPARE: list = []  # one float64, allocated on first use


def pointer(a):
    """ctypes pointer to the data of a C-contiguous numpy array or CPU tensor (checked). A zero-size one gets the
    address of a spare element, a valid pointer that the kernels never read (torch gives empty tensors a null
    data pointer)."""
    import numpy as np
    import torch

    if isinstance(a, torch.Tensor):
        if a.device.type != "cpu" or not a.is_contiguous():
            raise ValueError("native kernels need contiguous CPU tensors")
        if a.numel() == 0:
            return pointer(a.numpy())
        return ctypes.c_void_p(a.data_ptr())
    if not isinstance(a, np.ndarray) or not a.flags.c_contiguous:
        raise ValueError("native kernels need C-contiguous numpy arrays")
    if a.size == 0:
        if not _SPARE:
            _SPARE.append(np.zeros(1))
        a = _SPARE[0]
    return ctypes.c_void_p(a.ctypes.data)
