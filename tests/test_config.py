"""Config validation names the file, the key path and what was expected."""
import pytest

from torchins.config import Section, load_yaml
from torchins.errors import TorchinsError


def test_unknown_key_suggests_the_close_one():
    s = Section({"n_rns": 3}, "study.yaml")
    with pytest.raises(TorchinsError, match=r"study.yaml: n_rns: unknown key; did you mean 'n_runs'\?"):
        s.check_keys(["n_runs", "seed"])


def test_nested_path_and_ranges_in_messages():
    s = Section({"gnss": {"rate": -1, "name": 3, "flag": "yes"}}, "a.yaml")
    g = s.section("gnss")
    with pytest.raises(TorchinsError, match=r"a.yaml: gnss.rate: got -1: expected a number in \(0, inf\]"):
        g.number("rate", lo=0, lo_open=True)
    with pytest.raises(TorchinsError, match=r"gnss.name: got 3: expected a string"):
        g.string("name")
    with pytest.raises(TorchinsError, match=r"gnss.flag: got 'yes': expected true or false"):
        g.boolean("flag", False)
    with pytest.raises(TorchinsError, match=r"gnss.missing: missing required key"):
        g.number("missing")
    assert g.number("absent", default=2.5) == 2.5


def test_integer_choices_and_paths(tmp_path):
    s = Section({"n": 2.5, "device": "cdua", "file": "nope.csv"}, "b.yaml")
    with pytest.raises(TorchinsError, match="expected an integer"):
        s.number("n", integer=True)
    with pytest.raises(TorchinsError, match=r"did you mean 'cuda'"):
        s.string("device", choices=["cpu", "cuda"])
    with pytest.raises(TorchinsError, match=r"file 'nope.csv' does not exist"):
        s.path_value("file", tmp_path)


def test_load_yaml_reports_syntax_errors_with_position(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text("a: [1, 2\nb: 3\n")
    with pytest.raises(TorchinsError, match=r"bad.yaml: invalid YAML at line"):
        load_yaml(p)
    with pytest.raises(TorchinsError, match="no such config file"):
        load_yaml(tmp_path / "none.yaml")
    (tmp_path / "list.yaml").write_text("- 1\n")
    with pytest.raises(TorchinsError, match="expected a mapping"):
        load_yaml(tmp_path / "list.yaml")
