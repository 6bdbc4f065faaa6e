"""Integrity of a study folder: what each file must hold before the runner or the report trusts it.

- A cell's metadata lists the size and SHA-256 of each file it wrote (`files`); a cell whose files differ
  (truncated, emptied, bit-flipped, replaced by another cell's) is damaged: the runner says so once and
  recomputes it, the report lists it as damaged and leaves it out.
- `study.json` must hold the keys (and types) the report reads; a damaged one is rebuilt by the next run from
  the configuration when the cells present carry that configuration's digest.
- Metadata naming another cell than its file, or parts that do not exist, is damage too, never a traceback.
"""
from __future__ import annotations

__all__ = ["ARRAY_KEYS", "STUDY_KEYS", "TRAJECTORY_KEYS", "arrays_problem", "checked_record", "damaged_study_error",
           "file_record", "files_problem", "meta_problem", "study_problem", "usable_cell"]

import hashlib
import numbers
import pathlib

from ..errors import TorchinsError, describe

# keys of study.json the report reads, with the type each must have
STUDY_KEYS = {"name": str, "digest": str, "source": str, "filters": dict, "cells": dict, "instances": list,
              "outages": list, "n_runs": int, "seed": int, "level": numbers.Real, "alpha": numbers.Real,
              "trajectory": dict}
TRAJECTORY_KEYS = ("name", "t0", "t1", "freq")
# arrays of a cell's summary file the report reads
ARRAY_KEYS = ("times", "t_rel", "position_mean", "orientation_mean", "orientation_axis", "nees_mean",
              "nees_bounds", "coverage", "coverage_band", "level", "n_runs")


def checked_record(path: pathlib.Path, seen: dict | None = None) -> dict:
    """`file_record(path)`; `seen`: records by (path, inode, size, modification time) of files checked before
    (e.g. a `Store`'s), so that a file is hashed again only when one of those changed."""
    if seen is None:
        return file_record(path)
    st = path.stat()
    key = (str(path), st.st_ino, st.st_size, st.st_mtime_ns)
    if key not in seen:
        seen[key] = file_record(path)
    return seen[key]


def file_record(path: pathlib.Path) -> dict:
    """{"size": bytes, "sha256": hex digest} of the file `path`."""
    h = hashlib.sha256()
    size = 0
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
            size += len(block)
    return {"size": size, "sha256": h.hexdigest()}


def study_problem(d) -> str | None:
    """What makes the parsed study.json `d` unusable ("missing key 'filters'", ...), or None."""
    if not isinstance(d, dict):
        return f"holds {type(d).__name__}, not a mapping"
    for k, t in STUDY_KEYS.items():
        if k not in d:
            return f"missing key {k!r}"
        v = d[k]
        if isinstance(v, bool) or not isinstance(v, t):
            return f"{k} = {describe(v)} is not a {t.__name__}"
    missing = [k for k in TRAJECTORY_KEYS if k not in d["trajectory"]]
    if missing:
        return f"trajectory misses {', '.join(missing)}"
    if any(not (isinstance(o, list) and len(o) == 2 and all(isinstance(x, numbers.Real) for x in o))
           for o in d["outages"]):
        return f"outages = {describe(d['outages'])} are not [start, end] pairs"
    return None


def meta_problem(meta: dict, cell: str, study: dict | None = None) -> str | None:
    """What makes the metadata of a finished ("ok") cell unusable, or None; `study`: the study it belongs to."""
    if meta.get("cell") != cell:
        return f"its metadata names cell {meta.get('cell')!r}"
    inst, filt = meta.get("instance"), meta.get("filter")
    if isinstance(inst, bool) or not isinstance(inst, int) or inst < 0:
        return f"instance = {describe(inst)}"
    if not isinstance(filt, str) or (study is not None and filt not in study.get("filters", {})):
        return f"filter = {describe(filt)} is not a filter of the study"
    if study is not None and study.get("axis") is not None and inst >= len(study.get("instances", [])):
        return f"instance {inst} is not an instance of the study"
    fm = meta.get("filter_model")
    if not (isinstance(fm, dict) and all(isinstance(fm.get(s), str) for s in ("gyro", "accel"))):
        return "no filter_model"
    if not (isinstance(meta.get("wall_s"), dict) and isinstance(meta["wall_s"].get("total"), numbers.Real)):
        return "no wall_s.total"
    return None


def files_problem(cells_dir: pathlib.Path, meta: dict, seen: dict | None = None) -> str | None:
    """Whether the files a cell's metadata lists are there as written (sizes, checksums), or what differs;
    `seen`: see `checked_record`."""
    files = meta.get("files")
    if not isinstance(files, dict) or not files:
        return None if (cells_dir / f"{meta.get('cell')}.npz").is_file() else "its .npz is missing"
    for name, rec in files.items():
        p = cells_dir / name
        if not isinstance(name, str) or pathlib.Path(name).name != name or not isinstance(rec, dict):
            return f"its file list names {describe(name)}"
        if not p.is_file():
            return f"{name} is missing"
        size = p.stat().st_size
        if size != rec.get("size"):
            return f"{name} holds {size} bytes, {rec.get('size')} were written"
        if checked_record(p, seen)["sha256"] != rec.get("sha256"):
            return f"{name} differs from what was written (checksum)"
    return None


def arrays_problem(arrays: dict) -> str | None:
    """Whether a cell's summary arrays hold what the report reads (keys, one epoch axis), or what is wrong."""
    missing = [k for k in ARRAY_KEYS if k not in arrays]
    if missing:
        return f"its arrays miss {', '.join(missing)}"
    E = arrays["times"].shape[:1]
    for k in ("t_rel", "position_mean", "orientation_mean", "nees_mean", "coverage"):
        if arrays[k].shape != E:
            return f"{k} has shape {arrays[k].shape}, times {arrays['times'].shape}"
    if arrays["nees_bounds"].shape != (2,) or arrays["coverage_band"].shape != (2,):
        return "its bounds are not pairs"
    return None


def damaged_study_error(path: pathlib.Path, problem: str) -> TorchinsError:
    return TorchinsError(f"{path}: damaged study description ({problem}): expected a study.json written by "
                         "torchins run (rerunning the study's configuration into this folder rebuilds it)")


def usable_cell(store, meta: dict, study: dict) -> str | None:
    """None when the report can use the finished cell `meta` of `study` in `store`; else why not ("damaged:
    ...", or every replicate diverged)."""
    from ..files import read_npz

    cell = meta["cell"]
    problem = meta_problem(meta, cell, study) or files_problem(store.cells_dir, meta, store.checked)
    if problem is None:
        try:
            problem = arrays_problem(read_npz(store.arrays_path(cell), "study"))
        except TorchinsError as e:
            problem = str(e)
    if problem is not None:
        return f"damaged: {problem} (a rerun of the study recomputes it)"
    div = meta.get("divergence")
    if isinstance(div, dict) and div.get("count") and div.get("count") == div.get("of"):
        return f"all {div['count']} replicates diverged (first at t = {div.get('first_time')} s)"
    return None
