"""Atomic writes (`torchins.files`) and the writers built on them: a failed write leaves the target as it was
and no temporary; files get the mode a plain open() gives; temporaries are the hidden names the study store
recognises; results and reports are written through them."""
import errno
import os
import pathlib
import re
import stat
import subprocess
import sys

import numpy as np
import pytest
import torch
import yaml

from torchins import files
from torchins.errors import TorchinsError
from torchins.results import MonteCarloResult
from torchins.scenario import load_scenario
from torchins.study import Store, report, run_study

REPO = pathlib.Path(__file__).resolve().parents[1]


class Boom(Exception):
    pass


def _fail_after(data: bytes, exc=Boom):
    """A writer that writes part of the content, then fails."""
    def write(f):
        f.write(data)
        raise exc("failed mid-write")
    return write


def _full_disk(fd):
    raise OSError(errno.ENOSPC, "No space left on device")


def _env() -> dict:
    """The environment of a child Python that imports torchins from this checkout."""
    return dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO)] + ([os.environ["PYTHONPATH"]]
                                                                       if os.environ.get("PYTHONPATH") else [])))


def _temp_pattern(name: str) -> re.Pattern:
    return re.compile(re.escape(f".{name}.") + r"[0-9a-f]{8}\.tmp")


# ------------------------------------------------------------------------------------------------ atomic_write
@pytest.mark.parametrize("exc", [Boom, KeyboardInterrupt])
def test_a_failing_writer_leaves_the_old_file_and_no_temporary(tmp_path, exc):
    target = tmp_path / "a.json"
    target.write_bytes(b"old content")
    with pytest.raises(exc):
        files.atomic_write(target, _fail_after(b"new, partial", exc))
    assert target.read_bytes() == b"old content"
    assert sorted(os.listdir(tmp_path)) == ["a.json"]


def test_a_failing_writer_creates_nothing_where_no_file_was(tmp_path):
    with pytest.raises(Boom):
        files.atomic_write(tmp_path / "a.npz", _fail_after(b"PK"))
    assert os.listdir(tmp_path) == []


def test_a_failing_rename_removes_the_temporary(tmp_path):
    target = tmp_path / "t"
    target.mkdir()  # a folder: the rename of a file over it fails
    with pytest.raises(OSError):
        files.write_text(target, "text")
    assert os.listdir(tmp_path) == ["t"] and target.is_dir()


def test_the_temporary_is_a_hidden_name_beside_the_target(tmp_path):
    seen = []
    out = files.atomic_write(tmp_path / "report.md", lambda f: seen.extend(os.listdir(tmp_path)))
    assert out == tmp_path / "report.md" and os.listdir(tmp_path) == ["report.md"]
    assert len(seen) == 1 and _temp_pattern("report.md").fullmatch(seen[0]), seen
    assert seen[0].startswith(files.temporary_prefix("report.md")) and seen[0].endswith(files.SUFFIX)


@pytest.mark.parametrize("umask", [0o022, 0o077, 0o027, 0o002])
def test_the_file_mode_is_what_open_gives_under_the_current_umask(tmp_path, umask):
    old = os.umask(umask)
    try:
        with open(tmp_path / "plain", "w") as f:
            f.write("x")
        files.write_text(tmp_path / "atomic", "x")
        (tmp_path / "replaced").write_text("old")
        os.chmod(tmp_path / "replaced", 0o600)
        files.write_text(tmp_path / "replaced", "new")  # a new file replaces the old one: a new file's mode
    finally:
        os.umask(old)
    expected = 0o666 & ~umask
    assert stat.S_IMODE(os.stat(tmp_path / "plain").st_mode) == expected  # the premise: open() applies the umask
    assert stat.S_IMODE(os.stat(tmp_path / "atomic").st_mode) == expected
    assert stat.S_IMODE(os.stat(tmp_path / "replaced").st_mode) == expected


def test_write_text_is_utf8_whatever_the_locale(tmp_path):
    text = "σ² = 1e-6 rad²/s, ±3°\n"
    code = f"from torchins.files import write_text; write_text({str(tmp_path / 'u.txt')!r}, {ascii(text)})"
    env = dict(_env(), LC_ALL="C", LANG="C", PYTHONUTF8="0")  # the locale's encoding is then ASCII
    subprocess.run([sys.executable, "-c", code], env=env, check=True, timeout=60)
    assert (tmp_path / "u.txt").read_bytes() == text.encode("utf-8")


def test_write_npz_keeps_the_name_and_round_trips(tmp_path):
    arrays = {"times": np.arange(4.0), "ids": np.arange(3, dtype=np.int64), "label": np.array("x")}
    out = files.write_npz(tmp_path / "summary", arrays)  # np.savez(name) would have written summary.npz
    assert out == tmp_path / "summary" and os.listdir(tmp_path) == ["summary"]
    with np.load(out, allow_pickle=False) as z:
        assert z.files == list(arrays)
        for k, v in arrays.items():
            assert z[k].dtype == v.dtype
            np.testing.assert_array_equal(z[k], v)


def test_write_figure_writes_the_format_of_the_suffix(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots()
    ax.plot([0, 1], [1, 0])
    files.write_figure(tmp_path / "f.png", fig)
    files.write_figure(tmp_path / "f.svg", fig)
    with pytest.raises(TorchinsError, match=r"write_figure: path = .*: expected a name ending in the image format"):
        files.write_figure(tmp_path / "f", fig)
    plt.close(fig)
    assert (tmp_path / "f.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert b"<svg" in (tmp_path / "f.svg").read_bytes()[:1000]
    assert sorted(os.listdir(tmp_path)) == ["f.png", "f.svg"]


# ------------------------------------------------------------------------------------------------ results
def _result(seed: int = 0, n: int = 3, e: int = 5, s: int = 2) -> MonteCarloResult:
    """A result of n runs, e epochs and s sensor states filled with normal draws (units irrelevant here)."""
    g = torch.Generator().manual_seed(seed)

    def r(*shape):
        return torch.randn(*shape, generator=g, dtype=torch.float64)

    return MonteCarloResult(times=torch.arange(e, dtype=torch.float64), run_ids=torch.arange(n),
                            position_error=r(n, e, 3), velocity_error=r(n, e, 3), orientation_error=r(n, e, 3),
                            covariance=r(n, e, 6, 6), sensor_states=r(n, e, s), sensor_variances=r(n, e, s).abs(),
                            state_labels=("bg_x", "ba_x"), metadata={"seed": seed, "note": "σ"})


def _assert_same(a: MonteCarloResult, b: MonteCarloResult) -> None:
    for k in ("times", "run_ids", "position_error", "velocity_error", "orientation_error", "covariance",
              "sensor_states", "sensor_variances"):
        x, y = getattr(a, k), getattr(b, k)
        assert x.dtype == y.dtype and torch.equal(x, y), k
    assert (a.state_labels, a.metadata) == (b.state_labels, b.metadata)


def test_save_appends_npz_round_trips_and_shows_no_visible_temporary(tmp_path, monkeypatch):
    real, renamed = os.replace, []

    def spy(src, dst):
        renamed.append((os.path.basename(src), os.path.basename(dst)))
        real(src, dst)

    monkeypatch.setattr(os, "replace", spy)
    res = _result()
    assert res.save(tmp_path / "run") == tmp_path / "run.npz"
    assert res.save(tmp_path / "b.npz") == tmp_path / "b.npz"
    monkeypatch.setattr(os, "replace", real)
    assert sorted(os.listdir(tmp_path)) == ["b.npz", "run.npz"]
    assert [d for _, d in renamed] == ["run.npz", "b.npz"]
    assert all(_temp_pattern(d).fullmatch(s) for s, d in renamed), renamed  # hidden, never *.npz
    _assert_same(MonteCarloResult.load(tmp_path / "run.npz"), res)
    _assert_same(MonteCarloResult.load(tmp_path / "b.npz"), res)


def test_a_failed_save_leaves_the_old_result(tmp_path, monkeypatch):
    old = _result(seed=1)
    path = old.save(tmp_path / "run")

    monkeypatch.setattr(os, "fsync", _full_disk)
    with pytest.raises(OSError, match="No space left"):
        _result(seed=2).save(path)
    monkeypatch.undo()
    assert os.listdir(tmp_path) == ["run.npz"]
    _assert_same(MonteCarloResult.load(path), old)


# ------------------------------------------------------------------------------------------------ study store
STUDY = {"name": "small", "trajectory": {"generator": "figure_eight", "duration": 4, "freq": 50},
         "gnss": {"rate": 1}, "truth": {"gyro": "WN(sigma2=1e-6)", "accel": "WN(sigma2=1e-4)"},
         "filters": {"true": "truth"}, "n_runs": 2, "seed": 1}


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    """A finished one-cell study folder (~1 s)."""
    cfg = tmp_path_factory.mktemp("cfg") / "small.yaml"
    cfg.write_text(yaml.safe_dump(STUDY))
    out = tmp_path_factory.mktemp("study") / "out"
    summary = run_study(load_scenario(cfg), out, progress=False)
    assert (summary.ran, summary.failed) == (1, {})
    return out


def test_the_store_finds_the_temporary_of_any_of_its_files_and_only_those(study, tmp_path):
    store = Store(study)
    assert store.temporaries() == []
    for name in ("study.json", "cells.csv", "report.md", "report.html", "navigation.png"):
        seen = []
        with pytest.raises(Boom):
            files.atomic_write(study / name, lambda f, seen=seen: (seen.extend(store.temporaries()), _fail_after(b"")(f)))
        # what a kill at that moment would leave, the store recognises as a temporary
        assert len(seen) == 1 and seen[0].parent == study and _temp_pattern(name).fullmatch(seen[0].name), seen
    foreign = study / ".notes.txt.0123abcd.tmp"
    foreign.write_text("someone else's")
    try:
        assert store.temporaries() == []
        store.remove_temporaries()
        assert foreign.is_file()
    finally:
        foreign.unlink()


def test_a_temporary_left_by_a_killed_report_is_removed(study):
    code = ("import os, sys; from torchins.files import atomic_write; "
            "atomic_write(sys.argv[1], lambda f: (f.write(b'# partial'), f.flush(), os._exit(9)))")
    r = subprocess.run([sys.executable, "-c", code, str(study / "report.md")], env=_env(), timeout=60)
    assert r.returncode == 9
    left = Store(study).temporaries()
    assert [p.name for p in left if _temp_pattern("report.md").fullmatch(p.name)] == [p.name for p in left]
    assert len(left) == 1 and left[0].read_bytes() == b"# partial"
    Store(study).remove_temporaries()  # a report's temporary this young may be a running report's: kept
    assert Store(study).temporaries() == left
    Store(study).remove_temporaries(report_age_s=0.0)
    assert Store(study).temporaries() == [] and not [p for p in study.rglob(".*")]


def test_the_report_is_written_atomically(study, monkeypatch):
    text = report(study)
    assert (study / "report.md").read_text(encoding="utf-8") == text
    html = (study / "report.html").read_text(encoding="utf-8")
    for name in ("report.md", "report.html"):  # stand-ins for a report from before the cells changed
        (study / name).write_text(f"old {name}")

    monkeypatch.setattr(os, "fsync", _full_disk)
    with pytest.raises(OSError, match="No space left"):
        report(study)
    monkeypatch.undo()
    assert (study / "report.md").read_text() == "old report.md"  # a plain write would have replaced it
    assert (study / "report.html").read_text() == "old report.html"
    assert Store(study).temporaries() == [] and not [p for p in study.rglob(".*")]
    assert report(study) == text and (study / "report.html").read_text(encoding="utf-8") == html
