"""The experimental `torchins tune` subcommand is wired and reports bad input in one line."""
import pathlib

from torchins.cli import main

ROOT = pathlib.Path(__file__).resolve().parent.parent


def test_tune_without_a_tuning_section_is_a_one_line_error(capsys):
    assert main(["tune", str(ROOT / "configs" / "quickstart.yaml"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("torchins: error:") and "tuning: missing required section" in err[0]


def test_tune_on_a_missing_file_is_a_one_line_error(capsys, tmp_path):
    assert main(["tune", str(tmp_path / "absent.yaml")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "absent.yaml" in err[0]


def _tiny_tuning(tmp_path, **tuning):
    import yaml

    cfg = {"name": "tiny", "trajectory": {"generator": "figure_eight", "duration": 4, "freq": 20},
           "truth": {"gyro": "WN(sigma2=1e-6)", "accel": "WN(sigma2=1e-4)"}, "filters": {"true": "truth"},
           "tuning": {"init": {"gyro": "WN(sigma2=1e-5) + AR1(phi=0.9, sigma2=1e-8)", "accel": "WN(sigma2=1e-4)"},
                      "tie_axes": True, "iterations": 1, "train": {"runs": 2}, "validation": {"runs": 2}, **tuning}}
    path = tmp_path / "tune.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


PARAMETERS = "gyro.xyz.WN[0].sigma2, gyro.xyz.AR1[0].phi, gyro.xyz.AR1[0].variance, accel.xyz.WN[0].sigma2"


def test_a_learn_pattern_matching_nothing_names_the_field_and_the_parameters(capsys, tmp_path):
    path = _tiny_tuning(tmp_path, learn=["gyro.*", "gyro.x.*"])
    assert main(["tune", str(path), "--quiet", "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"torchins: error: {path}: tuning.learn: pattern 'gyro.x.*' matches no parameter: expected "
                   f"patterns over the model's parameters: {PARAMETERS}"]
    path = _tiny_tuning(tmp_path, learn=["gyro.*"], freeze=["gyro.*"])
    assert main(["tune", str(path), "--quiet", "--out", str(tmp_path / "out")]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert "tuning.freeze: ['gyro.*'] freezes every parameter that learn selects" in line and PARAMETERS in line
    assert not (tmp_path / "out").exists()
