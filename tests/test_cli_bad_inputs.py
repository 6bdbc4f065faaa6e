"""Every subcommand over a table of bad inputs: exit status 2, exactly one line on stderr, no traceback.

Each row builds its input in a fresh folder and names a fragment the message must contain (the file, key or
value at fault). The rows run in-process through `torchins.cli.main`, as the console script does.
"""
from __future__ import annotations

import copy
import json
import pathlib

import numpy as np
import pytest
import yaml

from torchins.cli import main

TINY = {"name": "tiny", "trajectory": {"generator": "figure_eight", "duration": 12, "freq": 20},
        "gnss": {"rate": 1, "outages": [[4, 7]]},
        "truth": {"gyro": "WN(sigma2=1e-6)", "accel": "WN(sigma2=1e-4)"},
        "filters": {"true": "truth"}, "n_runs": 2}
TUNE = dict(TINY, trajectory={"generator": "figure_eight", "duration": 4, "freq": 20}, gnss={"rate": 1},
            tuning={"init": "truth", "iterations": 1, "train": {"runs": 2}, "validation": {"runs": 2}})


def config(t: pathlib.Path, base=TINY, text: str | None = None, drop=(), **changes) -> str:
    d = copy.deepcopy(base)
    d.update(changes)
    for k in drop:
        d.pop(k)
    p = t / "c.yaml"
    p.write_text(yaml.safe_dump(d) if text is None else text)
    return str(p)


def recording(t: pathlib.Path, **arrays) -> str:
    p = t / "rec.npz"
    np.savez(p, **arrays)
    return str(p)


def folder_with(t: pathlib.Path, **files) -> str:
    out = t / "out"
    out.mkdir()
    for name, text in files.items():
        (out / name).write_text(text)
    return str(out)


def study_folder(t: pathlib.Path, study) -> str:
    """A folder whose study.json holds `study` (a dict made from a real one, or any JSON value)."""
    out = t / "study"
    (out / "cells").mkdir(parents=True)
    (out / "study.json").write_text(json.dumps(study))
    return str(out)


def real_study(t: pathlib.Path, **changes) -> dict:
    return dict({"format": "torchins.study/1", "digest": "0123456789abcdef", "name": "x", "source": "x.yaml",
                 "filters": {"true": "truth"}, "cells": {"true": [0, "true"]}, "instances": [{}], "outages": [],
                 "n_runs": 2, "seed": 0, "level": 0.7, "alpha": 0.05,
                 "trajectory": {"name": "f", "t0": 0.0, "t1": 1.0, "freq": 20.0, "n_samples": 21}}, **changes)


def locked_study(t: pathlib.Path):
    """A folder another run is writing (its lock held by this process until the test ends)."""
    from torchins.study.lock import study_lock

    out = t / "busy"
    lock = study_lock(out)
    lock.__enter__()
    locked_study.held.append(lock)
    return str(out)


locked_study.held = []

NOISE = np.random.default_rng(0).normal(size=(4096, 3))
PHI = "WN(sigma2=1e-6) + AR1(phi=0.9999999999999999, sigma2=1e-10)"
A_RESULT = {"a": "truth", "a.result": "truth"}

# (id, argv builder of a fresh folder t, fragment of the message)
TABLE = [
    ("no command", lambda t: [], "the following arguments are required: command"),
    ("unknown command", lambda t: ["fly"], "invalid choice: 'fly'"),
    # ---- run
    ("run: missing file", lambda t: ["run", str(t / "none.yaml")], "none.yaml: no such config file"),
    ("run: folder as config", lambda t: ["run", str(t)], "is a folder: expected a YAML config file"),
    ("run: empty file", lambda t: ["run", config(t, text="")], "the file holds nothing"),
    ("run: invalid YAML", lambda t: ["run", config(t, text="a: [1, 2")], "invalid YAML"),
    ("run: key twice", lambda t: ["run", config(t, text="n_runs: 2\nn_runs: 3\n")], "key 'n_runs' given twice"),
    ("run: unknown key", lambda t: ["run", config(t, n_run=3)], "n_run: unknown key; did you mean 'n_runs'?"),
    ("run: no truth", lambda t: ["run", config(t, drop=["truth"])], "truth: missing required key"),
    ("run: seed 2**64", lambda t: ["run", config(t, seed=2**64)], "seed = 18446744073709551616: expected an integer"),
    ("run: seed 1e30", lambda t: ["run", config(t, seed=1e30)], "seed = 1000000000000000019884624838656"),
    ("run: --seed -1", lambda t: ["run", config(t), "--seed", "-1"], "seed: got -1"),
    ("run: seed text", lambda t: ["run", config(t, seed="zero")], "seed: got 'zero': expected an integer"),
    ("run: --runs 0", lambda t: ["run", config(t), "--runs", "0"], "argument --runs: 0 is not >= 1"),
    ("run: n_runs 1e9", lambda t: ["run", config(t, n_runs=10**9), "--out", str(t / "o")],
     "one cell of 1000000000 runs x 241 samples needs about"),
    ("run: duration 1e10 s", lambda t: ["run", config(t, trajectory={"duration": 1e10, "freq": 100})],
     "a trajectory of 1e+12 IMU samples needs about"),
    ("run: negative duration", lambda t: ["run", config(t, trajectory={"duration": -5})], "trajectory.duration: got -5"),
    ("run: overlapping outages", lambda t: ["run", config(t, gnss={"outages": [[2, 6], [5, 8]]})],
     "expected disjoint windows"),
    ("run: outage outside", lambda t: ["run", config(t, gnss={"outages": [[5, 50]]})],
     "expected a window inside the trajectory's"),
    ("run: empty outage", lambda t: ["run", config(t, gnss={"outages": [[6, 5]]})],
     "gnss: Outage: end = 5.0: expected a time after start = 6 s"),
    ("run: GNSS rate above IMU", lambda t: ["run", config(t, gnss={"rate": 40})], "gnss: rate = 40: expected at most"),
    ("run: sigma_h -1", lambda t: ["run", config(t, gnss={"sigma_h": -1})], "gnss: sigma_h = -1: expected"),
    ("run: output_rate not dividing", lambda t: ["run", config(t, output_rate=3)], "output_rate: got 3"),
    ("run: name ..", lambda t: ["run", config(t, name="..")], "name: got '..': expected a name that is not only"),
    ("run: filter named .", lambda t: ["run", config(t, filters={".": "truth"})], "filters..: its results file name"),
    ("run: filters a, a.result", lambda t: ["run", config(t, filters=A_RESULT, outputs={"runs": True})],
     "is that of the full result of filter 'a'"),
    ("run: AR1 phi 1-1e-16", lambda t: ["run", config(t, truth={"gyro": PHI, "accel": "WN(sigma2=1e-4)"})],
     "is within 1e-12 of 1"),
    ("run: GM tau_c 1e30", lambda t: ["run", config(t, truth={"gyro": "GM(tau_c=1e30, variance=1)",
                                                              "accel": "WN(sigma2=1e-4)"})], "truth.gyro"),
    ("run: unset model parameter", lambda t: ["run", config(t, truth={"gyro": "WN", "accel": "WN(sigma2=1)"})],
     "has unset parameters"),
    ("run: --out a file", lambda t: ["run", config(t), "--out", config(t)], "expected an output folder, but it is a"),
    ("run: --out holds no study", lambda t: ["run", config(t), "--out", folder_with(t, **{"thesis.tex": "x"})],
     "not empty and holds no study"),
    ("run: --overwrite, no study", lambda t: ["run", config(t), "--overwrite", "--out",
                                              folder_with(t, **{"thesis.tex": "x"})], "holds no study (no study.json"),
    ("run: another study's folder", lambda t: ["run", config(t), "--out", study_folder(t, real_study(t))],
     "holds the results of another study"),
    ("run: folder being written", lambda t: ["run", config(t), "--out", locked_study(t)],
     "another torchins run is writing this study folder"),
    ("run: --device cuda:9", lambda t: ["run", config(t), "--device", "cuda:9"], "device (the --device option"),
    ("run: --set without =", lambda t: ["run", config(t), "--set", "n_runs"], "expected KEY.PATH=VALUE"),
    ("run: --set bad YAML", lambda t: ["run", config(t), "--set", "gnss.outages=[[1, 2]"], "is not valid YAML"),
    ("run: --instances, no sweep", lambda t: ["run", config(t), "--instances", "2"], "has no instances section"),
    # ---- report
    ("report: no folder", lambda t: ["report", str(t / "none")], "no such folder"),
    ("report: a file", lambda t: ["report", config(t)], "is a file: expected a study output folder"),
    ("report: no study.json", lambda t: ["report", folder_with(t, **{"notes.txt": "x"})], "holds no study.json"),
    ("report: study.json garbage", lambda t: ["report", folder_with(t, **{"study.json": "\x00{["})],
     "damaged study description (unreadable"),
    ("report: study.json a list", lambda t: ["report", study_folder(t, [1, 2])], "damaged study description (format"),
    ("report: no filters", lambda t: ["report", study_folder(t, {k: v for k, v in real_study(t).items()
                                                                 if k != "filters"})], "missing key 'filters'"),
    ("report: filters not a mapping", lambda t: ["report", study_folder(t, real_study(t, filters=5))],
     "filters = 5 is not a dict"),
    ("report: trajectory without t0", lambda t: ["report", study_folder(t, real_study(t, trajectory={"name": "f"}))],
     "trajectory misses t0"),
    ("report: outages not pairs", lambda t: ["report", study_folder(t, real_study(t, outages=[[1]]))],
     "are not [start, end] pairs"),
    # ---- calibrate
    ("calibrate: missing file", lambda t: ["calibrate", str(t / "r.npz")], "r.npz: does not exist"),
    ("calibrate: folder", lambda t: ["calibrate", str(t)], "is a folder"),
    ("calibrate: not an npz", lambda t: ["calibrate", _text_npz(t)],
     "cannot read as an .npz file"),
    ("calibrate: bad --model", lambda t: ["calibrate", recording(t, gyro=NOISE, freq=100.0), "--model", "WN + XX"],
     "--model: model string 'WN + XX'"),
    ("calibrate: bad --method", lambda t: ["calibrate", recording(t, gyro=NOISE), "--method", "best"],
     "argument --method: invalid choice: 'best'"),
    ("calibrate: --freq 0", lambda t: ["calibrate", recording(t, gyro=NOISE), "--freq", "0"], "argument --freq"),
    ("calibrate: --seed 2**64", lambda t: ["calibrate", recording(t, gyro=NOISE, freq=100.0), "--seed", str(2**64)],
     "--seed = 18446744073709551616: expected an integer in [0, 2**64)"),
    ("calibrate: member ../x", lambda t: ["calibrate", recording(t, **{"../x": NOISE, "freq": 100.0}),
                                          "--out", str(t / "o")], "array name = '../x'"),
    ("calibrate: member /abs/x", lambda t: ["calibrate", recording(t, **{"/abs/x": NOISE, "freq": 100.0}),
                                            "--out", str(t / "o")], "array name = '/abs/x'"),
    ("calibrate: member ..", lambda t: ["calibrate", recording(t, **{"..": NOISE, "freq": 100.0}),
                                        "--out", str(t / "o")], "array name = '..'"),
    ("calibrate: --out a file", lambda t: ["calibrate", recording(t, gyro=NOISE, freq=100.0), "--out", config(t)],
     "expected an output folder, but it is a file"),
    # ---- tune
    ("tune: missing file", lambda t: ["tune", str(t / "none.yaml")], "no such config file"),
    ("tune: no tuning section", lambda t: ["tune", config(t)], "tuning: missing required section"),
    ("tune: name ..", lambda t: ["tune", config(t, base=TUNE, name="..")], "name: got '..'"),
    ("tune: seed 2**64", lambda t: ["tune", config(t, base=TUNE, seed=2**64)], "seed = 18446744073709551616"),
    ("tune: unknown tuning key", lambda t: ["tune", config(t, base=TUNE, tuning=dict(TUNE["tuning"], lr0=1))],
     "tuning.lr0: unknown key"),
    ("tune: --iterations 0", lambda t: ["tune", config(t, base=TUNE), "--iterations", "0"],
     "argument --iterations: 0 is not >= 1"),
    ("tune: --out a file", lambda t: ["tune", config(t, base=TUNE), "--out", config(t, base=TUNE)],
     "expected an output folder, but it is a file"),
    # ---- bench
    ("bench: --device foo", lambda t: ["bench", "--device", "foo"], "--device (device in Python) = 'foo'"),
    ("bench: --device cuda:9", lambda t: ["bench", "--device", "cuda:9"], "--device (device in Python) = 'cuda:9'"),
    ("bench: --out a folder", lambda t: ["bench", "--out", str(t)], "--out = "),
    ("bench: unknown option", lambda t: ["bench", "--fast"], "unrecognized arguments: --fast"),
]


def _text_npz(t: pathlib.Path) -> str:
    p = t / "rec.npz"
    p.write_text("gyro_x,gyro_y\n1,2\n")
    return str(p)


@pytest.fixture(autouse=True)
def _release_locks():
    yield
    while locked_study.held:
        locked_study.held.pop().__exit__(None, None, None)


@pytest.mark.parametrize("name, argv, fragment", TABLE, ids=[row[0] for row in TABLE])
def test_a_bad_input_is_one_line_and_exit_status_2(name, argv, fragment, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)  # default output folders land here, never in the checkout
    args = argv(tmp_path)
    capsys.readouterr()
    try:
        code = main(args)
    except SystemExit as e:  # argparse's usage errors
        code = e.code
    captured = capsys.readouterr()
    lines = captured.err.strip("\n").splitlines()
    assert code == 2, (code, captured.err)
    assert len(lines) == 1 and lines[0].startswith("torchins: error: "), lines
    assert "Traceback" not in captured.err and fragment in lines[0], lines[0]
    assert captured.out == ""
