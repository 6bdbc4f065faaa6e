"""An advisory lock on a study folder: one run writes a folder at a time.

The lock is `flock` on the file `LOCK_NAME` in the folder, held for the whole run: the kernel releases it when
the process ends, however it ends (SIGKILL included), so a stale lock never blocks a rerun. The file itself stays
(removing it would race with a run that has just opened it); it holds the id of the last process that locked it.
Where `fcntl` does not exist (Windows) the lock is a no-op.
"""
from __future__ import annotations

import contextlib
import os
import pathlib

from ..errors import TorchinsError

LOCK_NAME = ".torchins.lock"

try:
    import fcntl
except ImportError:  # pragma: no cover (Windows)
    fcntl = None


@contextlib.contextmanager
def study_lock(root):
    """Hold the lock of study folder `root` (created if needed) for the block; raise a TorchinsError naming the
    folder and the process that holds it when another run does."""
    root = pathlib.Path(root)
    root.mkdir(parents=True, exist_ok=True)
    if fcntl is None:
        yield
        return
    fd = os.open(root / LOCK_NAME, os.O_RDWR | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0), 0o666)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "unknown"
            raise TorchinsError(f"{root}: another torchins run (process {holder}) is writing this study folder: "
                                "expected one run per folder at a time; wait for it to finish, or use another "
                                "--out") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, str(os.getpid()).encode(), 0)
        try:
            yield
        finally:
            fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)
