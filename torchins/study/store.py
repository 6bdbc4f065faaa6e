"""The study folder: one file pair per finished cell, written atomically, readable without torchins.

Layout of an output folder `OUT`:

    OUT/study.json          what the study is: digest, name, source file, validated config, filters,
                            instances (parameter values), outages, the planned cells
    OUT/cells.csv           one row per cell present: cell, instance, filter, kind, status, wall_s, then one
                            column per instance parameter (rebuilt after every cell)
    OUT/cells/<cell>.json   metadata of a cell: status ("ok" or "failed" with the error), digest, instance and
                            its parameters, filter, fitted or given model strings, true model, calibration notes,
                            divergence (how many replicates diverged, when and why: `torchins.divergence`),
                            timings, versions, and `files`: the size and SHA-256 of each file it wrote
    OUT/cells/<cell>.npz    summary statistics of a cell (plain numpy arrays, no pickles; E output epochs):
        times (E,) s;  t_rel (E,) s from the start of the first GNSS outage (= times without outages)
        position_mean, orientation_mean (E,) m, rad: mean |error| over runs and the 3 axes (the paper's)
        position_axis, orientation_axis (E, 3): per axis;  position_norm, position_rms, orientation_norm,
        orientation_rms (E,): mean and RMS of the error norm
        predicted_sd (E, 6): filter standard deviation of [position (m), orientation (rad)], mean over runs
        nees_mean (E,): average NEES over runs; nees_bounds (2,): its two-sided (1 - alpha) chi-square bounds
        coverage (E,): fraction of runs whose NEES <= chi2_6(level); coverage_band (2,): level -+ 1.96 sd
        level, alpha, n_runs (0-d: replicates the statistics use); n_diverged (0-d) replicates left out as
        diverged, diverged_at (N,) s: when each replicate diverged (NaN: it did not)
        wv_tau (J,) s; wv_empirical, wv_ci_low, wv_ci_high (6, J): Haar wavelet variance of the calibration
        recording (channels gyro x, y, z, accel x, y, z; (rad/s)^2, (m/s^2)^2); wv_filter (6, J): the filter
        model's; wv_truth (6, J): the true model's (NaN where unknown); av_tau, av_empirical: Allan variance
        win_position, win_orientation (W, N) m, rad; win_orientation_axis (W, N, 3) rad; win_coverage (W, N):
        per-run means over the summary windows named by the cell's `windows` (`torchins.study.uncertainty`),
        from which the report's Monte-Carlo intervals come
    OUT/cells/<cell>.result.npz   with outputs.runs: the full `torchins.MonteCarloResult`
    OUT/report.md, OUT/report.html, OUT/*.png    the report (`torchins.study.report`)

    import json, numpy as np, pandas as pd
    cells = pd.read_csv("OUT/cells.csv")
    z = np.load("OUT/cells/i003-GMWM.npz"); meta = json.load(open("OUT/cells/i003-GMWM.json"))

A cell is finished when its `.json` says status "ok" with the study's digest and its files are those it lists
(sizes and checksums, `torchins.study.integrity`): the `.result.npz` and `.npz` are replaced into place first,
the `.json` last, each through a temporary file and `os.replace` (`torchins.files`), so a killed run leaves
either a whole cell or none (files of a cell without its `.json` are ignored and rewritten); a damaged cell is
reported and recomputed by the next run. Temporaries are hidden names ending in `.tmp` (`.<name>.<random>.tmp`,
a file or a folder), never `*.npz` or `*.json`. A run holds the folder's lock (`torchins.study.lock`) from
start to end, so a folder is written by one run at a time, and removes before it starts
the temporaries a killed run left behind (those of a report only once they are an hour old: a report may be
running beside it). `study.json` lists the names the study writes in the folder itself (`files`); with the
cells' own file lists it is the manifest of what `Store.clear` (`--overwrite`) may remove, and nothing else.
"""
from __future__ import annotations

__all__ = ["CELL_FORMAT", "INDEX_COLUMNS", "REPORT_TEMPORARY_AGE_S", "STUDY_FORMAT", "Store", "write_json"]

import contextlib
import csv
import io
import json
import os
import pathlib
import tempfile
import time

import numpy as np

from ..errors import TorchinsError
from ..files import SUFFIX, read_npz, temporary_prefix, write_npz, write_text
from .integrity import damaged_study_error, file_record, files_problem, study_problem

REPORT_TEMPORARY_AGE_S = 3600.0  # a report's temporaries younger than this may belong to a running report

STUDY_FORMAT = "torchins.study/1"
CELL_FORMAT = "torchins.study.cell/1"
INDEX_COLUMNS = ("cell", "instance", "filter", "draw", "kind", "status", "wall_s")


def write_json(path: pathlib.Path, obj) -> None:
    write_text(path, json.dumps(obj, indent=1, sort_keys=False, default=_jsonable))


def _jsonable(x):
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (pathlib.Path, tuple)):
        return str(x) if isinstance(x, pathlib.Path) else list(x)
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")


class Store:
    """An output folder of a study (module docstring); `root` need not exist yet."""

    def __init__(self, root: str | pathlib.Path) -> None:
        self.root = pathlib.Path(root)
        self.cells_dir = self.root / "cells"
        # records of the cell files this store has checked: each hashed once while it is unchanged
        self.checked: dict = {}

    # -------------------------------------------------------------------------------------- the study
    @property
    def study_file(self) -> pathlib.Path:
        return self.root / "study.json"

    def study(self) -> dict | None:
        """The study description, or None when the folder holds none; a damaged one raises a TorchinsError."""
        d, problem = self.read_study()
        if problem:
            raise damaged_study_error(self.study_file, problem)
        return d

    def read_study(self) -> tuple[dict | None, str | None]:
        """(study description, None), (None, None) when there is no study.json, or (None, what is wrong)."""
        if not self.study_file.is_file():
            return None, None
        try:
            d = json.loads(self.study_file.read_bytes())
        except (OSError, ValueError) as e:
            return None, f"unreadable: {e}"
        if not isinstance(d, dict) or d.get("format") != STUDY_FORMAT:
            return None, f"format = {d.get('format') if isinstance(d, dict) else d!r}, expected {STUDY_FORMAT!r}"
        problem = study_problem(d)
        return (None, problem) if problem else (d, None)

    def cell_digests(self) -> set:
        """Digests of the studies whose cells the folder holds."""
        return {m.get("digest") for m in self.cells()}

    def check(self, digest: str, name: str, overwrite: bool = False, earlier: tuple = ()) -> None:
        """Raise before any work when the folder holds another study's results (or other files); `earlier`: the
        digests this study had under the random generators of earlier versions."""
        if overwrite or not self.root.exists():
            return
        if not self.root.is_dir():
            raise TorchinsError(f"{self.root}: exists and is not a folder: expected an output folder")
        old, problem = self.read_study()
        if problem:
            others = self.cell_digests() - {digest}
            if others:
                raise TorchinsError(f"{self.study_file}: damaged ({problem}), and the folder holds cells of another "
                                    f"study (digest {sorted(others)[0]}): expected a new folder (--out DIR) or "
                                    "--overwrite to discard them")
            return  # the cells are this study's (or there are none): the run rebuilds study.json
        if old is None:
            if self.cells() and self.cell_digests() <= {digest}:
                return  # this study's cells, study.json lost: rebuilt by the run
            if not self._holds_nothing():
                raise TorchinsError(f"{self.root}: not empty and holds no study (no study.json): expected a new or "
                                    "empty folder, or one written by a previous run of this study")
            return
        if old.get("digest") in earlier:
            raise TorchinsError(
                f"{self.root}: holds results of this study ({old.get('name')!r}) drawn by the random generator of an "
                "earlier torchins version: the random generator changed, not the configuration, so they cannot be "
                "resumed. Expected a new folder (--out DIR) or --overwrite to recompute them")
        if old.get("digest") != digest:
            raise TorchinsError(
                f"{self.root}: holds the results of another study ({old.get('name')!r}, digest {old.get('digest')}, "
                f"from {old.get('source')}); this one ({name!r}) has digest {digest}: its configuration, data files "
                "or sizes differ. Expected a new folder (--out DIR) or --overwrite to discard the old results")

    def _holds_nothing(self) -> bool:
        """Whether the folder is empty but for what a run killed before its study.json leaves (an empty cells/,
        temporaries)."""
        tmp = set(self.temporaries())
        for p in self.root.iterdir():
            if p in tmp or (p == self.cells_dir and p.is_dir() and all(q in tmp for q in p.iterdir())):
                continue
            return False
        return True

    @staticmethod
    def _files() -> tuple:
        """Names of the files a study and its report write in the folder itself (beside cells/)."""
        from .report import FIGURES

        return ("study.json", "cells.csv", "report.md", "report.html") + FIGURES

    def holds_study(self) -> bool:
        """Whether the folder holds a study: a study.json of this format, or cell metadata."""
        return self.read_study()[0] is not None or bool(self.cells())

    def manifest(self) -> list[pathlib.Path]:
        """Every file of the folder the study wrote: the names its study.json lists (or, where it is lost or
        damaged, the names a study writes) and, per cell, its metadata and the files the metadata lists."""
        old = self.read_study()[0]
        names = old.get("files") if old is not None and isinstance(old.get("files"), list) else self._files()
        out = [self.root / n for n in names if isinstance(n, str) and pathlib.Path(n).name == n]
        for m in self.cells():
            cell = m["cell"]
            files = m.get("files")
            files = files if isinstance(files, dict) else {f"{cell}.npz": {}, f"{cell}.result.npz": {}}
            out += [self.cells_dir / n for n in files if isinstance(n, str) and pathlib.Path(n).name == n]
            out.append(self.meta_path(cell))
        return out

    def clear(self) -> None:
        """Remove what the study wrote here (`manifest`), and nothing else: a folder that holds no study is an
        error; cells/ goes only once empty."""
        if not self.root.is_dir():
            return
        if not self.holds_study():
            if self._holds_nothing():
                return
            raise TorchinsError(f"{self.root}: holds no study (no study.json, no cells): expected a study folder "
                                "for --overwrite, which only removes what a study wrote; use a new or empty folder")
        for p in self.manifest():
            if p.is_file() or p.is_symlink():
                with contextlib.suppress(FileNotFoundError):
                    p.unlink()
        self.remove_temporaries(report_age_s=0.0)
        with contextlib.suppress(OSError):
            self.cells_dir.rmdir()  # only when empty

    def temporaries(self) -> list[pathlib.Path]:
        """Temporary files and folders of unfinished writes (`torchins.files`, `write_cell`) in the folder: in
        the folder itself those of its own files only, in cells/ all."""
        own = tuple(temporary_prefix(n) for n in self._files())
        found = sorted(p for p in self.root.glob(f".*{SUFFIX}") if p.name.startswith(own)) if self.root.is_dir() \
            else []
        return found + (sorted(self.cells_dir.glob(f".*{SUFFIX}")) if self.cells_dir.is_dir() else [])

    def remove_temporaries(self, report_age_s: float = REPORT_TEMPORARY_AGE_S) -> None:
        """Remove what a killed run was writing (it cannot have cleaned up); only under the folder's lock. The
        temporaries of a report's files go once older than `report_age_s` (a report may be writing them)."""
        from .report import FIGURES

        report_own = tuple(temporary_prefix(n) for n in ("report.md", "report.html") + FIGURES)
        now = time.time()
        for p in self.temporaries():
            if p.parent == self.root and p.name.startswith(report_own):
                with contextlib.suppress(OSError):
                    if now - p.lstat().st_mtime < report_age_s:
                        continue
            if p.is_dir() and not p.is_symlink():
                _remove_tree(p)
            else:
                with contextlib.suppress(FileNotFoundError):
                    p.unlink()

    def init(self, study: dict) -> None:
        self.cells_dir.mkdir(parents=True, exist_ok=True)
        write_json(self.study_file, dict(study, format=STUDY_FORMAT, files=list(self._files())))

    # -------------------------------------------------------------------------------------- cells
    def meta_path(self, cell: str) -> pathlib.Path:
        return self.cells_dir / f"{cell}.json"

    def arrays_path(self, cell: str) -> pathlib.Path:
        return self.cells_dir / f"{cell}.npz"

    def finished(self, cell: str, digest: str) -> bool:
        meta = self.meta(cell)
        return (meta is not None and meta.get("status") == "ok" and meta.get("digest") == digest
                and files_problem(self.cells_dir, meta, self.checked) is None)

    def damage(self, cell: str, digest: str) -> str | None:
        """What is wrong with the files of a cell whose metadata says it finished ("ok", `digest`), or None
        (also for a cell not finished)."""
        meta = self.meta(cell)
        if meta is None or meta.get("status") != "ok" or meta.get("digest") != digest:
            return None
        return files_problem(self.cells_dir, meta, self.checked)

    def meta(self, cell: str) -> dict | None:
        p = self.meta_path(cell)
        if not p.is_file():
            return None
        try:
            m = json.loads(p.read_bytes())
        except (OSError, ValueError):
            return None  # a foreign or damaged file: the cell counts as not done and is rewritten
        # metadata naming another cell (a file copied or renamed) is not this cell's
        return m if isinstance(m, dict) and m.get("cell", cell) == cell else None

    def write_cell(self, cell: str, arrays: dict | None, meta: dict, result=None) -> None:
        """Write a cell: its full result (optional) and arrays first, its metadata (the completion mark) last."""
        self.cells_dir.mkdir(parents=True, exist_ok=True)
        files = {}
        if result is not None:
            # saved in a private folder, then moved into place: a kill leaves at most that folder behind
            with tempfile.TemporaryDirectory(prefix=temporary_prefix(f"{cell}.result"), suffix=SUFFIX,
                                             dir=self.cells_dir) as tmp:
                saved = result.save(pathlib.Path(tmp) / "result.npz")
                files[f"{cell}.result.npz"] = file_record(saved)
                os.replace(saved, self.cells_dir / f"{cell}.result.npz")
        if arrays is not None:
            files[self.arrays_path(cell).name] = file_record(write_npz(self.arrays_path(cell), arrays))
        write_json(self.meta_path(cell), dict(meta, format=CELL_FORMAT, cell=cell, files=files))

    def cells(self) -> list[dict]:
        """Metadata of every cell present (sorted by name)."""
        if not self.cells_dir.is_dir():
            return []
        out = []
        for p in sorted(self.cells_dir.glob("*.json")):
            m = self.meta(p.stem)
            if m is not None and m.get("format") == CELL_FORMAT and m.get("cell") == p.stem:
                out.append(m)
        return out

    def arrays(self, cell: str) -> dict:
        return read_npz(self.arrays_path(cell), "study")

    def write_index(self) -> pathlib.Path:
        """Rebuild cells.csv from the cells' metadata."""
        cells = self.cells()
        params = []
        for m in cells:
            for k in m.get("parameters", {}):
                if k not in params:
                    params.append(k)
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(list(INDEX_COLUMNS) + params)
        for m in cells:
            w.writerow([m.get("cell"), m.get("instance"), m.get("filter"), m.get("draw"), m.get("kind"),
                        m.get("status"), f"{m.get('wall_s', {}).get('total', float('nan')):.3f}"]
                       + [repr(m.get("parameters", {}).get(k, "")) if k in m.get("parameters", {}) else ""
                          for k in params])
        return write_text(self.root / "cells.csv", buf.getvalue())


def _remove_tree(path: pathlib.Path) -> None:
    """Remove a temporary folder of `write_cell` and what it holds (files only: it never holds folders)."""
    for q in path.iterdir():
        with contextlib.suppress(OSError):
            q.unlink()
    with contextlib.suppress(OSError):
        path.rmdir()
