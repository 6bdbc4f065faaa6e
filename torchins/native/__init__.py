"""Compiled CPU kernels (the C sources beside this file), loaded with ctypes.

The batched torch code runs everywhere (any device, differentiable), but on a CPU its per-replicate matrices are
so small that every torch operation costs more in dispatch and memory traffic than in arithmetic. These kernels
run the same computations replicate by replicate in C, eight replicates per SIMD lane group, so that a
replicate's state stays in the L1 cache for a whole time chunk.

Where the library comes from, in order of preference:

1. the install-time build (`build.py`, run by setup.py): `_kernels<suffix>` in this folder, one binary with a
   variant per x86-64 level chosen at load time; used when it loads, was built from the sources beside it
   (`tins_source_id`) and agrees with the Python side (`abi.check`); nothing is written anywhere
   (`TORCHINS_KERNEL_LEVEL=baseline` makes it run its baseline variant, for comparisons);
2. else a build made now with the system C compiler (`$CC`, a command line, default `cc`, `-march=native`),
   once per source version, compiler and CPU, cached in a private folder checked before anything is loaded
   from it (`torchins.native.cache`: owner, mode, checksum), and checked like the first (`TORCHINS_NATIVE=build`
   goes straight to this build, tuned for this very CPU);
3. else none: `library()` returns None and the torch code is in charge, `unavailable()` says why and
   `note_fallback` says it once on stderr. `TORCHINS_NATIVE=0` chooses this path.

A cache another user could write raises `cache.UnsafeCache` (a `TorchinsError`) instead: running without the
kernels would hide the problem behind a slower run, and loading from it would run that user's code.
"""
from __future__ import annotations

import ctypes
import hashlib
import importlib.machinery
import os
import pathlib
import platform
import subprocess
import sys
import threading

from . import abi, build, cache

_HERE = pathlib.Path(__file__).resolve().parent
FLAGS = ["-O3", "-march=native", "-std=c11", "-fPIC", "-shared", "-fno-math-errno", "-fno-trapping-math"]
LANES = 8  # replicates per SIMD group: TINS_L of tins.h (checked at load, `abi.check`)

_lock = threading.Lock()
_state: dict = {}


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
    srcs = build.sources()
    h = hashlib.sha256(build.source_id().encode())
    version = subprocess.run([*cc, "--version"], capture_output=True, text=True).stdout
    h.update(" ".join(cc + FLAGS).encode() + version.encode() + _cpu_id().encode() + platform.machine().encode())
    lib = cache.cache_dir() / f"torchins-native-{h.hexdigest()[:20]}.so"
    loaded = abi.declare(cache.load(lib, lambda: cache.build(cc, FLAGS, srcs, lib)))
    abi.check(loaded, lib)
    _state["origin"] = f"built at run time with {' '.join(cc)} -march=native, cached in {lib}"
    return loaded


def installed_path() -> pathlib.Path | None:
    """The install-time build's library in this folder, or None when there is none."""
    for suffix in importlib.machinery.EXTENSION_SUFFIXES:
        p = _HERE / f"{build.NAME}{suffix}"
        if p.is_file():
            return p
    return None


def _installed() -> tuple[ctypes.CDLL | None, str | None]:
    """(the install-time build, None) when it is usable, else (None, why not); `abi.AbiMismatch` when it
    disagrees with the Python side."""
    path = installed_path()
    if path is None:
        return None, "no install-time build"
    try:
        lib = abi.declare(ctypes.CDLL(str(path)))
    except (OSError, AttributeError) as e:
        return None, f"the install-time build {path} is unusable ({e})"
    if lib.tins_source_id().decode() != build.source_id():
        return None, f"the install-time build {path} was made from other sources than those beside it"
    abi.check(lib, path)
    variant = lib.tins_variant().decode() if hasattr(lib, "tins_variant") else "?"
    _state["origin"] = f"install-time build {path}, {variant} variant"
    return lib, None


def library() -> ctypes.CDLL | None:
    """The compiled kernels, or None when they cannot be used here (see `unavailable`)."""
    with _lock:
        if "lib" not in _state:
            choice = os.environ.get("TORCHINS_NATIVE", "1").strip().lower()
            if choice in ("0", "false", "no", "off"):
                _state.update(lib=None, why=DISABLED, origin=None)
            elif sys.byteorder != "little":
                _state.update(lib=None, why="native kernels assume a little-endian CPU", origin=None)
            else:
                _state.update(lib=None, why=None, origin=None)
                try:
                    # TORCHINS_NATIVE=build: the run-time build for this very CPU (-march=native) instead
                    lib, first = (None, "TORCHINS_NATIVE=build") if choice == "build" else _installed()
                except abi.AbiMismatch as e:
                    lib, first = None, str(e)
                if lib is None:
                    try:
                        lib = _build()
                    except (OSError, RuntimeError, subprocess.SubprocessError, abi.AbiMismatch) as e:
                        _state.update(why=f"{first}; {e}")
                _state["lib"] = lib
        return _state["lib"]


def origin() -> str | None:
    """Where the kernels in use come from (the install-time build and its variant, or the run-time build and
    its cache file); None when they are unavailable."""
    library()
    return _state.get("origin")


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
                                 "filter: reinstall torchins with a C compiler, or install one (or set CC), or set "
                                 "TORCHINS_NATIVE=0 to choose this path and silence this line\n")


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
