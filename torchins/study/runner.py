"""Sweep runner: plan the cells of a validated study, skip the finished ones, run the rest on an executor."""
from __future__ import annotations

__all__ = ["Eta", "RunSummary", "raise_failures", "run_study", "study_description"]

import dataclasses
import datetime
import math
import pathlib
import sys
import time
from typing import TYPE_CHECKING, Callable

from ..errors import TorchinsError
from ..progress import EVERY, REDRAW
from ..progress import format_seconds as _fmt
from ..sizing import allow_large, check_run, estimate
from .executor import SerialExecutor
from .lock import study_lock
from .pipeline import CellRunner, CellTask
from .store import Store

if TYPE_CHECKING:
    from ..scenario import Scenario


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
        cells={sc.cell_id(i, f, d): [i, f, d] for i, f, d in sc.cells()}, repeats=sc.repeats,
        conventions=dict(preset=sc.conventions, truth=sc.truth_start, sensors=sc.sensor_p0,
                         initial={k: getattr(sc.initial, k) for k in ("position", "velocity", "attitude")}),
        windows=sc.outputs["windows"],
        outages=[[o.start, o.end] for o in sc.gnss.outages], compare=sc.outputs["compare"],
        pairs=sc.outputs["pairs"],
        level=sc.outputs["level"], alpha=sc.outputs["alpha"], n_runs=sc.n_runs, seed=sc.seed,
        trajectory=dict(name=str(traj.name), t0=float(traj.t[0]), t1=float(traj.t[-1]), freq=float(traj.freq),
                        n_samples=len(traj)),
        calibration=None if sc.calibration is None else dict(
            methods=list(sc.calibration.methods), n_samples=sc.calibration.n_samples,
            variants={k: dict(method=m, rule=o.get("rule"), turn_on_bias=o.get("turn_on_bias"))
                      for k, (m, o) in sc.calibration.variants.items()},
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
        self.stream.write(("\r" if self.tty else "") + f"[{self.done + 1}/{self.total}] {task.cell} "
                          f"{100 * frac:3.0f}% | elapsed {_fmt(now - self.t0)} | ETA {_fmt(self.eta(frac))}"
                          + ("   " if self.tty else "\n"))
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


def run_study(sc: Scenario, out: str | pathlib.Path, executor: object = None,
              progress: bool | Callable | None = True, overwrite: bool = False, force: bool = False) -> RunSummary:
    """Run every cell of the validated study `sc` that `out` does not hold yet; write each atomically.

    Args:
        sc: a validated `Scenario` (`torchins.scenario.load_scenario`).
        out: the output folder (layout in `torchins.study.store`). It must be new, empty, or hold this same study
            (same digest: a rerun skips its finished cells, retries failed ones and removes the temporary files of
            a killed run); another study's folder is an error raised before any work, unless `overwrite` discards
            its results first. One folder is written by one run at a time.
        executor: a `SerialExecutor` (default) or `FuturesExecutor` (process pool, Dask; see `executor`).
        progress: True (stderr lines with an ETA), False, or a callable(done_cells, total_cells, eta_s).
        overwrite: discard another study's results in `out` first.
        force: run even when the up-front estimate (`torchins.sizing`) exceeds this machine.

    Returns:
        `RunSummary`: how many cells were planned, run and skipped, the failed ones with their errors, the
    wall time (s).

    Raises:
        TorchinsError: `out` holds another study, another run is writing it (`torchins.study.lock`), or the
            estimate exceeds this machine without `force`.

    Example:
        >>> import tempfile
        >>> from torchins.scenario import load_scenario
        >>> sc = load_scenario("quickstart", n_runs=2, overrides=["trajectory.duration=4", "gnss.outages=[]"])
        >>> with tempfile.TemporaryDirectory() as out:
        ...     summary = run_study(sc, out, progress=False)
        >>> summary.planned == summary.ran and not summary.failed
        True
    """
    t0 = time.perf_counter()
    store = Store(out)
    store.check(sc.digest, sc.name, overwrite=overwrite, earlier=sc.earlier_digests)  # before the lock: a foreign folder is left as it is
    with allow_large(force):  # and a run beyond the machine is refused before anything is written
        check_run(sc, None if overwrite else sum(not store.finished(sc.cell_id(i, f, d), sc.digest)
                                                  for i, f, d in sc.cells()))
    with study_lock(store.root):
        store.check(sc.digest, sc.name, overwrite=overwrite, earlier=sc.earlier_digests)  # again: another run may have begun meanwhile
        return _run_locked(sc, store, executor, progress, overwrite, t0)


def _run_locked(sc, store: Store, executor, progress, overwrite: bool, t0: float) -> RunSummary:
    if overwrite:
        store.clear()
    store.remove_temporaries()
    desc = study_description(sc)
    old, problem = store.read_study()
    if problem:
        _note(f"{store.study_file}: damaged ({problem}); rebuilt from {sc.source}, whose digest its "
                        "cells carry")
    if old is not None:
        desc["cells"] = dict(old.get("cells", {}), **desc["cells"])
        desc["created"] = old.get("created")
    for m in store.cells():  # cells of this study that a lost study.json no longer listed
        if m.get("digest") == sc.digest and isinstance(m.get("instance"), int) and m.get("filter") in sc.filters:
            desc["cells"].setdefault(m["cell"], [m["instance"], m["filter"], m.get("draw")])
    desc.setdefault("created", None)
    desc["created"] = desc["created"] or datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
    store.init(desc)
    runner = CellRunner(sc)  # the cells run in this process share the study built here
    cells = sc.cells()
    todo = []
    for i, f, d in cells:
        cell = sc.cell_id(i, f, d)
        damage = store.damage(cell, sc.digest)
        if damage:
            _note(f"{store.root}: cell {cell} is damaged ({damage}); recomputing it")
        if damage or not store.finished(cell, sc.digest):
            todo.append(CellTask(source=sc.source, config=sc.config, digest=sc.digest, instance=i, filter=f,
                                 cell=cell, out=str(store.root), draw=d))
    if progress and not callable(progress) and len(todo) < len(cells):
        sys.stderr.write(f"{store.root}: {len(cells) - len(todo)} of {len(cells)} cells already finished\n")
    est = estimate(sc, len(todo))
    if progress and not callable(progress) and est.seconds > 60:
        sys.stderr.write(f"{store.root}: {len(todo)} cells to run, estimated {est}\n")
    bar = Eta(len(todo), progress)
    failed = {}
    executor = executor or SerialExecutor()
    try:
        for task, meta in executor.map(runner, todo, progress=bar.running):
            if meta.get("status") != "ok":
                failed[task.cell] = meta.get("error")
            bar.finished(task, meta)
            store.write_index()
    finally:
        store.write_index()
    return RunSummary(out=str(store.root), planned=len(cells), skipped=len(cells) - len(todo), ran=len(todo),
                      failed=failed, wall_s=time.perf_counter() - t0)


def _note(text: str) -> None:
    """A line on stderr about the folder, progress or not: what was found damaged and is repaired."""
    sys.stderr.write(text + "\n")
    sys.stderr.flush()


def raise_failures(summary: RunSummary) -> None:
    """A `TorchinsError` naming the first failed cell when `summary` records failures; nothing otherwise."""
    if summary.failed:
        first = next(iter(summary.failed.items()))
        raise TorchinsError(f"{summary.out}: {len(summary.failed)} of {summary.planned} cells failed (first: "
                            f"{first[0]}: {first[1]}); the others are saved, and a rerun retries the failed ones")
