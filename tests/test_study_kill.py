"""A study killed with SIGKILL and run again: the rerun completes, recomputes no finished cell, and gives the
results of an uninterrupted run; after the kill the folder reads cleanly with json and numpy alone (a cell is
whole or ignored, temporaries are hidden `.tmp` names), and the rerun removes the temporaries.

Two kinds of kill: a real `torchins run` killed from outside once the store on disk shows some cells finished
(wherever it happens to be), and kills at chosen points inside the writes of a cell (the process kills itself
as it is about to rename a half-written temporary into place)."""
import csv
import hashlib
import json
import os
import pathlib
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from torchins.scenario import load_scenario
from torchins.study import Store, pipeline, run_study

REPO = pathlib.Path(__file__).resolve().parents[1]

# 2 instances x 5 filters; a cell is ~0.4 s here (60 s at 100 Hz, 128 runs, its full result kept: ~3 MB)
SWEEP = {
    "name": "killed",
    "trajectory": {"generator": "figure_eight", "duration": 60, "freq": 100},
    "gnss": {"rate": 1, "outages": [[20, 35]]},
    "instances": {"parameters": {"sigma2": [1e-6, 4e-6]}},
    "truth": {"gyro": "WN(sigma2={sigma2}) + RW(gamma2=1e-10)", "accel": "WN(sigma2=1e-4)"},
    "filters": {"true": "truth", **{f"wn{k}": {"gyro": f"WN(sigma2={k}e-6)", "accel": "WN(sigma2=1e-4)"}
                                    for k in (1, 2, 4, 8)}},
    "outputs": {"runs": True},
    "n_runs": 128,
    "seed": 11,
}
TIMING_KEYS = ("wall_s", "replicate_steps_per_s", "finished")  # the only cell metadata that varies between runs
KILL_TIMEOUT_S = 90  # generous: the run needs ~5 s on an idle 2-core machine


@pytest.fixture(scope="module")
def reference(config, tmp_path_factory):
    """An uninterrupted run of the whole sweep -> (folder, planned cell names)."""
    out = tmp_path_factory.mktemp("reference") / "out"
    sc = load_scenario(config)
    summary = run_study(sc, out, progress=False)
    assert (summary.ran, summary.failed) == (len(sc.cells()), {})
    return out, sorted(sc.cell_id(i, f, d) for i, f, d in sc.cells())


@pytest.fixture(scope="module")
def small_reference(config, tmp_path_factory):
    """An uninterrupted run of `SMALL` (below) -> (folder, planned cell names)."""
    out = tmp_path_factory.mktemp("small") / "out"
    summary = run_study(load_scenario(config, **SMALL), out, progress=False)
    assert (summary.ran, summary.failed) == (2, {})
    return out, sorted(json.loads((out / "study.json").read_text())["cells"])


def _env() -> dict:
    return dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO)] + ([os.environ["PYTHONPATH"]]
                                                                          if os.environ.get("PYTHONPATH") else [])))


def _ok_cells(out: pathlib.Path) -> set:
    """Cells a user sees finished: an "ok" `.json` beside its `.npz` (json and the file system only)."""
    cells = out / "cells"
    names = os.listdir(cells) if cells.is_dir() else []
    done = set()
    for name in names:
        if name.endswith(".json") and not name.startswith("."):
            try:
                meta = json.loads((cells / name).read_text())
            except ValueError:
                continue  # cannot happen with atomic writes; _read_cleanly asserts it
            if meta.get("status") == "ok" and f"{name[:-5]}.npz" in names:
                done.add(name[:-5])
    return done


def _read_cleanly(out: pathlib.Path, planned: list) -> set:
    """Read the folder as a user would with json, csv and numpy; assert nothing in it is a partial result;
    return the finished cells."""
    study = json.loads((out / "study.json").read_text())
    assert sorted(study["cells"]) == planned
    cells = out / "cells"
    for p in cells.iterdir():
        if p.name.startswith("."):
            assert p.name.endswith(".tmp"), f"{p.name}: a hidden file that is not a temporary"
            continue
        cell, _, ext = p.name.partition(".")
        assert cell in planned and ext in ("json", "npz", "result.npz") and p.is_file(), p.name
        if ext == "json":
            assert json.loads(p.read_text())["status"] == "ok", p.name
        else:
            with np.load(p, allow_pickle=False) as z:  # a truncated file fails here, or on reading an array
                assert z.files and all(z[k].dtype != object for k in z.files), p.name
    done = _ok_cells(out)
    if (out / "cells.csv").is_file():  # rebuilt after each cell: it may lag, never lead
        with open(out / "cells.csv") as f:
            assert {r["cell"] for r in csv.DictReader(f)} <= done
    digest = study["digest"]
    assert done == {c for c in planned if Store(out).finished(c, digest)}  # torchins agrees with the reader
    return done


def _stamp(out: pathlib.Path, cells) -> dict:
    """file name -> (sha256, mtime_ns, inode) of every file of `cells`."""
    out_cells = out / "cells"
    stamp = {}
    for c in cells:
        for ext in (".json", ".npz", ".result.npz"):
            p = out_cells / f"{c}{ext}"
            st = p.stat()
            stamp[p.name] = (hashlib.sha256(p.read_bytes()).hexdigest(), st.st_mtime_ns, st.st_ino)
    return stamp


def _rerun(config, out, monkeypatch, **kw):
    """Run the study again in this process -> (RunSummary, names of the cells it computed)."""
    real, computed = pipeline.run_cell, []

    def spy(sc, instance, name, progress=None, draw=None, **kw):
        computed.append(sc.cell_id(instance, name, draw))
        return real(sc, instance, name, progress, draw, **kw)

    monkeypatch.setattr(pipeline, "run_cell", spy)
    summary = run_study(load_scenario(config, **kw), out, progress=False)
    monkeypatch.setattr(pipeline, "run_cell", real)
    return summary, computed


def _assert_same_results(a: pathlib.Path, b: pathlib.Path, cells) -> None:
    """Every array of every cell equal, and the metadata equal but for timings.

    The seed fixes every draw, so a cell recomputed in another process repeats the same operations; yet the
    CPU engine was seen to differ between processes by rounding (4e-11 relative in the mean position error,
    amplified by the GNSS outage: the numerical libraries may vary with memory alignment and thread counts),
    hence floats agree to 1e-7 of each array's largest magnitude. Any resume error (a wrong instance, filter,
    seed or run count, another noise generator) changes the arrays at order 1."""
    for c in cells:
        for ext in (".npz", ".result.npz"):
            with np.load(a / "cells" / f"{c}{ext}") as za, np.load(b / "cells" / f"{c}{ext}") as zb:
                assert za.files == zb.files
                for k in za.files:
                    x, y = za[k], zb[k]
                    if x.dtype.kind == "f" and x.size:
                        tol = 1e-7 * float(np.nanmax(np.abs(x), initial=0.0))
                        np.testing.assert_allclose(y, x, rtol=0, atol=tol, err_msg=f"{c}{ext}: {k}")
                    else:
                        np.testing.assert_array_equal(y, x, err_msg=f"{c}{ext}: {k}")
        ma, mb = (json.loads((d / "cells" / f"{c}.json").read_text()) for d in (a, b))
        assert {k: v for k, v in ma.items() if k not in TIMING_KEYS} == \
            {k: v for k, v in mb.items() if k not in TIMING_KEYS}, c


def test_sweep_killed_mid_way_resumes_without_recomputing(config, reference, tmp_path, monkeypatch):
    ref, planned = reference
    out = tmp_path / "out"
    log = tmp_path / "stderr.txt"
    with open(log, "w") as err:
        proc = subprocess.Popen([sys.executable, "-m", "torchins", "run", str(config), "--out", str(out), "--quiet"],
                                env=_env(), cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=err)
    try:
        deadline = time.monotonic() + KILL_TIMEOUT_S
        while not _ok_cells(out):
            assert proc.poll() is None, f"the run ended (status {proc.returncode}) before any cell was seen " \
                                        f"finished: {log.read_text()[-2000:]}"
            assert time.monotonic() < deadline, f"no cell finished within {KILL_TIMEOUT_S} s"
            time.sleep(0.01)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    done = _read_cleanly(out, planned)
    # a kill after the last cell would prove nothing: the cells are slow enough that it lands mid-way
    assert 0 < len(done) < len(planned), f"{len(done)} of {len(planned)} cells finished at the kill"
    before = _stamp(out, done)

    summary, computed = _rerun(config, out, monkeypatch)
    others = sorted(set(planned) - done)
    assert (summary.planned, summary.skipped, summary.ran, summary.failed) == \
        (len(planned), len(done), len(others), {})
    assert sorted(computed) == others  # each unfinished cell once, no finished one
    assert _stamp(out, done) == before  # same bytes, same file (inode), untouched (mtime)
    assert _read_cleanly(out, planned) == set(planned)
    assert Store(out).temporaries() == [] and not [p for p in out.rglob(".*")]
    _assert_same_results(ref, out, planned)


# The process kills itself as it is about to rename the `nth` temporary whose target is named `target` into
# place, after cutting that temporary to half its bytes (a kill in the middle of writing it). The study is a
# small part of the sweep: cells i000-true then i000-wn1 (the second cell is the one interrupted).
SMALL = dict(instances=[0], n_runs=8, overrides=["filters={'true': truth, wn1: {gyro: 'WN(sigma2=1e-6)', accel: "
                                                 "'WN(sigma2=1e-4)'}}"])
CHILD = """
import json, os, signal, sys
from torchins.scenario import load_scenario
from torchins.study import run_study

target, nth, config, out, kw = sys.argv[1], int(sys.argv[2]), sys.argv[3], sys.argv[4], json.loads(sys.argv[5])
real, seen = os.replace, [0]

def replace(src, dst):
    if os.path.basename(dst) == target:
        seen[0] += 1
        if seen[0] == nth:
            os.truncate(src, os.path.getsize(src) // 2)
            os.kill(os.getpid(), signal.SIGKILL)
    real(src, dst)

os.replace = replace
run_study(load_scenario(config, **kw), out, progress=False)
sys.exit("not killed: no write to " + target)
"""
KILL_POINTS = {  # (target, nth) -> cells finished at the kill
    ("study.json", 1): 0,  # before any cell: the folder holds only cells/ and a temporary
    ("cells.csv", 1): 1,  # the index after the first cell
    ("result.npz", 2): 1,  # the second cell's full result, inside its private temporary folder
    ("i000-wn1.result.npz", 1): 1,  # ... complete, not yet moved into place
    ("i000-wn1.npz", 1): 1,  # its summary arrays (its full result is in place)
    ("i000-wn1.json", 1): 1,  # its metadata, the completion mark (its arrays are in place)
}


@pytest.mark.parametrize("target,nth", list(KILL_POINTS), ids=[f"{t}#{n}" for t, n in KILL_POINTS])
def test_kill_inside_a_write_leaves_whole_cells_only(config, small_reference, tmp_path, monkeypatch, target, nth):
    ref, cells = small_reference
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-c", CHILD, target, str(nth), str(config), str(out), json.dumps(SMALL)],
                       env=_env(), capture_output=True, text=True, timeout=120)
    assert r.returncode == -signal.SIGKILL, r.stderr[-2000:]
    if not (out / "study.json").is_file():  # killed writing it: nothing but its temporary and an empty cells/
        assert [p.name.startswith(".study.json.") for p in out.iterdir() if p.name != "cells"] == [True]
        assert [p.name for p in (out / "cells").iterdir()] == []
    else:
        assert len(_read_cleanly(out, cells)) == KILL_POINTS[target, nth]
    assert Store(out).temporaries(), "a kill mid-write leaves its (hidden) temporary"
    done = _ok_cells(out)
    before = _stamp(out, done)

    summary, computed = _rerun(config, out, monkeypatch, **SMALL)
    assert (summary.skipped, summary.failed) == (len(done), {})
    assert sorted(computed) == sorted(set(cells) - done)
    assert _stamp(out, done) == before
    assert _read_cleanly(out, cells) == set(cells)
    assert Store(out).temporaries() == [] and not [p for p in out.rglob(".*")]
    _assert_same_results(ref, out, cells)
