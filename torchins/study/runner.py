"""Sweep runner: plan the cells of a validated study, skip the finished ones, run the rest on an executor."""
from __future__ import annotations

import dataclasses
import datetime
import math
import sys
import time
from typing import Callable

from ..errors import TorchinsError
from ..progress import EVERY, REDRAW
from ..progress import format_seconds as _fmt
from .executor import SerialExecutor
from .pipeline import CellTask, execute, remember
from .store import Store


@dataclasses.dataclass(frozen=True)
class RunSummary:
    """Outcome of `run_study`: cells planned, skipped (already finished), run now, and the failed ones
    (cell name -> error)."""

    out: str
    planned: int
    skipped: int
    ran: int
    failed: dict
    wall_s: float


def study_description(sc) -> dict:
    traj = sc.trajectory
    return dict(
        digest=sc.digest, name=sc.name, source=sc.source, config=sc.config,
        filters={n: f.kind for n, f in sc.filters.items()}, instances=sc.instances, axis=sc.axis, unit=sc.unit,
        cells={sc.cell_id(i, f): [i, f] for i, f in sc.cells()},
        outages=[[o.start, o.end] for o in sc.gnss.outages], compare=sc.outputs["compare"],
        level=sc.outputs["level"], alpha=sc.outputs["alpha"], n_runs=sc.n_runs, seed=sc.seed,
        trajectory=dict(name=str(traj.name), t0=float(traj.t[0]), t1=float(traj.t[-1]), freq=float(traj.freq),
                        n_samples=len(traj)),
        calibration=None if sc.calibration is None else dict(
            methods=list(sc.calibration.methods), n_samples=sc.calibration.n_samples,
            static=None if sc.calibration.static is None else sc.calibration.static.name),
    )


class Eta:
    """Progress of a study on stderr: cells done, the running cell's share, elapsed time and an ETA; on a
    terminal one line redrawn in place, elsewhere a line every `torchins.progress.EVERY` s (and one per cell)."""

    def __init__(self, total: int, enabled, stream=None):
        self.stream = stream or sys.stderr
        self.callback = enabled if callable(enabled) else None
        self.enabled = bool(enabled)
        self.tty = getattr(self.stream, "isatty", lambda: False)()
        self.total, self.done, self.t0 = total, 0, time.perf_counter()
        self._last = -math.inf

    def eta(self, frac: float = 0.0) -> float:
        work = self.done + frac
        el = time.perf_counter() - self.t0
        return el * (self.total - work) / work if work > 0 else float("nan")

    def running(self, task, frac: float):
        if not self.enabled or self.callback:
            return
        now = time.perf_counter()
        if now - self._last < (REDRAW if self.tty else EVERY) and (frac < 1 or not self.tty):
            return
        self._last = now
        self.stream.write(("\r" if self.tty else "") + f"[{self.done + 1}/{self.total}] {task.cell} {100 * frac:3.0f}% | "
                          f"elapsed {_fmt(now - self.t0)} | ETA {_fmt(self.eta(frac))}" + ("   " if self.tty else "\n"))
        self.stream.flush()

    def finished(self, task, meta: dict):
        self.done += 1
        if self.callback:
            self.callback(self.done, self.total, self.eta())
            return
        if not self.enabled:
            return
        status = "ok" if meta.get("status") == "ok" else f"FAILED ({meta.get('error')})"
        wall = meta.get("wall_s", {}).get("total", float("nan"))
        self.stream.write(("\r" if self.tty else "") + f"[{self.done}/{self.total}] {task.cell}: {status} in "
                          f"{wall:.1f} s | elapsed {_fmt(time.perf_counter() - self.t0)} | ETA "
                          f"{_fmt(self.eta())}" + ("          \n" if self.tty else "\n"))
        self.stream.flush()




def run_study(sc, out, executor=None, progress: bool | Callable | None = True, overwrite: bool = False) -> RunSummary:
    """Run every cell of the validated study `sc` that `out` does not hold yet; write each atomically.

    out: the output folder (layout in `torchins.study.store`). It must be new, empty, or hold this same study
    (same digest: a rerun skips its finished cells, retries failed ones and removes the temporary files of a
    killed run); another study's folder is an error raised before any work, unless `overwrite` discards its
    results first. One folder is written by one run at a time.
    executor: a `SerialExecutor` (default) or `FuturesExecutor` (process pool, Dask; see `executor`).
    progress: True (stderr lines with an ETA), False, or a callable(done_cells, total_cells, eta_s).
    """
    t0 = time.perf_counter()
    store = Store(out)
    store.check(sc.digest, sc.name, overwrite=overwrite)
    if overwrite:
        store.clear()
    store.remove_temporaries()
    desc = study_description(sc)
    old = store.study()
    if old is not None:
        desc["cells"] = dict(old.get("cells", {}), **desc["cells"])
        desc["created"] = old.get("created")
    desc.setdefault("created", None)
    desc["created"] = desc["created"] or datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
    store.init(desc)
    remember(sc)
    cells = sc.cells()
    todo = [CellTask(source=sc.source, config=sc.config, digest=sc.digest, instance=i, filter=f,
                     cell=sc.cell_id(i, f), out=str(store.root))
            for i, f in cells if not store.finished(sc.cell_id(i, f), sc.digest)]
    if progress and not callable(progress) and len(todo) < len(cells):
        sys.stderr.write(f"{store.root}: {len(cells) - len(todo)} of {len(cells)} cells already finished\n")
    bar = Eta(len(todo), progress)
    failed = {}
    executor = executor or SerialExecutor()
    try:
        for task, meta in executor.map(execute, todo, progress=bar.running):
            if meta.get("status") != "ok":
                failed[task.cell] = meta.get("error")
            bar.finished(task, meta)
            store.write_index()
    finally:
        store.write_index()
    return RunSummary(out=str(store.root), planned=len(cells), skipped=len(cells) - len(todo), ran=len(todo),
                      failed=failed, wall_s=time.perf_counter() - t0)


def raise_failures(summary: RunSummary) -> None:
    if summary.failed:
        first = next(iter(summary.failed.items()))
        raise TorchinsError(f"{summary.out}: {len(summary.failed)} of {summary.planned} cells failed (first: "
                            f"{first[0]}: {first[1]}); the others are saved, and a rerun retries the failed ones")
