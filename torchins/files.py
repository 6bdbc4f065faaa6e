"""Atomic file writes: a reader, or a run killed mid-way, sees the old file or the new one, never a part of one.

`atomic_write` writes the content to a temporary file in the target's folder, flushes it to disk, then renames
it over the target with `os.replace` (atomic, the two names being in one folder, hence on one file system). A
write that raises leaves the target untouched and removes its temporary; a killed process leaves the target
untouched and its temporary behind.

Temporaries are hidden names ending in `.tmp`, `.<name>.<random>.tmp` (`temporary_prefix(name)`, then 8
random hex digits, then `SUFFIX`): readers globbing `*.npz`, `*.json`, ... never pick one up, and the study
store (`torchins.study.Store`) finds and removes those a killed run left. The target gets the permissions a
plain `open(path, "w")` of a new file gives (0o666 less the process's umask at the time of the write, and the
folder's default ACL), not the private 0o600 of `tempfile.mkstemp`.

    from torchins.files import write_text, write_npz
    write_text("out/report.md", text)
    write_npz("out/summary.npz", {"times": t, "error": e})

`read_npz` and `read_npy` read back with a clear error for a file that is not one (numpy alone takes any
other file for a pickle and blames "pickled data").
"""
from __future__ import annotations

__all__ = ["SUFFIX", "atomic_write", "read_npy", "read_npz", "temporary_prefix", "write_bytes", "write_figure",
           "write_npz", "write_text"]

import contextlib
import errno
import os
import pathlib
import secrets

import numpy as np

from .errors import TorchinsError, bad_input

SUFFIX = ".tmp"
# O_EXCL: never reuse a name another writer holds; O_NOFOLLOW: never write through a planted link
_FLAGS = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_BINARY", 0)
_ATTEMPTS = 100  # 32 random bits per name: a second attempt is already improbable


def temporary_prefix(name: str) -> str:
    """How the temporaries of a file (or folder) called `name` begin: `.<name>.`."""
    return f".{name}."


def _create(path: pathlib.Path) -> tuple[int, pathlib.Path]:
    """Open a new temporary beside `path` for writing -> (file descriptor, its path)."""
    for _ in range(_ATTEMPTS):
        tmp = path.parent / f"{temporary_prefix(path.name)}{secrets.token_hex(4)}{SUFFIX}"
        try:
            # created by the kernel with 0o666 under the umask, as open() does (mkstemp would give 0o600)
            return os.open(tmp, _FLAGS, 0o666), tmp
        except FileExistsError:
            continue
    raise FileExistsError(errno.EEXIST, f"no free temporary name after {_ATTEMPTS} attempts", str(path))


def atomic_write(path: str | os.PathLike, write) -> pathlib.Path:
    """Call `write(f)` with `f` a binary file open on a temporary beside `path`, then rename it over `path`;
    return `path` as a Path. Whatever `write` raises propagates, with `path` unchanged and no temporary left."""
    path = pathlib.Path(path)
    fd, tmp = _create(path)
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())  # the rename must not reach the disk before the content does
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    return path


def write_bytes(path: str | os.PathLike, data: bytes) -> pathlib.Path:
    """Write `data` to `path` atomically; return `path`."""
    return atomic_write(path, lambda f: f.write(data))


def write_text(path: str | os.PathLike, text: str) -> pathlib.Path:
    """Write `text` to `path` atomically, encoded as UTF-8 whatever the locale; return `path`."""
    return write_bytes(path, text.encode("utf-8"))


def write_npz(path: str | os.PathLike, arrays: dict) -> pathlib.Path:
    """Write `arrays` ({name: array-like}) to `path` atomically as an uncompressed `.npz` (`numpy.savez`);
    return `path`. The name is kept as given: numpy appends `.npz` to names only, not to open files."""
    return atomic_write(path, lambda f: np.savez(f, **{k: np.asarray(v) for k, v in arrays.items()}))


def write_figure(path: str | os.PathLike, fig, dpi: float = 100) -> pathlib.Path:
    """Write the matplotlib Figure `fig` to `path` atomically, in the format its suffix names (".png", ".pdf",
    ".svg", ...); return `path`."""
    path = pathlib.Path(path)
    if not path.suffix:
        raise bad_input("write_figure", "path", str(path), "a name ending in the image format, e.g. '.png'")
    return atomic_write(path, lambda f: fig.savefig(f, format=path.suffix[1:], dpi=dpi))


# a zip begins with a local file header, or, when empty, with its end record
_SIGNATURES = {".npz": ((b"PK\x03\x04", b"PK\x05\x06"), "not a zip archive"),
               ".npy": ((b"\x93NUMPY",), "no .npy header")}


def _read_numpy(path, where: str, kind: str, take):
    """`take(np.load(path))`; a file that cannot be read as a `kind` file raises a TorchinsError
    `<where>: <path>: cannot read as an <kind> file (<reason>)`."""
    def unreadable(reason) -> TorchinsError:
        return TorchinsError(f"{where}: {path}: cannot read as an {kind} file ({reason})")

    signatures, wrong = _SIGNATURES[kind]
    try:
        with open(path, "rb") as fh:
            head = fh.read(len(signatures[0]))
    except OSError as exc:
        raise unreadable(exc.strerror or exc) from None
    # numpy takes any other file for a pickle and, pickles being refused, blames "pickled data"
    if not head:
        raise unreadable("the file is empty")
    if not head.startswith(signatures):
        raise unreadable(f"{wrong}: it begins with {head!r}")
    try:
        return take(np.load(path, allow_pickle=False))
    except Exception as exc:  # numpy, zipfile and zlib raise many types for a damaged file
        raise unreadable(exc) from None


def _members(z) -> dict:
    with z:
        return {k: z[k] for k in z.files}


def read_npz(path, where: str) -> dict[str, np.ndarray]:
    """Every array of the .npz archive `path`, as {name: array}. A file that is not one (a text file
    renamed, a truncated archive, object arrays, which would need pickle) raises a TorchinsError
    `<where>: <path>: cannot read as an .npz file (<reason>)`."""
    return _read_numpy(path, where, ".npz", _members)


def read_npy(path, where: str) -> np.ndarray:
    """The array of the .npy file `path`; a file that is not one raises a TorchinsError as `read_npz` does."""
    return _read_numpy(path, where, ".npy", np.asarray)
