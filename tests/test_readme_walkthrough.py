"""The README's "Your own data" section, run as it stands on synthetic files of the formats it describes: a
geodetic CSV flight (degrees) and a CSV static recording in deg/s and g -> calibrate -> study -> report."""
from __future__ import annotations

import math
import pathlib
import re
import shlex

import numpy as np
import pytest
import yaml

from torchins import generators
from torchins.cli import main
from torchins.imu import GRAVITY
from torchins.processes import SensorModel, parse_model
from torchins.trajectory_csv import write_geodetic_csv

README = pathlib.Path(__file__).resolve().parent.parent / "README.md"
FREQ = 100.0


def section() -> str:
    text = README.read_text()
    start = text.index("## Your own data")
    return text[start:text.index("\n## ", start + 1)]


def blocks(kind: str) -> list[str]:
    return re.findall(rf"```{kind}\n(.*?)```", section(), flags=re.DOTALL)


def commands() -> list[list[str]]:
    (bash,) = blocks("bash")
    joined = bash.replace("\\\n", " ")
    return [shlex.split(line)[1:] for line in joined.splitlines() if line.strip().startswith("torchins ")]


@pytest.fixture
def user_files(tmp_path, monkeypatch):
    """flight.csv and static.csv as a user would have them (the header lines the README shows)."""
    (files,) = blocks("text")
    headers = {line.split()[0]: line.split()[1] for line in files.strip().splitlines()}
    flight = generators.fixed_wing_survey(duration=120, freq=FREQ)
    write_geodetic_csv(tmp_path / "flight.csv", flight, (46.52, 6.57, 420.0), angles="deg")
    assert (tmp_path / "flight.csv").read_text().splitlines()[0] == headers["flight.csv"]
    n = int(600 * FREQ)  # 10 min at rest
    gyro = parse_model("WN(sigma2=1e-6) + RW(gamma2=1e-12)").sample([0], n * 3, seed=1)[0].reshape(3, n).T.numpy()
    accel = parse_model("WN(sigma2=1e-4) + RW(gamma2=1e-10)").sample([0], n * 3, seed=2)[0].reshape(3, n).T.numpy()
    accel = accel + [0.0, 0.0, -GRAVITY]  # at rest the accelerometer reads -g on its down axis
    rows = np.column_stack([np.arange(n) / FREQ, np.degrees(gyro), accel / GRAVITY])
    np.savetxt(tmp_path / "static.csv", rows, delimiter=",", header=headers["static.csv"], comments="", fmt="%.10g")
    monkeypatch.chdir(tmp_path)
    return tmp_path, gyro


def test_readme_walkthrough_runs_as_written(user_files, capsys):
    tmp_path, gyro = user_files
    (study,) = blocks("yaml")
    name = yaml.safe_load(study)["name"]
    cmds = commands()
    assert [c[0] for c in cmds] == ["calibrate", "run", "report"] and cmds[1][1] == f"{name}.yaml"
    (tmp_path / f"{name}.yaml").write_text(study)
    for argv in cmds:
        assert main(argv) == 0, capsys.readouterr().err
    out = capsys.readouterr()
    # calibrate read deg/s and g: its white noise matches the recording's, in SI units
    models = yaml.safe_load((tmp_path / "calibration" / "models.yaml").read_text())
    wn = SensorModel.from_dict(models["sensors"]["gyro"]["gmwm"]["model"]).axes[0].terms[0]
    assert wn.name == "WN" and abs(wn.sigma2 / 1e-6 - 1) < 0.05
    assert (tmp_path / "calibration" / "summary.md").read_text().count("| gyro x |") == 2
    arw = models["sensors"]["gyro"]["gmwm"]["ieee952"]["gyro x"]["angle random walk [deg/sqrt(h)]"]
    assert abs(arw / (math.sqrt(1e-6 / FREQ) * 180 / math.pi * 60) - 1) < 0.05
    # the study ran on the geodetic flight with both filters, and its report was written
    study_out = tmp_path / name
    for f in ("report.md", "report.html", "navigation.png", "relative_error.png"):
        assert (study_out / f).is_file(), f
    assert "| GMWM |" in out.out and "| AVLR |" in out.out
    assert f"wrote {name}/: report.md" in out.err
    assert np.isfinite(gyro).all()
    report_has_the_engineers_outputs(study_out)


def report_has_the_engineers_outputs(study_out: pathlib.Path) -> None:
    """The report of a study that keeps no runs (its cells store the statistics): the one-line conclusion at the
    top, the navigation-error table as summary.csv says, the plan view, sigma envelope and error-versus-time
    figures."""
    import csv

    from torchins.navigation_errors import COLUMNS

    text = (study_out / "report.md").read_text()
    paragraphs = [p for p in text.split("\n\n") if p.strip()]
    assert paragraphs[0] == "# my_flight: study report"
    assert paragraphs[1].startswith("**Conclusion.** AVLR / GMWM: position error") and "\n" not in paragraphs[1]
    for fig in ("plan_view.png", "sigma_envelope.png", "errors_vs_time.png"):
        assert (study_out / fig).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", fig
        assert f"]({fig})" in text, fig
    with open(study_out / "summary.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert tuple(rows[0]) == COLUMNS
    assert {(r["filter"], r["window"]) for r in rows} == {(f, w) for f in ("GMWM", "AVLR") for w in ("outage", "after")}
    table = text[text.index("## Navigation errors"):].split("\n\n")[2].splitlines()
    for f in ("GMWM", "AVLR"):
        horizontal = {(r["window"], r["statistic"]): r for r in rows if r["filter"] == f
                      and r["quantity"] == "pos_horizontal" and r["draw"] == "0"}
        for r in horizontal.values():
            assert float(r["lo"]) <= float(r["value"]) <= float(r["hi"]), r
            assert r["unit"] == "m" and r["definition"]
        for w in ("outage", "after"):
            rms, cep50, cep95 = (float(horizontal[w, s]["value"]) for s in ("rms", "cep50", "cep95"))
            assert cep50 <= cep95
            (line,) = [x for x in table if x.startswith(f"| {f} | {w} |")]
            assert line.split(" | ")[2].startswith(f"{rms:.3g} (")  # the table's horizontal RMS is the CSV's
        # 30 s without GNSS: the horizontal error in the outage is several times the aided one after it
        assert float(horizontal["outage", "rms"]["value"]) > 2 * float(horizontal["after", "rms"]["value"])
