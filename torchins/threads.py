"""Intra-op CPU threads: the one place that decides how many torch uses, and the block that applies it.

Policy
- Library calls run their work with `LIBRARY_THREADS` (1) intra-op thread. Their tensors are small (a few
  thousand elements per operation: 3x3 rotations, (B, 15..24) states, wavelet scales), where OpenMP's
  hand-offs and barriers cost more than the arithmetic, and on a shared or busy machine ten times more: one
  busy core stalls every barrier of a 2-thread team. Where parallelism pays, the library uses explicit workers
  over replicates or channels (`torchins.monte_carlo`'s batch workers, the study's cell workers), and each of
  those workers runs with one intra-op thread.
- The caller raises it explicitly: an argument (`threads=` of `wavelet_variance`, `run_losses`, ...),
  `RunOptions.threads`, or a block ``with torchins.threads.intra_op(4): ...``, whose count every library call
  inside it (in the same Python thread) then uses.
- Library calls never change the setting as a side effect: they run inside `intra_op`, which restores the
  calling thread's count on exit.

Several Python threads. torch (OpenMP build) keeps the count per OS thread once a thread has run an operation,
and seeds a new thread with the last value set anywhere. Blocks in two Python threads therefore do not change
each other's count; the module's lock and count of open blocks only keep the seed right: the thread that closes
the last open block is left at the count the first block found, so threads started after the calls get the
caller's count, not a library's. (With torch's native thread pool the count cannot change once work has
started; a block then changes nothing, as torch warns.)
"""
from __future__ import annotations

import functools
import threading

import torch

from .errors import bad_input

__all__ = ["LIBRARY_THREADS", "current", "intra_op", "library_call", "policy", "worker_init"]

LIBRARY_THREADS = 1

_lock = threading.Lock()
_local = threading.local()  # .explicit: the counts asked for explicitly by the enclosing blocks of this thread
_open = 0  # blocks that changed a thread's count and have not restored it yet (all threads)
_outer = 0  # the count the first of them found: what the last one out restores


def _check(where: str, n) -> int:
    if isinstance(n, bool) or not isinstance(n, int) and not hasattr(n, "__index__") or int(n) < 1:
        raise bad_input(where, "threads", n, "an integer >= 1 (intra-op CPU threads) or None")
    return int(n)


def policy(n: int | None = None, where: str = "threads") -> int:
    """The intra-op count a library call uses: `n` when given (checked), else the innermost explicit count of
    the enclosing `intra_op` blocks of this Python thread, else `LIBRARY_THREADS`."""
    if n is not None:
        return _check(where, n)
    explicit = getattr(_local, "explicit", None)
    return explicit[-1] if explicit else LIBRARY_THREADS


def current() -> int:
    """The calling thread's intra-op count now (what an enclosing block set): the number of explicit workers
    a kernel may split its work over without oversubscribing what the caller chose."""
    return torch.get_num_threads()


class intra_op:
    """Run a block with `n` intra-op threads in this Python thread, restoring its count after (re-entrant,
    thread-safe, see the module docstring). n = None: the policy's count (`policy()`); an explicit n also
    becomes the count of the library calls inside the block. `as` gives the count used.

    >>> import torch
    >>> before = torch.get_num_threads()
    >>> with intra_op() as n:
    ...     n == torch.get_num_threads() == 1
    True
    >>> torch.get_num_threads() == before
    True
    """

    __slots__ = ("n", "explicit", "before", "changed")

    def __init__(self, n: int | None = None, where: str = "threads"):
        self.explicit = n is not None
        self.n = policy(n, where)

    def __enter__(self) -> int:
        global _open, _outer
        if self.explicit:
            stack = getattr(_local, "explicit", None)
            if stack is None:
                stack = _local.explicit = []
            stack.append(self.n)
        self.before = torch.get_num_threads()
        self.changed = self.before != self.n
        if self.changed:  # the common nested case (already at n) takes no lock
            with _lock:
                if _open == 0:
                    _outer = self.before
                _open += 1
                torch.set_num_threads(self.n)
        return self.n

    def __exit__(self, *exc) -> bool:
        global _open
        if self.explicit:
            _local.explicit.pop()
        if self.changed:
            with _lock:
                _open -= 1
                torch.set_num_threads(_outer if _open == 0 else self.before)
        return False


def library_call(fn):
    """Decorator: run `fn` inside `intra_op()` (the policy's count), the restore included."""

    @functools.wraps(fn)
    def call(*args, **kwargs):
        with intra_op():
            return fn(*args, **kwargs)

    return call


def worker_init(*_ignored) -> None:
    """Initializer of a worker process (a study's process pool, a Dask worker via ``client.run``): the
    process's intra-op count becomes `LIBRARY_THREADS`, since parallelism comes from running many workers."""
    torch.set_num_threads(LIBRARY_THREADS)
