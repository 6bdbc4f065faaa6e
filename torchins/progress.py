"""Progress of long commands on stderr: on a terminal one line rewritten in place with the share done, the
elapsed time and an ETA; elsewhere (a log file, a pipe, a batch job) one plain line every `EVERY` seconds, so
that a log shows the command alive without being flooded.

    bar = Progress("calibrate", total=12)
    for ...:
        bar.update(done, "gyro x GMWM")     # units of work done so far, and what is running
    bar.close("12 fits")                     # the final line, with the elapsed time

ETA: elapsed * (total - done) / done, from the work done so far (units of comparable cost).
"""
from __future__ import annotations

__all__ = ["EVERY", "Progress", "REDRAW", "format_seconds"]

import contextlib
import math
import sys
import threading
import time

EVERY = 10.0
"""Seconds between two progress lines when the stream is not a terminal."""
REDRAW = 0.5
"""Seconds between two redraws of the progress line on a terminal."""


def format_seconds(s: float) -> str:
    """"42s", "3m05s", "1h02m"; "?" for NaN."""
    if math.isnan(s):
        return "?"
    s = round(s)
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else (f"{s // 60}m{s % 60:02d}s" if s >= 60 else f"{s}s")


class Progress:
    """Progress of `total` units of work (module docstring); `enabled` False prints nothing.

    stream: default stderr; `tty`: whether to redraw in place (default: the stream's isatty()); every: s between
    plain lines; clock: a monotonic time in s (tests give their own).
    """

    def __init__(self, label: str, total: float, stream=None, enabled: bool = True, tty: bool | None = None,
                 every: float = EVERY, clock=time.monotonic):
        self.label, self.total, self.enabled, self.every, self.clock = label, float(total), bool(enabled), every, clock
        self.stream = stream or sys.stderr
        self.tty = getattr(self.stream, "isatty", lambda: False)() if tty is None else tty
        self.t0 = clock()
        self.done = 0.0
        self._last = self.t0
        self._drawn = self._started = False
        self._lock = threading.Lock()  # the ticker of `running` writes from its own thread

    def elapsed(self) -> float:
        return self.clock() - self.t0

    def eta(self) -> float:
        """Seconds left, from the rate so far (NaN before any work is done)."""
        return self.elapsed() * (self.total - self.done) / self.done if self.done > 0 else float("nan")

    def line(self, note: str = "") -> str:
        share = 100.0 * self.done / self.total if self.total > 0 else 100.0
        what = f" {note}" if note else ""
        return (f"{self.label}: {share:3.0f}%{what} | elapsed {format_seconds(self.elapsed())} | ETA "
                f"{format_seconds(self.eta())}")

    def update(self, done: float, note: str = "", force: bool = False) -> None:
        """Record `done` units finished (of `total`) and show it when due: on a terminal every `REDRAW` s (or
        now with `force`), else the first time and then every `every` s."""
        self.done = float(done)
        if not self.enabled:
            return
        now = self.clock()
        due = now - self._last >= (REDRAW if self.tty else self.every)
        if not (due or (force and self.tty) or not self._started):
            return
        self._last, self._started = now, True
        self._write(self.line(note))

    @contextlib.contextmanager
    def running(self, note: str = "", done: float | None = None):
        """Record `done` units finished (if given), show `note` when due and keep the line alive (elapsed,
        ETA) while the one long step inside runs."""
        self.update(self.done if done is None else done, note, force=True)
        if not self.enabled:
            yield self
            return
        stop = threading.Event()

        def tick():
            while not stop.wait(REDRAW if self.tty else 1.0):
                self.update(self.done, note)

        thread = threading.Thread(target=tick, daemon=True)
        thread.start()
        try:
            yield self
        finally:
            stop.set()
            thread.join()

    def _write(self, text: str) -> None:
        with self._lock:
            self._put(text)

    def _put(self, text: str) -> None:
        if self.tty:
            self.stream.write("\r" + text + "\033[K")
            self._drawn = True
        else:
            self.stream.write(text + "\n")
        self.stream.flush()

    def message(self, text: str) -> None:
        """A line of its own (a finished step, a warning) without breaking the progress line."""
        if not self.enabled:
            return
        with self._lock:
            if self._drawn:
                self.stream.write("\r\033[K")
                self._drawn = False
            self.stream.write(text + "\n")
            self.stream.flush()

    def close(self, note: str = "done") -> None:
        """The last line: what was done and the elapsed time."""
        if not self.enabled:
            return
        self.done = self.total
        self.message(f"{self.label}: {note} in {format_seconds(self.elapsed())}")
