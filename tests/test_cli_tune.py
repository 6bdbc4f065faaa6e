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
