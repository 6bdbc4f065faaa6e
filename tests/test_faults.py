"""Faults, hostile files and meaningless inputs: what each one does to a run, the store and the kernel cache.

Every test here reproduces one way a run could lose data, accept a meaningless input silently, run foreign
code or end in a traceback, and checks that it no longer does.
"""
from __future__ import annotations

import copy
import json
import os
import pathlib
import shutil
import subprocess
import sys

import numpy as np
import pytest
import torch
import yaml

from torchins import TorchinsError, native
from torchins.aiding import GNSS
from torchins.cli import main
from torchins.results import MonteCarloResult
from torchins.scenario import load_scenario
from torchins.study import Store, report, run_study
from torchins.study.report import cell_stats, load_study

ROOT = pathlib.Path(__file__).resolve().parent.parent
TINY = {"name": "tiny", "trajectory": {"generator": "figure_eight", "duration": 12, "freq": 20},
        "gnss": {"rate": 1, "outages": [[4, 7]]},
        "truth": {"gyro": "WN(sigma2=1e-6)", "accel": "WN(sigma2=1e-4)"},
        "filters": {"true": "truth", "wn": {"gyro": "WN(sigma2=4e-6)", "accel": "WN(sigma2=1e-4)"}},
        "n_runs": 4, "seed": 3}


def write(tmp_path, data=None, file="tiny.yaml", **changes) -> pathlib.Path:
    d = copy.deepcopy(TINY if data is None else data)
    d.update(changes)
    p = tmp_path / file
    p.write_text(yaml.safe_dump(d))
    return p


def run(cfg, out, **kw):
    return run_study(load_scenario(cfg), out, progress=False, **kw)


def env() -> dict:
    return dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))


# ---------------------------------------------------------------------------------------- 1, 2: kernel cache
@pytest.fixture(scope="module")
def fake_cc(tmp_path_factory) -> pathlib.Path:
    """A "compiler" that writes a real build of the kernels (made once here) wherever -o says: builds and
    rebuilds then take no time."""
    if native.unavailable():
        pytest.skip(f"native kernels unavailable: {native.unavailable()}")
    tmp = tmp_path_factory.mktemp("cc")
    r = subprocess.run([sys.executable, "-c", "import torchins.native as n; assert n.library() is not None"], check=False,
                       env=dict(env(), TORCHINS_CACHE=str(tmp / "cache"), TORCHINS_NATIVE="build"), capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    shutil.copy(_built(tmp / "cache"), tmp / "kernels.so")
    script = tmp / "fakecc"
    script.write_text('#!/bin/sh\nif [ "$1" = --version ]; then echo fakecc 1; exit 0; fi\n'
                      'while [ $# -gt 0 ]; do if [ "$1" = -o ]; then out="$2"; fi; shift; done\n'
                      f'cp "{tmp / "kernels.so"}" "$out"\n')
    script.chmod(0o755)
    return script


@pytest.fixture
def fresh_kernels(monkeypatch, tmp_path, fake_cc):
    """`torchins.native` as on first use in a new process, its cache in `tmp_path/cache` (returned), built by
    `fake_cc` (also in child processes, through the environment)."""
    monkeypatch.setattr(native, "_state", {})
    cache = tmp_path / "cache"
    monkeypatch.setenv("TORCHINS_NATIVE", "build")  # the run-time build and its cache, not the install-time one
    monkeypatch.setenv("TORCHINS_CACHE", str(cache))
    monkeypatch.setenv("CC", str(fake_cc))
    return cache


def child(code: str) -> subprocess.CompletedProcess:
    """`code` run by a new Python process with this environment (the kernel cache and compiler included)."""
    return subprocess.run([sys.executable, "-c", code], env=env(), capture_output=True, text=True, timeout=300,
                          check=False)


def _built(cache: pathlib.Path) -> pathlib.Path:
    (lib,) = cache.glob("torchins-native-*.so")
    return lib


def test_a_cache_folder_others_can_write_is_refused_not_loaded(fresh_kernels):
    fresh_kernels.mkdir()
    fresh_kernels.chmod(0o777)
    with pytest.raises(TorchinsError, match=rf"{fresh_kernels}: the kernel cache folder is writable by others "
                                            r"\(mode 777\).*chmod go-w"):
        native.library()
    assert not list(fresh_kernels.iterdir())  # nothing built, nothing loaded


@pytest.mark.skipif(not hasattr(os, "getuid") or os.getuid() != 0, reason="changing a folder's owner needs root")
def test_a_cache_folder_of_another_user_is_refused(fresh_kernels):
    fresh_kernels.mkdir(mode=0o700)
    os.chown(fresh_kernels, 54321, -1)
    with pytest.raises(TorchinsError, match=rf"{fresh_kernels}: the kernel cache folder belongs to user id 54321.*"
                                            "TORCHINS_CACHE"):
        native.library()


def test_the_fallback_cache_folder_is_created_private(monkeypatch, tmp_path):
    from torchins.native import cache

    monkeypatch.delenv("TORCHINS_CACHE", raising=False)
    monkeypatch.setattr(pathlib.Path, "home", lambda: tmp_path / "file" / "home")  # a home under a file
    (tmp_path / "file").write_text("")
    monkeypatch.setattr("tempfile.gettempdir", lambda: str(tmp_path))
    root = cache.cache_dir()
    assert root.parent == tmp_path and root.stat().st_mode & 0o777 == 0o700


def test_a_planted_library_never_runs(fresh_kernels, tmp_path):
    assert native.library() is not None
    lib = _built(fresh_kernels)
    marker = tmp_path / "planted-code-ran"
    src = tmp_path / "evil.c"
    src.write_text('#include <stdio.h>\n__attribute__((constructor)) static void f(void) '
                   f'{{ FILE *g = fopen("{marker}", "w"); if (g) fclose(g); }}\n')
    subprocess.run([shutil.which("cc") or "cc", "-shared", "-fPIC", str(src), "-o", str(lib)], check=True)
    code = "import torchins.native as n; assert n.library() is not None and n.unavailable() is None"
    r = child(code)
    assert r.returncode == 0, r.stderr
    assert not marker.exists()  # its checksum differs from the build's: rebuilt, never loaded
    lib.chmod(0o666)  # a library others may write is refused, whatever it holds
    r = child(code)
    assert r.returncode != 0 and "the cached kernel library belongs to user id" in r.stderr
    assert not marker.exists()


@pytest.mark.parametrize("damage", ["truncated", "empty"])
def test_a_damaged_cached_library_is_rebuilt(fresh_kernels, damage):
    assert native.library() is not None
    lib = _built(fresh_kernels)
    size = lib.stat().st_size
    # the damaged file replaces the library (a new file, as a disk fault or a killed copy leaves it): this process
    # keeps the copy it has mapped, which an in-place truncation would turn into a bus error at its next page
    damaged = lib.with_name(lib.name + ".damaged")
    damaged.write_bytes(lib.read_bytes()[: size // 3 if damage == "truncated" else 0])
    os.replace(damaged, lib)
    # a process that loaded the truncated library would die of a bus error: run it in a child
    r = child("import torchins.native as n; print(n.library() is not None, n.unavailable())")
    assert r.returncode == 0 and r.stdout.split()[0] == "True", (r.returncode, r.stdout, r.stderr)
    assert lib.stat().st_size == size


def test_cc_with_arguments_builds_and_orphan_temporaries_are_cleaned(fresh_kernels, monkeypatch, fake_cc):
    fresh_kernels.mkdir(mode=0o700)
    orphan = fresh_kernels / ".torchins-native-0123456789abcdef0123.so.999999999.abcd1234.tmp"
    orphan.write_bytes(b"half a library")  # what a build killed midway leaves
    monkeypatch.setenv("CC", f"sh {fake_cc}")  # a command line, as `ccache gcc`
    assert native.library() is not None, native.unavailable()
    assert not orphan.exists()


def test_an_unwritable_cache_is_an_error_not_slower_other_numbers(fresh_kernels, monkeypatch, tmp_path):
    (tmp_path / "a-file").write_text("")  # (and TORCHINS_CACHE below it)
    monkeypatch.setenv("TORCHINS_CACHE", str(tmp_path / "a-file" / "cache"))
    with pytest.raises(TorchinsError, match="TORCHINS_CACHE = .*a-file/cache.*cannot create or write"):
        native.library()


# ---------------------------------------------------------------------------------------- 3: outages
def test_outages_in_any_order_give_the_same_window_statistics(tmp_path):
    gnss = {"rate": 1, "outages": [[8, 10], [2, 5]]}
    a = run(write(tmp_path, file="a.yaml", gnss=gnss), tmp_path / "a")
    b = run(write(tmp_path, file="b.yaml", gnss=dict(gnss, outages=[[2, 5], [8, 10]])), tmp_path / "b")
    assert a.failed == b.failed == {}
    sa, sb = load_study(tmp_path / "a"), load_study(tmp_path / "b")
    assert sa.study["outages"] == sb.study["outages"] == [[2.0, 5.0], [8.0, 10.0]]
    for cell in ("true", "wn"):
        x, y = cell_stats(sa, cell), cell_stats(sb, cell)
        assert x == pytest.approx(y, nan_ok=True) and np.isfinite(x["pos_outage"])
    assert GNSS(outages=[(8, 10), (2, 5)]).outages == GNSS(outages=[(2, 5), (8, 10)]).outages


def test_overlapping_outages_are_refused(tmp_path):
    with pytest.raises(TorchinsError, match=r"gnss: .*outages = \[\[2.0, 6.0\], \[5.0, 8.0\]\]: expected disjoint "
                                            r"windows.*\[2, 8\]"):
        load_scenario(write(tmp_path, gnss={"outages": [[5, 8], [2, 6]]}))


# ---------------------------------------------------------------------------------------- 4, 5: what is removed
def test_overwrite_never_removes_files_of_a_folder_that_holds_no_study(tmp_path, capsys):
    out = tmp_path / "mine"
    (out / "cells").mkdir(parents=True)
    (out / "cells" / "thesis.tex").write_text("years of work")
    (out / "report.md").write_text("my notes")
    assert main(["run", str(write(tmp_path)), "--out", str(out), "--overwrite", "--quiet"]) == 2
    assert "holds no study" in capsys.readouterr().err
    assert (out / "cells" / "thesis.tex").read_text() == "years of work" and (out / "report.md").is_file()


def test_overwrite_removes_only_what_the_study_wrote(tmp_path):
    out = tmp_path / "out"
    assert run(write(tmp_path), out).ran == 2
    (out / "notes.txt").write_text("mine")
    (out / "cells" / "mine.csv").write_text("mine")
    s = run(write(tmp_path, seed=4), out, overwrite=True)  # another study into the same folder
    assert s.ran == 2 and (out / "notes.txt").is_file() and (out / "cells" / "mine.csv").is_file()
    assert {m["digest"] for m in Store(out).cells()} == {load_scenario(write(tmp_path, seed=4)).digest}


def test_a_name_that_leaves_the_output_folder_is_refused(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "torchins-out").mkdir()
    for name in ("..", ".", "..."):
        with pytest.raises(TorchinsError, match=rf"name: got '{name}': expected a name that is not only dots"):
            load_scenario(write(tmp_path, name=name))
    assert main(["run", str(write(tmp_path, name="..")), "--quiet"]) == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["tiny.yaml", "torchins-out"]


@pytest.mark.parametrize("member", ["../../escaped", "/abs/escaped", ".."])
def test_recording_member_names_never_become_paths_outside_the_output_folder(tmp_path, member, capsys):
    rec = tmp_path / "rec.npz"
    x = np.random.default_rng(0).normal(size=(2000, 3))
    np.savez(rec, **{member: x, "freq": np.array(100.0)})
    out = tmp_path / "deep" / "er" / "out"
    assert main(["calibrate", str(rec), "--method", "avlr", "--out", str(out)]) == 2
    assert "array name" in capsys.readouterr().err
    assert not list(tmp_path.rglob("*_wv.png")) and not pathlib.Path("/abs").exists()


def test_tune_uses_a_safe_folder_name(tmp_path, monkeypatch):
    import torchins.tuning.command as tc

    monkeypatch.chdir(tmp_path)
    cfg = dict(TINY, name="../../../../escaped", tuning={"init": "truth", "iterations": 0, "train": {"runs": 2},
                                                     "validation": {"runs": 2}})
    cfg["trajectory"] = {"generator": "figure_eight", "duration": 4, "freq": 20}
    cfg["gnss"] = {"rate": 1}
    (tmp_path / "a" / "b").mkdir(parents=True)
    monkeypatch.chdir(tmp_path / "a" / "b")
    text = tc.tune_command(write(tmp_path, cfg), progress=False)
    assert "escaped" in text and not (tmp_path / "escaped").exists()
    assert [p.parent.name for p in (tmp_path / "a" / "b").rglob("tuned_model.yaml")] == [".._.._.._.._escaped"]


# ---------------------------------------------------------------------------------------- 6: damaged files
@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """A finished two-cell study with full results (config, folder, {cell: npz bytes})."""
    tmp = tmp_path_factory.mktemp("finished")
    cfg = write(tmp, outputs={"runs": True})
    out = tmp / "out"
    assert run(cfg, out).ran == 2
    return cfg, out


def _copy(finished, tmp_path):
    cfg, out = finished
    dst = tmp_path / "out"
    shutil.copytree(out, dst)
    return cfg, dst


def _flip(p: pathlib.Path, at: int):
    b = bytearray(p.read_bytes())
    b[at] ^= 0x10
    p.write_bytes(bytes(b))


@pytest.mark.parametrize("damage", ["truncate", "empty", "flip", "other cell", "truncate result", "flip result"])
def test_a_damaged_cell_is_reported_and_recomputed(finished, tmp_path, damage, capsys):
    cfg, out = _copy(finished, tmp_path)
    cells = out / "cells"
    good = dict(np.load(cells / "wn.npz"))
    p = cells / ("wn.result.npz" if "result" in damage else "wn.npz")
    if damage.startswith("truncate"):
        p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])
    elif damage == "empty":
        p.write_bytes(b"")
    elif damage.startswith("flip"):
        _flip(p, p.stat().st_size // 2)
    else:
        shutil.copy(cells / "true.npz", p)
    capsys.readouterr()
    s = run(cfg, out)
    assert (s.ran, s.skipped, s.failed) == (1, 1, {})
    assert f"cell wn is damaged ({p.name}" in capsys.readouterr().err
    again = np.load(cells / "wn.npz")
    for k, v in good.items():  # the same numbers again
        np.testing.assert_array_equal(again[k], v)
    assert run(cfg, out).ran == 0


def test_the_report_leaves_out_a_damaged_cell_and_says_so(finished, tmp_path):
    _, out = _copy(finished, tmp_path)
    shutil.copy(out / "cells" / "true.npz", out / "cells" / "wn.npz")
    data = load_study(out)
    assert list(data.cells) == ["true"] and data.failed["wn"].startswith("damaged: wn.npz differs")


@pytest.mark.parametrize("damage", ["garbage", "truncated", "missing filters", "wrong type", "deleted"])
def test_a_damaged_study_json_is_rebuilt_without_recomputing(finished, tmp_path, damage, capsys):
    cfg, out = _copy(finished, tmp_path)
    f = out / "study.json"
    d = json.loads(f.read_text())
    if damage == "garbage":
        f.write_bytes(os.urandom(200))
    elif damage == "truncated":
        f.write_text(f.read_text()[:100])
    elif damage == "missing filters":
        f.write_text(json.dumps({k: v for k, v in d.items() if k != "filters"}))
    elif damage == "wrong type":
        f.write_text(json.dumps(dict(d, filters=5)))
    else:
        f.unlink()
    if damage != "deleted":  # the report: one line naming the file, never a traceback
        assert main(["report", str(out)]) == 2
        (line,) = capsys.readouterr().err.strip().splitlines()
        assert line.startswith(f"torchins: error: {f}: damaged study description (")
    s = run(cfg, out)
    assert (s.ran, s.skipped) == (0, 2)
    assert json.loads(f.read_text())["filters"] == d["filters"]
    assert "Cells finished: 2 of 2 planned" in report(out)


def test_a_damaged_study_json_beside_another_studys_cells_is_refused(finished, tmp_path):
    _, out = _copy(finished, tmp_path)
    (out / "study.json").write_text("{")
    with pytest.raises(TorchinsError, match=r"study.json: damaged .* holds cells of another study"):
        run(write(tmp_path, seed=9), out)


# ---------------------------------------------------------------------------------------- 7: name collisions
def test_filters_whose_files_would_collide_are_refused(tmp_path):
    filters = {"a": "truth", "a.result": {"gyro": "WN(sigma2=1e-6)", "accel": "WN(sigma2=1e-4)"}}
    with pytest.raises(TorchinsError, match=r"filters.a.result: its results file name 'a.result' is that of the "
                                            r"full result of filter 'a'"):
        load_scenario(write(tmp_path, filters=filters, outputs={"runs": True}))
    with pytest.raises(TorchinsError, match=r"filters.A.RESULT: .* filter 'a'"):
        load_scenario(write(tmp_path, filters={"a": "truth", "A.RESULT": "truth"}))


# ---------------------------------------------------------------------------------------- 8: concurrent runs
def test_a_second_run_on_a_folder_being_written_is_refused(finished, tmp_path, capsys):
    from torchins.study.lock import study_lock

    cfg, out = _copy(finished, tmp_path)
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    with study_lock(out):  # what a run holds from start to end
        for argv in (["run", str(cfg), "--out", str(out)], ["run", str(write(tmp_path, seed=5)), "--out", str(out),
                                                            "--overwrite"]):
            assert main(argv + ["--quiet"]) == 2
            (line,) = capsys.readouterr().err.strip().splitlines()
            assert line == (f"torchins: error: {out}: another torchins run is writing this study folder: expected "
                            "one run per folder at a time; wait for it to finish, or use another --out")
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before
    assert run(cfg, out).skipped == 2  # the lock goes with its holder


def test_a_report_temporary_of_a_running_report_survives_a_run_starting(finished, tmp_path):
    cfg, out = _copy(finished, tmp_path)
    tmp = out / ".report.md.0123abcd.tmp"  # a report being written beside the run
    tmp.write_text("# half")
    run(cfg, out)
    assert tmp.read_text() == "# half"


# ---------------------------------------------------------------------------------------- 9: divergence
def _result(pos, att, cov) -> MonteCarloResult:
    N, E = pos.shape[:2]
    z = torch.zeros(N, E, 0)
    return MonteCarloResult(times=torch.arange(E, dtype=torch.float64), run_ids=torch.arange(N), position_error=pos,
                            velocity_error=torch.zeros(N, E, 3), orientation_error=att, covariance=cov,
                            sensor_states=z, sensor_variances=z)


def test_divergence_is_found_per_replicate_and_left_out_of_the_statistics():
    from torchins.divergence import detect, summarise_kept
    from torchins.study.pipeline import summarise

    g = torch.Generator().manual_seed(0)
    N, E = 6, 5
    pos, att = 0.1 * torch.randn(N, E, 3, generator=g), 0.01 * torch.randn(N, E, 3, generator=g)
    cov = torch.diag(torch.tensor([1e-2] * 3 + [1e-4] * 3)).expand(N, E, 6, 6).clone()
    pos[1, 3:] = float("nan")  # non-finite from epoch 3
    cov[2, 2:, 0, 0] = -1.0  # not positive definite from epoch 2
    att[4, 4, 2] = 3.0  # near-pi attitude error at epoch 4
    div = detect(_result(pos, att, cov))
    assert div.diverged.tolist() == [False, True, True, False, True, False]
    assert div.time[[1, 2, 4]].tolist() == [3.0, 2.0, 4.0] and div.count == 3
    assert div.summary()["reasons"] == {"non-finite": 1, "not positive definite": 1, "exploding": 1}
    arrays, _ = summarise_kept(_result(pos, att, cov), summarise, 0.7, 0.05, [])
    kept = summarise(_result(pos, att, cov).select(torch.tensor([0, 3, 5])), 0.7, 0.05, [])
    for k, v in kept.items():
        np.testing.assert_array_equal(arrays[k], v)
    assert int(arrays["n_diverged"]) == 3 and int(arrays["n_runs"]) == 3


def test_a_diverging_cell_is_a_result_and_the_report_flags_it(tmp_path):
    out = tmp_path / "out"
    s = run(write(tmp_path, truth={"gyro": "WN(sigma2=1e300)", "accel": "WN(sigma2=1e-4)"}), out)
    assert s.failed == {}  # not torch's "cholesky ... not positive-definite"
    metas = {m["cell"]: m for m in Store(out).cells()}
    assert metas["true"]["status"] == "ok" and metas["true"]["divergence"]["count"] == 4
    assert "all 4 replicates diverged" in report(out)


def test_exact_fixes_give_a_singular_covariance_and_a_valid_result(tmp_path):
    """sigma_h = 1e-300: horizontal fixes are exact, so the covariance is singular (positive semi-definite) but
    every statistic exists (NEES through the pseudo-inverse); not a divergence, and not torch's Cholesky error."""
    out = tmp_path / "out"
    s = run(write(tmp_path, gnss={"rate": 1, "sigma_h": 1e-300}), out)
    assert s.failed == {}
    metas = {m["cell"]: m for m in Store(out).cells()}
    assert metas["true"]["status"] == "ok" and metas["true"]["divergence"]["count"] == 0
    z = np.load(out / "cells" / "true.npz")
    assert np.isfinite(z["nees_mean"]).all() and np.isfinite(z["position_mean"]).all()


def test_an_ar1_with_phi_meaninglessly_close_to_one_is_refused(tmp_path):
    truth = {"gyro": "WN(sigma2=1e-6) + AR1(phi=0.9999999999999999, sigma2=1e-10)", "accel": "WN(sigma2=1e-4)"}
    with pytest.raises(TorchinsError, match=r"truth.gyro: AR1\(phi=0.9999999999999999\) is within 1e-12 of 1: .*"
                                            r"stationary sd \(671\).*random walk RW"):
        load_scenario(write(tmp_path, truth=truth))


# ---------------------------------------------------------------------------------------- 11: sizes, seeds
@pytest.mark.parametrize("seed", [2**64, 2**64 + 5, 10**30])
def test_seeds_beyond_64_bits_are_refused(tmp_path, seed):
    with pytest.raises(TorchinsError, match=rf"seed = {seed}: expected an integer in \[0, 2\*\*64\)"):
        load_scenario(write(tmp_path, seed=seed))
    from torchins.rng import NormalStream

    with pytest.raises(TorchinsError, match="seed"):
        NormalStream(seed, "x", 1)


@pytest.mark.parametrize("change, match", [
    ({"n_runs": 10**9}, (r"one cell of 1000000000 runs x 241 samples needs about .* TB, beyond the .* of memory "
                         r"available here: expected smaller n_runs")),
    ({"trajectory": {"generator": "figure_eight", "duration": 1e10, "freq": 100}},
     r"a trajectory of 1e\+12 IMU samples needs about .*: expected smaller duration or freq"),
    ({"n_runs": 10**5}, r"4.8e\+07 replicate-steps needs about 24 s, beyond the limit of 1 s for one run"),
])
def test_a_run_beyond_the_machine_is_refused_up_front_unless_forced(tmp_path, change, match, monkeypatch):
    from torchins import sizing

    monkeypatch.setattr(sizing, "available_memory", lambda: 8e9)
    monkeypatch.setattr(sizing, "TIME_LIMIT_S", 1.0 if change == {"n_runs": 10**5} else sizing.TIME_LIMIT_S)
    with pytest.raises(TorchinsError, match=match):
        sc = load_scenario(write(tmp_path, **change))
        run_study(sc, tmp_path / "out", progress=False)
    assert not (tmp_path / "out").exists()
    if change == {"n_runs": 10**9}:  # forced, the estimate no longer refuses
        with sizing.allow_large():
            assert sizing.check_run(load_scenario(write(tmp_path, **change))).memory_bytes > 8e9


# ---------------------------------------------------------------------------------------- 9: trajectory units
def _flight_csv(path, t_scale=1.0, p_scale=1.0):
    from torchins.generators import figure_eight
    from torchins.so3 import matrix_to_euler

    traj = figure_eight(duration=20, freq=100)
    e = matrix_to_euler(traj.R).numpy()
    rows = ["t,north,east,down,roll,pitch,yaw"] + [
        ",".join(repr(float(v)) for v in (float(traj.t[k]) * t_scale, *(traj.p[k].numpy() * p_scale), *e[k]))
        for k in range(len(traj.t))]
    path.write_text("\n".join(rows) + "\n")
    return path


@pytest.mark.parametrize("scales, match", [((1e3, 1.0), r"time stamps in ms\? expected seconds"),
                                           ((1.0, 1e12), r"positions in mm or another unit\? expected metres")])
def test_trajectory_in_ms_or_scaled_positions_is_refused(tmp_path, scales, match):
    from torchins.trajectory_csv import read_trajectory_csv

    f = _flight_csv(tmp_path / "f.csv", *scales)
    with pytest.raises(TorchinsError, match=match):
        read_trajectory_csv(f)
    read_trajectory_csv(_flight_csv(tmp_path / "ok.csv"))  # the same flight in s and m reads
