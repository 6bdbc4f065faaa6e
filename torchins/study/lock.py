"""An advisory lock on a study folder: one run writes a folder at a time.

The lock is `flock` on the folder itself, held for the whole run: the kernel releases it when the process ends,
however it ends (SIGKILL included), so a stale lock never blocks a rerun, and no lock file is left in the folder.
Where the file system cannot lock a folder (some network file systems) or `fcntl` does not exist (Windows), the
lock is a no-op.
"""
from __future__ import annotations

__all__ = ["study_lock"]

import contextlib
import errno
import os
import pathlib

from ..errors import TorchinsError

try:
    import fcntl
except ImportError:  # pragma: no cover (Windows)
    fcntl = None


@contextlib.contextmanager
def study_lock(root):
    """Hold the lock of study folder `root` (created if needed) for the block; raise a TorchinsError naming the
    folder when another run holds it."""
    root = pathlib.Path(root)
    root.mkdir(parents=True, exist_ok=True)
    if fcntl is None:
        yield
        return
    fd = os.open(root, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            locked = True
        except OSError as e:
            if e.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                locked = False  # no locks on this file system: nothing to hold
            else:
                raise TorchinsError(f"{root}: another torchins run is writing this study folder: expected one run "
                                    "per folder at a time; wait for it to finish, or use another --out") from None
        try:
            yield
        finally:
            if locked:
                fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)
