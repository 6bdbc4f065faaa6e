"""Data files named in config files: by path (relative to the config file) or by the name of a file of the data
folder (`torchins.data`), each with its SHA-256 (which enters a study's digest: a changed file is a different
study). Read by scenario files (`torchins.scenario`) and recording sections (`torchins.recordings`)."""
from __future__ import annotations

__all__ = ["FileHashes", "data_file", "file_digest", "is_path"]

import difflib
import hashlib
import pathlib

from . import data
from .config import Section, file_problem
from .errors import TorchinsError, describe


def file_digest(p: pathlib.Path) -> str:
    """SHA-256 (hex) of the file `p`, read in 1 MiB blocks."""
    h = hashlib.sha256()
    with open(p, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


class FileHashes(dict):
    """The files one scenario reads: resolved path -> SHA-256 (hex). `memo` (a dict, e.g. a
    `ScenarioCache.digests`) keeps digests by (path, size, modification time) across scenarios, so a file
    read by many builds is hashed once; without one every build hashes its files afresh."""

    def __init__(self, memo: dict | None = None):
        super().__init__()
        self.memo = memo

    def add(self, p: pathlib.Path) -> None:
        if self.memo is None:
            self[str(p)] = file_digest(p)
            return
        st = p.stat()
        key = (str(p), st.st_size, st.st_mtime_ns)
        if key not in self.memo:
            self.memo[key] = file_digest(p)
        self[str(p)] = self.memo[key]


def is_path(v: str) -> bool:
    """Whether a file name of a config is a path (it has a folder or a suffix), not a data-set name."""
    return "/" in v or "\\" in v or pathlib.Path(v).suffix != ""


def data_file(sec: Section, key: str, base: pathlib.Path, folder: str, suffix: str,
              hashes: dict) -> pathlib.Path:
    """A file named by `sec[key]`: a path (relative to the config file's folder `base`) or the name of a file of
    the data folder's `folder` (with `suffix`). Its digest goes into `hashes` (a `FileHashes` or a dict)."""
    v = sec.get(key)
    if not isinstance(v, str) or not v:
        raise sec.error(key, f"got {describe(v)}: expected a file path or the name of a data-set file")
    if is_path(v):
        p = pathlib.Path(v).expanduser()
        p = p if p.is_absolute() else (base / p).resolve()
        problem = file_problem(p)
        if problem:
            raise sec.error(key, f"file {v!r} {problem}")
    else:
        try:
            root = data.data_dir(near=base)
        except TorchinsError as e:
            raise sec.error(key, f"{v!r} names a data-set file, but {e}") from None
        p = root / folder / f"{v}{suffix}"
        if not p.is_file():
            known = sorted(q.stem for q in (root / folder).glob(f"*{suffix}"))
            close = difflib.get_close_matches(v, known, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            names = f"one of {', '.join(known)}" if known else f"a path (the folder holds no {suffix} files)"
            raise sec.error(key, f"no data-set file {v!r} in {root / folder}{hint}; expected {names}"
                                 f"{' or a path' if known else ''}")
    if isinstance(hashes, FileHashes):
        hashes.add(p)
    else:
        hashes[str(p)] = file_digest(p)
    return p
