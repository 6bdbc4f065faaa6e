"""The scenario file reference: generated from the schema, committed as docs/scenario_reference.md, and
documenting exactly the keys the validation accepts, with the defaults it applies."""
import pathlib
import re

import numpy as np
import pytest
import yaml

from torchins import recordings
from torchins.config import Section
from torchins.scenario import ScenarioFile, reference_markdown, schema, schema_filters
from torchins.scenario.reference import REFERENCE_FILE, TABLES, VARIANT, Key, Table, documented_keys
from torchins.scenario.templates import parse_imu_model

ROOT = pathlib.Path(__file__).resolve().parent.parent
MODELS = {"gyro": "WN(sigma2=1e-12) + GM(tau_c={tau_c}, variance=5e-8)", "accel": "WN(sigma2=2.5e-9)"}


def test_committed_reference_is_the_generated_one():
    committed = (ROOT / REFERENCE_FILE).read_text(encoding="utf-8")
    assert committed == reference_markdown(), (f"{REFERENCE_FILE} is stale: regenerate it with "
                                               f"`torchins reference --out {REFERENCE_FILE}`")


def test_every_table_is_complete_and_rendered():
    text = reference_markdown()
    seen = set()
    for t in TABLES:
        assert isinstance(t, Table) and t.keys and len(set(t.names)) == len(t.names), t.path
        assert (t.path, t.title) not in seen, t.path
        seen.add((t.path, t.title))
        assert callable(t.reader), t.path
        for k in t.keys:
            assert isinstance(k, Key) and k.kind and k.default and k.meaning, (t.path, k.name)
            row = f"| `{k.name}` | {k.kind} | {k.default} | {k.unit} | {k.meaning} |"
            assert row in text, row
    # each section's rows come under its own heading, in the order of TABLES
    heads = re.findall(r"^## (.+)$", text, flags=re.M)
    assert len(heads) == len(TABLES)


def test_key_tuples_of_the_validation_are_the_documented_keys():
    assert documented_keys("") == [schema.TOP_KEYS]
    assert documented_keys("gnss") == [schema.GNSS_KEYS]
    assert documented_keys("calibration") == [schema_filters.CALIBRATION_KEYS]
    assert documented_keys("recording") == [recordings.RECORDING_KEYS]
    assert documented_keys("calibration.avlr.<sensor>") == [schema_filters._AVLR_REGIONS]
    assert not any(t.reserved for t in TABLES)


def test_aiding_tables_follow_the_aiding_parser_once_there_is_one():
    from torchins.aiding import config
    for kind, (_, keys) in config.KINDS.items():
        assert documented_keys(f"aiding.{kind}") == [tuple(keys)], kind
    assert not any(t.reserved for t in TABLES), "the aiding section is parsed: document it as such"


def _normal(path: str) -> list[str]:
    """The reference paths a `Section.path` of the validation may stand for."""
    p = re.sub(r"^instances\.parameters\.\w+$", "instances.parameters.<name>", path)
    p = re.sub(r"^truth\.(gyro|accel)$", "truth.<sensor>", p)
    p = re.sub(r"^filters\.[^.]+$", "filters.<name>", p)
    if p.endswith(".static"):  # a recording given as a mapping
        return ["recording"]
    if re.fullmatch(r"calibration\.methods\[\d+\]", p):  # a variant: its method's settings
        return ["calibration.gmwm", "calibration.avlr"]
    p = re.sub(r"^calibration\.(avlr|methods\[\d+\])\.(gyro|accel)$", "calibration.avlr.<sensor>", p)
    return [p]


def _files(tmp_path):
    """Scenario files (data, path) that between them take every branch of the validation."""
    t = np.arange(200) / 10.0
    flight = np.column_stack([t, t, 0 * t, 0 * t, 0 * t, 0 * t, 0 * t])
    np.savetxt(tmp_path / "flight.csv", flight, delimiter=",", header="t,north,east,down,roll,pitch,yaw", comments="")
    np.savez(tmp_path / "rec.npz", gyro=np.zeros((100, 3)), accel=np.zeros((100, 3)), freq=10.0)
    sweep = {
        "name": "sweep", "conventions": "paper", "n_runs": 2, "seed": 1, "output_rate": 1, "device": "cpu",
        "dtype": "float64", "chunk_size": 2, "threads": 1, "shared_gain": False,
        "aiding": {"nhc": {"sigma": 0.1, "rate": 10}},
        "trajectory": {"generator": "figure_eight", "duration": 20, "freq": 10},
        "gnss": {"rate": 1, "sigma_h": 1, "sigma_v": 2, "velocity": True, "sigma_vel": 0.1, "baro": 1.0,
                 "outages": [[5, 10]]},
        "instances": {"parameters": {"tau_c": {"logspace": [0, 2], "count": 3}, "k": [1, 2, 3]}, "axis": "tau_c",
                      "unit": "s", "select": 2},
        "truth": MODELS,
        "calibration": {"methods": ["gmwm", {"method": "avlr", "name": "AVLR-long", "rule": "long",
                                             "gyro": {"wn": [0.1, 1]}}],
                        "duration": 100, "seed": 2, "max_tau_c": "recording", "repeats": 1,
                        "gmwm": {"gyro": "WN + AR1", "accel": "WN", "n_starts": 2, "weights": "ci", "robust": False},
                        "avlr": {"gyro": {"wn": [0.1, 1], "rw": [1, 10]}, "accel": "auto", "rule": "short",
                                 "turn_on_bias": False}},
        "filters": {"true model": "truth", "wn": {"gyro": "WN(sigma2=1e-12)", "accel": "WN(sigma2=2.5e-9)"}},
        "initial": {"position": 0, "velocity": 0, "attitude": 0, "sensors": "zero", "truth": "zero"},
        "outputs": {"compare": ["GMWM", "wn"], "level": 0.7, "alpha": 0.05, "runs": False,
                    "windows": {"converge": 1, "after": 2}},
    }
    recorded = {"trajectory": {"file": "flight.csv", "smooth": {"cutoff": 2, "attitude_cutoff": 2}, "start": 0,
                               "duration": 10, "freq": 10, "angles": "rad", "resample": True},
                "truth": {"static": "rec.npz", "remove_mean": False},
                "calibration": {"methods": "avlr", "static": "rec.npz"}}
    one_sensor = {"truth": {"gyro": {"static": "rec.npz", "remove_mean": True}, "accel": MODELS["accel"]},
                  "filters": {"wn": {"gyro": "WN(sigma2=1e-12)", "accel": "WN(sigma2=2.5e-9)"}}}
    return [(d, tmp_path / f"{k}.yaml") for k, d in (("sweep", sweep), ("recorded", recorded),
                                                     ("one_sensor", one_sensor))]


def test_every_key_the_validation_accepts_is_documented_and_vice_versa(tmp_path, monkeypatch):
    calls = []
    check = Section.check_keys

    def record(self, allowed, required=()):
        calls.append((self.path, tuple(allowed)))
        return check(self, allowed, required)

    monkeypatch.setattr(Section, "check_keys", record)
    for data, path in _files(tmp_path):
        root = Section(data, str(path))
        ScenarioFile.read(root, path, {})
        for name, model in (data.get("filters") or {}).items():
            if isinstance(model, dict):
                parse_imu_model(root.section("filters").section(name), 10.0)
    x = np.column_stack([np.arange(100) / 10.0, 1e-3 * np.random.default_rng(0).standard_normal((100, 6))])
    np.savetxt(tmp_path / "rec.csv", x, delimiter=",", header="time,wx,wy,wz,ax,ay,az", comments="")
    rec = Section({"static": {"file": "rec.csv", "columns": {"gyro": ["wx", "wy", "wz"], "accel": ["ax", "ay", "az"]},
                              "units": {"gyro": "deg/s"}, "time_column": "time", "time_unit": "s", "freq": 10}},
                  "f.yaml", "calibration")
    assert recordings.from_config(rec, "static", tmp_path, {}).freq == 10
    matched = set()
    for path, allowed in calls:
        tables = [t for p in _normal(path) for t in TABLES if t.path == p]
        hit = [t for t in tables if set(t.names) == set(allowed)]
        assert hit, f"{path!r} accepts {allowed}, documented: {[t.names for t in tables]}"
        matched.update((t.path, t.title) for t in hit)
    # every documented section but the open mappings (filters' names), variants' own keys (read before the
    # method's keys are checked) and the reserved aiding keys is one the validation checks
    unchecked = {(t.path, t.title) for t in TABLES} - matched
    # the aiding section is checked by torchins.aiding.config, not by Section.check_keys
    aiding = {(t.path, t.title) for t in TABLES if t.path.split(".")[0] == "aiding"}
    assert unchecked == {("filters", ""), (VARIANT.path, "")} | aiding


def _literal(default: str):
    """The YAML value a documented default starts with (its first `code` span, or the whole text)."""
    m = re.match(r"`([^`]*)`", default)
    return yaml.safe_load(m[1] if m else default)


def _doc(path: str, key: str, title: str = "") -> object:
    (t,) = [t for t in TABLES if t.path == path and (not title or t.title == title)]
    return _literal(next(k.default for k in t.keys if k.name == key))


def test_documented_defaults_are_the_defaults(tmp_path):
    data = {"truth": MODELS, "instances": {"parameters": {"tau_c": [1.0]}},
            "calibration": {"methods": "both", "duration": 100, "gmwm": {"gyro": "WN", "accel": "WN"}}}
    f = ScenarioFile.read(Section(data, "f.yaml"), tmp_path / "f.yaml", {})
    s = f.settings
    for key, value in (("n_runs", s.n_runs), ("seed", s.seed), ("output_rate", s.output_rate),
                       ("device", s.device), ("dtype", str(s.dtype).removeprefix("torch.")),
                       ("chunk_size", s.chunk_size), ("threads", s.threads), ("shared_gain", s.shared_gain),
                       ("conventions", s.conventions)):
        assert _doc("", key) == value, key
    for key in ("generator", "duration", "freq"):
        assert _doc("trajectory", key, "built-in generator") == getattr(f.trajectory, key), key
    assert _doc("instances", "unit") == f.instances.unit
    o = f.outputs
    for key in ("level", "alpha", "runs"):
        assert _doc("outputs", key) == getattr(o, key), key
    assert _doc("outputs", "windows") == o.windows
    assert {k: _doc("outputs.windows", k) for k in ("converge", "after")} == o.windows
    c = f.calibration
    assert _doc("calibration", "repeats") == c.repeats and _doc("calibration", "max_tau_c") == c.max_tau_c
    gmwm, avlr = c.variants["GMWM"].settings, c.variants["AVLR"].settings
    for key in ("n_starts", "weights", "robust"):
        assert _doc("calibration.gmwm", key) == gmwm[key], key
    for key in ("gyro", "accel", "rule", "turn_on_bias"):
        assert _doc("calibration.avlr", key) == avlr[key], key
    assert _doc("calibration.avlr", "gyro") == "auto"
    assert _doc("calibration", "avlr") == {"gyro": "auto", "accel": "auto"}
    from torchins.aiding import GNSS

    g = GNSS(**f.gnss.fields)
    for key in ("rate", "sigma_h", "sigma_v", "velocity", "sigma_vel", "baro"):
        assert _doc("gnss", key) == getattr(g, key), key
    assert _doc("gnss", "outages") == list(g.outages)


def test_package_docstring_example_is_a_valid_file(tmp_path):
    import torchins.scenario as pkg

    block = pkg.__doc__.split("A short file:\n")[1].split("\n\n")[0]
    data = yaml.safe_load("\n".join(line[4:] for line in block.splitlines()))
    f = ScenarioFile.read(Section(data, "f.yaml"), tmp_path / "f.yaml", {})
    assert list(f.filters.kinds) == ["true model", "white noise"]


def test_reference_command_prints_and_writes(capsys, tmp_path):
    from torchins.cli import main

    assert main(["reference"]) == 0
    assert capsys.readouterr().out == reference_markdown()
    out = tmp_path / "sub" / "ref.md"
    assert main(["reference", "--out", str(out)]) == 0
    assert out.read_text(encoding="utf-8") == reference_markdown()
    assert capsys.readouterr().err.splitlines()[-1] == f"wrote {out}"
    with pytest.raises(SystemExit):
        main(["--help"])
    assert "reference" in capsys.readouterr().out
