"""Config validation names the file, the key path and what was expected."""
import pathlib

import pytest
import yaml

from torchins.config import Section, load_yaml, parse_yaml
from torchins.errors import TorchinsError


def test_unknown_key_suggests_the_close_one():
    s = Section({"n_rns": 3}, "study.yaml")
    with pytest.raises(TorchinsError, match=r"study.yaml: n_rns: unknown key; did you mean 'n_runs'\?"):
        s.check_keys(["n_runs", "seed"])


def test_nested_path_and_ranges_in_messages():
    s = Section({"gnss": {"rate": -1, "name": 3, "flag": "yes"}}, "a.yaml")
    g = s.section("gnss")
    with pytest.raises(TorchinsError, match=r"a.yaml: gnss.rate: got -1: expected a number in \(0, inf\)"):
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


def test_ranges_show_open_bounds_and_non_finite_values():
    s = Section({"level": 1.0, "rate": float("inf"), "sigma": float("nan"), "ok": 0.5}, "c.yaml", "outputs")
    with pytest.raises(TorchinsError, match=r"c.yaml: outputs.level: got 1.0: expected a number in \(0, 1\)$"):
        s.number("level", lo=0, hi=1, lo_open=True, hi_open=True)
    with pytest.raises(TorchinsError, match=r"outputs.rate: got inf: expected a finite number in \[1, inf\)$"):
        s.number("rate", lo=1)
    with pytest.raises(TorchinsError, match=r"outputs.sigma: got nan: expected a finite number in \(-inf, inf\)$"):
        s.number("sigma")
    assert s.number("ok", lo=0, hi=1, lo_open=True, hi_open=True) == 0.5
    assert Section({"level": 1}, "c.yaml").number("level", lo=0, hi=1) == 1.0  # closed bound kept closed


def test_load_yaml_refuses_empty_folder_binary_and_repeated_keys(tmp_path):
    for name, text in [("empty.yaml", ""), ("comments.yaml", "# n_runs: 3\n")]:
        (tmp_path / name).write_text(text)
        with pytest.raises(TorchinsError, match=rf"{name}: the file holds nothing \(empty or only comments\): "
                                                r"expected a mapping"):
            load_yaml(tmp_path / name)
    with pytest.raises(TorchinsError, match=r": is a folder: expected a YAML config file"):
        load_yaml(tmp_path)
    (tmp_path / "b.yaml").write_bytes(b"\x93NUMPY\x01\x00\xff\xfe")
    with pytest.raises(TorchinsError, match=r"b.yaml: not a text file: expected a YAML config file"):
        load_yaml(tmp_path / "b.yaml")
    (tmp_path / "twice.yaml").write_text("n_runs: 3\ngnss:\n  rate: 1\n  rate: 2\n")
    with pytest.raises(TorchinsError, match=r"twice.yaml: invalid YAML at line 4, column 3: key 'rate' given twice "
                                            r"\(first at line 3\)"):
        load_yaml(tmp_path / "twice.yaml")
    (tmp_path / "flow.yaml").write_text("gnss: {rate: 1, rate: 2}\n")
    with pytest.raises(TorchinsError, match=r"key 'rate' given twice"):
        load_yaml(tmp_path / "flow.yaml")
    # the same key in two different mappings is fine, and so is a key that overrides a merged anchor's
    (tmp_path / "ok.yaml").write_text("a: &m {rate: 1, sigma_h: 2}\nb: {rate: 2}\nc: {<<: *m, rate: 3}\nd: *m\n")
    assert load_yaml(tmp_path / "ok.yaml").data == {"a": {"rate": 1, "sigma_h": 2}, "b": {"rate": 2},
                                                    "c": {"rate": 3, "sigma_h": 2}, "d": {"rate": 1, "sigma_h": 2}}


def test_exponent_without_decimal_point_is_a_number():
    d = parse_yaml("a: 1e-6\nb: 1E4\nc: -2e+3\nd: 1.5e3\ne: '1e4'\nf: 1e\ng: 7\nh: e5\ni: [1e-3, 2]\n")
    assert d == {"a": 1e-6, "b": 1e4, "c": -2e3, "d": 1.5e3, "e": "1e4", "f": "1e", "g": 7, "h": "e5",
                 "i": [1e-3, 2]}
    assert type(d["a"]) is float and type(d["g"]) is int
    assert yaml.safe_load("a: 1e-6") == {"a": "1e-6"}  # PyYAML's own loader is left as it is


def test_path_value_names_a_folder_as_a_folder(tmp_path):
    (tmp_path / "sub").mkdir()
    with pytest.raises(TorchinsError, match=r"b.yaml: file: file 'sub' is a folder \(.*sub\): expected a file"):
        Section({"file": "sub"}, "b.yaml").path_value("file", tmp_path)
    (tmp_path / "f.csv").write_text("t\n")
    assert Section({"file": "f.csv"}, "b.yaml").path_value("file", tmp_path) == tmp_path / "f.csv"


def test_shipped_configs_read_as_pyyaml_reads_them():
    """The loader only adds numbers and refusals: the shipped files (and so their studies' digests) are unchanged."""
    root = pathlib.Path(__file__).resolve().parent.parent
    files = sorted(root.glob("configs/*.yaml"))
    assert len(files) >= 6
    for f in files:
        text = f.read_text()
        assert parse_yaml(text) == yaml.safe_load(text), f
