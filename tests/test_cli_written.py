"""Every command that writes files ends with one line naming them and their folder, and every file it names is
there."""
import pathlib
import re

from torchins.cli import main

ROOT = pathlib.Path(__file__).resolve().parent.parent
SMALL = ["--runs", "2", "--set", "trajectory.duration=12", "--set", "gnss.outages=[[4, 8]]"]


def _named_files(line: str, folder: pathlib.Path) -> list[str]:
    m = re.fullmatch(rf"wrote {re.escape(str(folder))}/: (.+?)(?: \(.*\))?", line)
    assert m, line
    return m[1].split(", ")


def test_run_and_report_end_with_the_files_they_wrote(capsys, tmp_path):
    out = tmp_path / "q"
    assert main(["run", str(ROOT / "configs" / "quickstart.yaml"), "--out", str(out), "--quiet", *SMALL]) == 0
    cap = capsys.readouterr()
    assert "| true model |" in cap.out
    last = cap.err.splitlines()[-1]  # printed after the table, --quiet or not
    names = _named_files(last, out)
    assert names[:3] == ["report.md", "report.html", "summary.csv"] and names[-1] == "cells/"
    figures = [n for n in names if n.endswith(".png")]
    assert "navigation.png" in figures and len(names) == len(figures) + 4
    assert all((out / n).exists() for n in names)
    assert sorted(figures) == sorted(p.name for p in out.glob("*.png"))
    assert main(["report", str(out)]) == 0
    line = capsys.readouterr().err.splitlines()[-1]
    assert _named_files(line, out) == names[:-1]


def test_bench_says_it_wrote_nothing_without_out(capsys, monkeypatch):
    import torchins.bench as bench

    monkeypatch.setattr(bench, "planned_rows", lambda quick: 0)
    monkeypatch.setattr(bench, "run_bench", lambda **kw: [])
    assert main(["bench", "--quick"]) == 0
    assert capsys.readouterr().err.splitlines()[-1] == ("wrote nothing (--out FILE.json saves the rows and the "
                                                        "machine)")
