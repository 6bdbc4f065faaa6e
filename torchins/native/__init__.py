"""Compiled CPU kernels, built from the C sources beside this file on first use.

The batched torch code runs everywhere (any device, differentiable), but on a CPU its per-replicate matrices are
so small that every torch operation costs more in dispatch and memory traffic than in arithmetic. These kernels
run the same computations replicate by replicate in C, eight replicates per SIMD lane group, so that a
replicate's state stays in the L1 cache for a whole time chunk.

The library is compiled once per source version, compiler and CPU with the system C compiler (`$CC`, default
`cc`) and cached in `$TORCHINS_CACHE` (default `~/.cache/torchins`, or the temporary directory when the home
is not writable). No compiler, a failed build, or `TORCHINS_NATIVE=0` leave `library()` returning None and the
torch code in charge; `unavailable()` says why.
"""
from __future__ import annotations

import ctypes
import hashlib
import os
import pathlib
import platform
import shutil
import subprocess
import sys
import tempfile
import threading

_HERE = pathlib.Path(__file__).resolve().parent
FLAGS = ["-O3", "-march=native", "-std=c11", "-fPIC", "-shared", "-fno-math-errno", "-fno-trapping-math"]
LANES = 8  # replicates per SIMD group; must match TINS_L in the sources

_lock = threading.Lock()
_state: dict = {}


def _sources() -> list[pathlib.Path]:
    return sorted(_HERE.glob("*.c")) + sorted(_HERE.glob("*.h"))


def _cache_dir() -> pathlib.Path:
    env = os.environ.get("TORCHINS_CACHE")
    if env:
        return pathlib.Path(env)
    home = pathlib.Path.home() / ".cache" / "torchins"
    try:
        home.mkdir(parents=True, exist_ok=True)
        if os.access(home, os.W_OK):
            return home
    except OSError:
        pass
    return pathlib.Path(tempfile.gettempdir()) / f"torchins-{os.getuid() if hasattr(os, 'getuid') else 'user'}"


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
    cc = os.environ.get("CC", "cc")
    if shutil.which(cc) is None:
        raise RuntimeError(f"no C compiler found (looked for {cc!r}; set CC to use another)")
    srcs = _sources()
    h = hashlib.sha256()
    for s in srcs:
        h.update(s.name.encode() + b"\0" + s.read_bytes())
    version = subprocess.run([cc, "--version"], capture_output=True, text=True).stdout
    h.update(" ".join(FLAGS).encode() + version.encode() + _cpu_id().encode() + platform.machine().encode())
    root = _cache_dir()
    root.mkdir(parents=True, exist_ok=True)
    lib = root / f"torchins-native-{h.hexdigest()[:20]}.so"
    if not lib.exists():
        # build beside the target and rename: concurrent builds (several processes) never load a partial file
        fd, tmp = tempfile.mkstemp(suffix=".so", dir=root)
        os.close(fd)
        cmd = [cc, *FLAGS, *[str(s) for s in srcs if s.suffix == ".c"], "-o", tmp, "-lm"]
        res = subprocess.run(cmd, capture_output=True, text=True)
        if res.returncode != 0:
            os.unlink(tmp)
            raise RuntimeError(f"compiling the native kernels failed ({' '.join(cmd)}):\n{res.stderr[-2000:]}")
        os.replace(tmp, lib)
    return ctypes.CDLL(str(lib))


def library() -> ctypes.CDLL | None:
    """The compiled kernels, or None when they cannot be used here (see `unavailable`)."""
    with _lock:
        if "lib" not in _state:
            if os.environ.get("TORCHINS_NATIVE", "1").strip().lower() in ("0", "false", "no", "off"):
                _state.update(lib=None, why="disabled by TORCHINS_NATIVE")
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
