"""The command line end to end: every shipped config at reduced size, report, bad input as one-line errors."""
import json
import pathlib
import re

import numpy as np
import pytest

from torchins.cli import build_parser, main

ROOT = pathlib.Path(__file__).resolve().parent.parent
CONFIGS = ROOT / "configs"
# a 12 s stretch of the real flight around a 4 s outage, 2 instances, 4 runs, a 10 min calibration recording
SMALL_FLIGHT = ["--set", "trajectory.start=288", "--set", "trajectory.duration=12", "--set", "gnss.outages=[[294, 298]]"]
SMALL_SWEEP = SMALL_FLIGHT + ["--runs", "4", "--instances", "2", "--set", "calibration.duration=600",
                              "--set", "calibration.gmwm.n_starts=20", "--set", "calibration.repeats=2"]


def run(capsys, *args):
    code = main(["run", *map(str, args), "--quiet"])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_shipped_configs_are_the_expected_ones():
    assert {p.name for p in CONFIGS.glob("*.yaml")} >= {"quickstart.yaml", "paper_model1_large.yaml",
                                                         "paper_model1_small.yaml", "paper_model2.yaml",
                                                         "real_adis16405.yaml"}
    assert build_parser().parse_args(["run"]).config == "quickstart"


def test_shipped_configs_run_by_name_from_any_folder(monkeypatch, tmp_path, shared_data):
    from torchins.scenario import builtin_scenarios, load_scenario

    monkeypatch.chdir(tmp_path)  # no configs/ and no ../shared/data here: the package finds both
    assert set(builtin_scenarios()) >= {"quickstart", "paper_model1_large", "paper_model1_small", "paper_model2",
                                        "real_adis16405", "car_adis16405"}
    for name in builtin_scenarios():
        sc = load_scenario(name)
        assert pathlib.Path(sc.source).parent == CONFIGS and sc.name == name, name
    (tmp_path / "quickstart").mkdir()  # a folder named as a built-in (an experiment's results) does not hide it
    assert pathlib.Path(load_scenario("quickstart").source).parent == CONFIGS


def test_quickstart_runs_and_resumes(capsys, tmp_path):
    args = [CONFIGS / "quickstart.yaml", "--out", tmp_path / "q", "--runs", "4", "--set", "trajectory.duration=20",
            "--set", "gnss.outages=[[8, 14]]"]
    code, out, err = run(capsys, *args)
    assert code == 0, err
    assert "| true model |" in out and "| white noise only |" in out
    assert (tmp_path / "q" / "navigation.png").is_file() and (tmp_path / "q" / "report.html").is_file()
    stamp = (tmp_path / "q" / "cells" / "true_model.npz").stat().st_mtime_ns
    code, out2, _ = run(capsys, *args)
    assert code == 0 and (tmp_path / "q" / "cells" / "true_model.npz").stat().st_mtime_ns == stamp
    code = main(["report", str(tmp_path / "q")])
    assert code == 0 and "| true model |" in capsys.readouterr().out


# the maximum-likelihood fits dominate these runs: one sweep keeps them, the others run the other methods
WITHOUT_MLE = ["--set", "calibration.methods=[gmwm, avlr, {method: avlr, name: AVLR-long, rule: long}]",
               "--set", "outputs.compare=[[AVLR, GMWM], [AVLR-long, GMWM]]"]


@pytest.mark.parametrize("name", ["paper_model1_large", "paper_model1_small", "paper_model2"])
def test_paper_sweeps_at_reduced_size(capsys, tmp_path, shared_data, name):
    out = tmp_path / name
    mle = name == "paper_model1_large"
    code, text, err = run(capsys, CONFIGS / f"{name}.yaml", "--out", out, *SMALL_SWEEP, *([] if mle else WITHOUT_MLE))
    assert code == 0, err
    study = json.loads((out / "study.json").read_text())
    assert sorted(study["cells"]) == sorted(f"i{i:03d}-d{d:02d}-{f}" for i in (0, 11) for d in (0, 1)
                                            for f in ("GMWM", "AVLR", "AVLR-long") + (("MLE",) if mle else ()))
    for f in ("wv_instances.png", "relative_error.png", "coverage_error.png", "nees.png", "report.md"):
        assert (out / f).is_file(), f
    assert "Mean error of AVLR relative to GMWM" in text
    z = np.load(out / "cells" / "i011-d01-GMWM.npz")
    assert z["position_mean"].shape == (12,) and np.isfinite(z["position_mean"]).all()
    assert z["wv_truth"].shape == z["wv_filter"].shape == (6, z["wv_tau"].size)


def test_real_sensor_at_reduced_size(capsys, tmp_path, shared_data):
    out = tmp_path / "real"
    code, text, err = run(capsys, CONFIGS / "real_adis16405.yaml", "--out", out, "--runs", "4", "--set",
                          "calibration.gmwm={gyro: WN + AR1, accel: WN + AR1, n_starts: 20}", "--set",
                          "calibration.repeats=1", "--set", "calibration.duration=10000", *WITHOUT_MLE, *SMALL_FLIGHT)
    assert code == 0, err
    for f in ("navigation.png", "relative_error.png", "calibration_wv.png"):
        assert (out / f).is_file(), f
    meta = json.loads((out / "cells" / "GMWM.json").read_text())
    assert meta["truth"] == {"static": [f"adis16405_imu{k}" for k in range(2, 7)]}
    assert meta["calibration"]["data"].startswith("static recording adis16405_imu1 (1000000 samples")
    assert "AVLR / GMWM: position error" in text


def test_bad_input_is_one_line_before_any_work(capsys, tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text((CONFIGS / "quickstart.yaml").read_text().replace("n_runs: 200", "n_rusn: 200"))
    code, out, err = run(capsys, bad, "--out", tmp_path / "x")
    assert code == 2 and out == ""
    assert err.startswith("torchins: error: ") and "n_rusn: unknown key; did you mean 'n_runs'?" in err
    assert err.count("\n") == 1 and not (tmp_path / "x").exists()
    code, _, err = run(capsys, CONFIGS / "quickstart.yaml", "--set", "trajectory.freq=abc", "--out", tmp_path / "x")
    assert code == 2 and "trajectory.freq: got 'abc': expected a number" in err
    code, _, err = run(capsys, CONFIGS / "quickstart.yaml", "--set", "gnss.outages=[[100, 130]]", "--set",
                       "trajectory.duration=110", "--out", tmp_path / "x")
    assert code == 2 and "gnss: outages = (100.0, 130.0): expected a window inside the trajectory's time span " \
                         "[0, 110] s" in err
    code, _, err = run(capsys, "no_such_scenario", "--out", tmp_path / "x")
    assert code == 2 and "no such scenario file or built-in scenario" in err
    code = main(["report", str(tmp_path / "nothing")])
    assert code == 2 and "no such folder" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_folder_of_another_study_is_refused(capsys, tmp_path):
    q = [CONFIGS / "quickstart.yaml", "--out", tmp_path / "q", "--runs", "2", "--set", "trajectory.duration=10",
         "--set", "gnss.outages=[[4, 6]]"]
    assert run(capsys, *q)[0] == 0
    code, _, err = run(capsys, *q[:-4], "--set", "trajectory.duration=11", "--set", "gnss.outages=[[4, 6]]")
    assert code == 2 and "holds the results of another study ('quickstart'" in err
    code, _, err = run(capsys, *q[:-4], "--set", "trajectory.duration=11", "--set", "gnss.outages=[[4, 6]]",
                       "--overwrite")
    assert code == 0, err


def one_line_error(capsys, argv, match):
    """`main(argv)` fails with status 2 and a single `torchins: error:` line matching `match`."""
    code = main(argv)
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("torchins: error: ") and err.count("\n") == 1, err
    assert re.search(match, err), err
    return err


def test_blocked_output_paths_are_refused_before_any_work(capsys, tmp_path):
    blocker = tmp_path / "afile"
    blocker.write_text("x")
    (tmp_path / "rec.npz").write_text("x")  # the recording is checked first
    quick = str(CONFIGS / "quickstart.yaml")
    for argv in (["run", quick, "--quiet"], ["tune", quick, "--quiet"], ["calibrate", str(tmp_path / "rec.npz")]):
        one_line_error(capsys, argv + ["--out", str(blocker)], r"--out = '.*afile': expected an output folder, but it "
                                                                r"is a file")
        one_line_error(capsys, argv + ["--out", str(blocker / "sub")], r"--out = '.*afile/sub': expected a path inside "
                                                                       r"a folder, but .*afile is a file")
    one_line_error(capsys, ["bench", "--quick", "--out", str(tmp_path)], r"--out = '.*': expected a file to write, "
                                                                         r"but it is a folder")
    one_line_error(capsys, ["bench", "--quick", "--out", str(blocker / "b.json")], r"but .*afile is a file")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile", "rec.npz"]


@pytest.mark.parametrize("error", [PermissionError(13, "Permission denied", "/ro/out/cells"),
                                   OSError(30, "Read-only file system", "/ro/out/cells"),
                                   OSError(28, "No space left on device")])
def test_unwritable_output_is_one_line(capsys, monkeypatch, error):
    import torchins.study.run

    def fail(*args, **kwargs):
        raise error

    monkeypatch.setattr(torchins.study.run, "run_scenario", fail)
    where = f"{error.filename}: " if error.filename else ""
    one_line_error(capsys, ["run", "--quiet"], re.escape(f"torchins: error: {where}{error.strerror}") + "$")


def test_config_given_as_a_folder_or_empty_file(capsys, tmp_path):
    one_line_error(capsys, ["run", str(tmp_path), "--quiet"], r": is a folder: expected a YAML config file or the "
                                                              r"name of a built-in scenario \(.*quickstart.*\)$")
    (tmp_path / "empty.yaml").write_text("")
    one_line_error(capsys, ["run", str(tmp_path / "empty.yaml"), "--quiet", "--out", str(tmp_path / "o")],
                   r"empty.yaml: the file holds nothing \(empty or only comments\)")
    assert not (tmp_path / "o").exists()


def test_calibrate_arguments_are_checked_first(capsys, tmp_path):
    one_line_error(capsys, ["calibrate", str(tmp_path)], r"error: .*: is a folder \(.*\): expected a recording file "
                                                         r"\(.csv, .npz, .npy, .mat\)$")
    one_line_error(capsys, ["calibrate", str(tmp_path / "rec.npz")],
                   r"rec.npz: does not exist \(looked for .*rec.npz\)$")
    (tmp_path / "rec.npz").write_text("x")
    one_line_error(capsys, ["calibrate", str(tmp_path / "rec.npz"), "--model", "WN + XX", "--out", str(tmp_path / "c")],
                   r"torchins: error: --model: model string 'WN \+ XX': process = 'XX': expected one of WN")
    for freq, why in [("0", "0 is not a finite number > 0"), ("-1", "-1 is not a finite number > 0"),
                      ("nan", "nan is not a finite number > 0"), ("fast", "'fast' is not a number")]:
        with pytest.raises(SystemExit) as e:
            main(["calibrate", str(tmp_path / "rec.npz"), "--freq", freq])
        assert e.value.code == 2 and f"argument --freq: {why}" in capsys.readouterr().err
    assert not (tmp_path / "c").exists()


def test_help_texts_name_the_defaults(capsys):
    parser = build_parser()
    sub = parser._subparsers._group_actions[0].choices
    calibrate = {a.dest: a for a in sub["calibrate"]._actions}
    assert calibrate["method"].default == "both" and "default both" in calibrate["method"].help
    assert calibrate["out"].default in calibrate["out"].help and calibrate["model"].default in calibrate["model"].help
    run_ = {a.dest: a for a in sub["run"]._actions}
    assert run_["config"].default in run_["config"].help and "(default 1)" in run_["workers"].help
    bench = {a.dest: a for a in sub["bench"]._actions}
    assert bench["device"].default == "cpu" and "default cpu" in bench["device"].help



def test_report_of_a_file_and_interrupts(capsys, monkeypatch, tmp_path):
    (tmp_path / "study.json").write_text("{}")
    one_line_error(capsys, ["report", str(tmp_path / "study.json")], r"study.json: is a file: expected a study output "
                                                                     r"folder \(torchins run --out\)$")
    import torchins.calibration.command
    import torchins.study.run

    def interrupt(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(torchins.study.run, "run_scenario", interrupt)
    monkeypatch.setattr(torchins.calibration.command, "calibrate_command", interrupt)
    (tmp_path / "rec.npz").write_text("x")
    assert main(["run", "--quiet"]) == 130
    assert capsys.readouterr().err == "torchins: interrupted (finished cells are saved; rerun to resume)\n"
    assert main(["calibrate", str(tmp_path / "rec.npz"), "--out", str(tmp_path / "c")]) == 130
    assert capsys.readouterr().err == "torchins: interrupted\n"


def test_default_output_folder_blocked_by_a_file(capsys, monkeypatch, tmp_path):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "torchins-out").write_text("x")
    one_line_error(capsys, ["run", "--quiet"], r"torchins-out/quickstart: expected a path inside a folder, but "
                                               r".*torchins-out is a file$")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["torchins-out"]
