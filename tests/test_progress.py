"""Progress output: a redrawn line with an ETA on a terminal, a plain line every ~10 s elsewhere, and the
commands saying what they wrote where."""
from __future__ import annotations

import io
import re

import numpy as np

from torchins.progress import EVERY, Progress, format_seconds


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def test_plain_lines_every_ten_seconds_with_an_eta():
    out, clock = io.StringIO(), Clock()
    bar = Progress("calibrate", 10, stream=out, tty=False, clock=clock)
    bar.update(0, "gyro")                        # the first line at once
    for k in range(1, 11):
        clock.t += 3.0                           # 3 s per unit: a line after 4 and 8 units (12 s >= EVERY)
        bar.update(k, f"unit {k}")
    bar.close("10 units")
    lines = out.getvalue().splitlines()
    assert EVERY == 10.0 and len(lines) == 1 + 2 + 1, lines
    assert lines[0] == "calibrate:   0% gyro | elapsed 0s | ETA ?"
    # after 4 units in 12 s, 6 left: ETA 18 s
    assert lines[1] == "calibrate:  40% unit 4 | elapsed 12s | ETA 18s"
    assert lines[-1] == "calibrate: 10 units in 30s" and "\r" not in out.getvalue()


def test_terminal_redraws_one_line():
    out, clock = io.StringIO(), Clock()
    bar = Progress("run", 4, stream=out, tty=True, clock=clock)
    for k in range(4):
        clock.t += 1.0
        bar.update(k + 1)
    bar.message("a finished step")
    text = out.getvalue()
    assert text.count("\r") >= 4 and text.endswith("a finished step\n") and "ETA 0s" in text


def test_format_seconds():
    assert [format_seconds(s) for s in (0.4, 42, 185, 3720, float("nan"))] == ["0s", "42s", "3m05s", "1h02m", "?"]


def test_study_progress_off_a_terminal_is_a_line_every_ten_seconds(monkeypatch):
    from torchins.study import runner

    now = [0.0]
    monkeypatch.setattr(runner.time, "perf_counter", lambda: now[0])
    out = io.StringIO()
    eta = runner.Eta(2, True, stream=out)
    task = type("T", (), {"cell": "i000-GMWM"})()
    for k in range(40):                           # one cell of 40 s reporting its share every second
        now[0] = float(k)
        eta.running(task, k / 40)
    eta.finished(task, {"status": "ok", "wall_s": {"total": 40.0}})
    lines = out.getvalue().splitlines()
    assert [ln.split(" | ")[0] for ln in lines[:4]] == ["[1/2] i000-GMWM   0%", "[1/2] i000-GMWM  25%",
                                                       "[1/2] i000-GMWM  50%", "[1/2] i000-GMWM  75%"]
    assert lines[1].endswith("ETA 1m10s") and lines[-1].startswith("[1/2] i000-GMWM: ok in 40.0 s")


def test_calibrate_shows_progress_and_says_what_it_wrote(tmp_path, capsys):
    from torchins.cli import main

    rng = np.random.default_rng(1)
    x = np.column_stack([np.arange(4096) / 100.0, np.degrees(1e-3 * rng.standard_normal((4096, 3)))])
    np.savetxt(tmp_path / "rec.csv", x, delimiter=",", header="t,gyro_x,gyro_y,gyro_z", comments="")
    assert main(["calibrate", str(tmp_path / "rec.csv"), "--units", "gyro=deg/s", "--method", "avlr",
                 "--out", str(tmp_path / "out")]) == 0
    cap = capsys.readouterr()
    assert re.match(r"calibrate:   0% gyro: wavelet variance \| elapsed 0s \| ETA \?", cap.err)
    assert re.search(r"calibrate: 3 channels in \d+s\n$", cap.err)
    assert cap.out.rstrip().endswith(f"wrote {tmp_path / 'out'}/: models.yaml, models.json, summary.md, "
                                     "gyro_wv.png, gyro_av.png")
    # the samples were converted: white noise of 1e-3 rad/s per sample, ARW = 1e-3 / sqrt(100 Hz) rad/sqrt(s)
    import yaml

    doc = yaml.safe_load((tmp_path / "out" / "models.yaml").read_text())
    arw = doc["sensors"]["gyro"]["avlr"]["ieee952"]["gyro x"]["angle random walk [deg/sqrt(h)]"]
    assert abs(arw / (1e-3 / 10 * 180 / np.pi * 60) - 1) < 0.1
