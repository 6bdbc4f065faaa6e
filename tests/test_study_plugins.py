"""Calibrators of the plug-in protocol in studies: fitted on the same recording and Monte-Carlo noise as the
built-in methods, compared against a reference chosen in the file, and every kind of broken plug-in failing
its own cell (recorded as failed, named in the report, retried by a rerun) while the other cells finish."""
import copy
import json
import pathlib
import re
import sys
import textwrap

import numpy as np
import pytest

from torchins.errors import TorchinsError
from torchins.scenario import load_scenario
from torchins.study import Store, load_study, pipeline, report, run_study

GMWM_OPTIONS = {"gyro": "WN + AR1", "accel": "WN", "n_starts": 20}
TINY = {
    "name": "plugins",
    "trajectory": {"generator": "figure_eight", "duration": 12, "freq": 100},
    "gnss": {"rate": 1, "outages": [[5, 8]]},
    "truth": {"gyro": "WN(sigma2=1e-6) + AR1(phi=0.995, sigma2=1e-8)", "accel": "WN(sigma2=1e-4)"},
    "calibration": {"methods": ["gmwm"], "duration": 200, "gmwm": GMWM_OPTIONS},
    "filters": {"true": "truth"},
    "n_runs": 3,
    "seed": 5,
}

PLUGINS = '''
import numpy as np
from torchins.processes import AR1, WN, Sum

FIXED = False
SEEN = []
TRUE_GYRO = Sum([WN(sigma2=1e-6), AR1(phi=0.995, sigma2=1e-8)])
TRUE_ACCEL = Sum([WN(sigma2=1e-4)])


def truth(recording):
    """Returns the true model whatever the recording (and remembers the recording)."""
    SEEN.append(recording.samples.copy())
    return [TRUE_GYRO] * 3 + [TRUE_ACCEL] * 3, {"note": "the true model"}


def explodes(recording):
    if FIXED:
        return truth(recording)
    return 1 / 0


def wrong_type(recording):
    return "WN(sigma2=1e-6)"


def too_few(recording):
    return [TRUE_GYRO] * 5


def unset(recording):
    return [Sum([WN()])] * 6


def seeded(recording, seed, scale=1.0):
    return [Sum([WN(sigma2=scale * (1 + seed % 7) * 1e-6)])] * 3 + [TRUE_ACCEL] * 3


def no_decorrelation(recording):
    return [Sum([WN(sigma2=1e-6), AR1(phi=1 - 1e-13, sigma2=1e-12)])] * 3 + [TRUE_ACCEL] * 3
'''


@pytest.fixture
def plugins(tmp_path, monkeypatch):
    """The module `study_plugins_demo` of the plug-ins above, importable for this test only."""
    folder = tmp_path / "mods"
    folder.mkdir()
    (folder / "study_plugins_demo.py").write_text(textwrap.dedent(PLUGINS))
    monkeypatch.syspath_prepend(str(folder))
    monkeypatch.delitem(sys.modules, "study_plugins_demo", raising=False)
    import study_plugins_demo

    yield study_plugins_demo


def study(tmp_path, methods, repeats=1, **outputs):
    data = copy.deepcopy(TINY)
    data["calibration"]["methods"] = methods
    data["calibration"]["repeats"] = repeats
    if outputs:
        data["outputs"] = outputs
    path = tmp_path / "study.yaml"
    path.write_text(json.dumps(data))  # JSON is YAML
    return load_scenario(path)


def test_plugins_run_on_the_recordings_and_noise_of_the_built_in_methods(tmp_path, plugins):
    same_as_gmwm = {"method": "torchins.calibration.plugins:calibrate_gmwm", "name": "GMWM-again",
                    "options": dict(GMWM_OPTIONS, seed=TINY["seed"])}
    sc = study(tmp_path, ["gmwm", {"method": "study_plugins_demo:truth", "name": "Oracle"}, same_as_gmwm],
               reference="GMWM", repeats=2)
    assert [sc.filters[f].kind for f in ("GMWM", "Oracle", "GMWM-again", "true")] == ["gmwm", "plugin", "plugin",
                                                                                   "truth"]
    assert sc.outputs["pairs"] == [["Oracle", "GMWM"], ["GMWM-again", "GMWM"], ["true", "GMWM"]]
    out = tmp_path / "out"
    summary = run_study(sc, out, progress=False)
    assert summary.failed == {} and summary.ran == 7
    # the plug-in was given each draw's calibration recording, that of the built-in methods, as (N, 6) samples
    assert len(plugins.SEEN) == 2
    for d, seen in enumerate(plugins.SEEN):
        np.testing.assert_array_equal(seen, pipeline.calibration_data(sc, 0, d).x.T)
    data = load_study(out)
    true = data.arrays(data.cell(0, "true", None))
    for d in range(2):
        arrays = {f: data.arrays(data.cell(0, f, d)) for f in ("GMWM", "Oracle", "GMWM-again")}
        for k in ("position_mean", "orientation_mean", "nees_mean", "win_position"):
            # the true model through the protocol is the `truth` filter, run by run (same Monte-Carlo noise) ...
            np.testing.assert_array_equal(arrays["Oracle"][k], true[k], err_msg=k)
            # ... and the built-in GMWM through the protocol is the built-in GMWM cell (its options give the
            # seed of draw 0, the file's seed: the multi-starts are the same there)
            if d == 0:
                np.testing.assert_array_equal(arrays["GMWM-again"][k], arrays["GMWM"][k], err_msg=k)
    meta = data.cells[data.cell(0, "Oracle", 1)]
    assert meta["calibration"]["method"] == "study_plugins_demo:truth" and meta["calibration"]["draw"] == 1
    assert meta["calibration"]["diagnostics"] == {"note": "the true model"}
    text = report(out)
    assert "Oracle: calibrator study_plugins_demo:truth" in text
    assert "GMWM-again / GMWM" in text and "Oracle / GMWM" in text


FAILURES = {
    "study_plugins_demo:explodes": "raised ZeroDivisionError: division by zero",
    "study_plugins_demo:wrong_type": r"returned a str \('WN\(sigma2=1e-6\)'\): expected an ImuModel",
    "study_plugins_demo:too_few": "returned 5 channel models for a recording of 6 channels",
    "study_plugins_demo:unset": "channel gyro.x: .* has unset parameters",
    "study_plugins_demo:no_decorrelation": "returned an invalid gyro model: AR1.* within .* of 1",
    "study_plugins_demo:missing": "module 'study_plugins_demo' has no attribute 'missing'",
    "no_such_package.calibration:fit": "cannot import module 'no_such_package.calibration' \\(ModuleNotFoundError",
}


def test_each_broken_plugin_fails_its_cell_only_and_a_rerun_retries_it(tmp_path, plugins):
    methods = ["gmwm"] + [{"method": m, "name": f"P{j}"} for j, m in enumerate(FAILURES)]
    sc = study(tmp_path, methods)
    out = tmp_path / "out"
    summary = run_study(sc, out, progress=False)
    assert set(summary.failed) == {f"P{j}" for j in range(len(FAILURES))}
    for j, (method, message) in enumerate(FAILURES.items()):
        err = summary.failed[f"P{j}"]
        assert err.startswith(f"TorchinsError: calibrator {method!r}"), err
        assert re.search(message, err), (message, err)
    # the store: the good cells whole, each failed cell recorded as failed with its error, no stray files
    store = Store(out)
    status = {m["cell"]: m["status"] for m in store.cells()}
    assert status == {"GMWM": "ok", "true": "ok", **{f"P{j}": "failed" for j in range(len(FAILURES))}}
    assert not store.temporaries()
    data = load_study(out)
    assert set(data.cells) == {"GMWM", "true"} and set(data.failed) == set(summary.failed)
    text = report(out)
    assert "## Failed cells" in text and all(f"| P{j} |" in text for j in range(len(FAILURES)))
    # fixed, a rerun of the same study runs the failed cells again and skips the finished ones
    plugins.FIXED = True
    again = run_study(sc, out, progress=False)
    assert again.ran == len(FAILURES) and again.skipped == 2
    assert set(again.failed) == set(summary.failed) - {"P0"}
    assert Store(out).meta("P0")["status"] == "ok" and not Store(out).temporaries()


def test_mle_is_a_built_in_method_with_the_gmwm_structures(tmp_path, plugins):
    sc = study(tmp_path, ["gmwm", "mle", {"method": "mle", "name": "MLE-WN", "options": {"model": "WN"}}])
    assert sc.filters["MLE"].options == {"calibrator": "mle", "options": {"gyro": "WN + AR1", "accel": "WN"}}
    assert sc.filters["MLE-WN"].options == {"calibrator": "mle", "options": {"model": "WN"}}
    model, info, _ = pipeline.filter_model(sc, 0, "MLE", 0)
    # a plug-in with a seed parameter gets the draw's seed too, unless its options give one
    seeded = study(tmp_path, ["gmwm", {"method": "study_plugins_demo:seeded", "options": {"scale": 2.0}},
                              {"method": "study_plugins_demo:seeded", "name": "fixed", "options": {"seed": 1}}],
                   repeats=2)
    for d in range(2):
        _, info_d, _ = pipeline.filter_model(seeded, 0, "seeded", d)
        assert info_d["options"] == {"scale": 2.0, "seed": seeded.calibration.seed_of(d)}
        assert pipeline.filter_model(seeded, 0, "fixed", d)[1]["options"] == {"seed": 1}
    assert info["options"]["seed"] == TINY["seed"]  # the draw's seed, as GMWM's multi-start gets
    assert [t.name for t in model.gyro.axes[0]] == ["WN", "AR1"]
    # the accelerometer white noise (1e-4 per sample) from 20000 samples: relative sd sqrt(2 / 20000) = 1%
    assert float(model.accel.axes[0].terms[0].sigma2) == pytest.approx(1e-4, rel=0.05)


@pytest.mark.parametrize("methods, outputs, message", [
    (["gmwm", "gmvm"], {}, r"calibration.methods\[1\].*'gmvm' \(did you mean 'gmwm'\?\)"),
    ([{"method": "pkg.mod:fit-it"}], {}, r"methods\[0\].*expected 'package.module:function'"),
    ([{"method": "pkg.mod:fit", "options": [1]}], {}, r"methods\[0\].options.*expected a mapping"),
    ([{"method": "pkg.mod:fit", "width": 2}], {}, r"unknown key\(s\) width .*expected method, name and options"),
    ([{"method": "mle"}], {}, None),
    (["gmwm", {"method": "pkg.mod:fit", "name": "GMWM"}], {}, r"filter name 'GMWM' is given twice"),
    (["gmwm"], {"reference": "GMWN"}, r"outputs.reference.*'GMWN' is not a filter \(did you mean 'GMWM'\?\)"),
    (["gmwm"], {"reference": "GMWM", "compare": ["true", "GMWM"]}, r"outputs.reference.*expected one of them"),
])
def test_bad_method_entries_are_refused_when_the_file_is_read(tmp_path, methods, outputs, message):
    data = copy.deepcopy(TINY)
    data["calibration"]["methods"] = methods
    if methods == [{"method": "mle"}]:  # no structures anywhere
        del data["calibration"]["gmwm"]
        message = r"methods\[0\].options.*mle needs the structures to fit"
    data["outputs"] = outputs
    path = tmp_path / "bad.yaml"
    path.write_text(json.dumps(data))
    with pytest.raises(TorchinsError, match=message):
        load_scenario(path)


def test_the_reference_changes_the_report_not_the_digest(tmp_path):
    a = study(tmp_path, ["gmwm", "avlr"], reference="GMWM")
    b = study(tmp_path, ["gmwm", "avlr"], reference="true")
    c = study(tmp_path, ["gmwm", "avlr"], compare=["AVLR", "GMWM"])
    assert a.digest == b.digest == c.digest
    assert a.outputs["pairs"] == [["AVLR", "GMWM"], ["true", "GMWM"]]
    assert b.outputs["pairs"] == [["GMWM", "true"], ["AVLR", "true"]]


def test_the_plugin_comparison_config_fits_the_example_calibrator(monkeypatch):
    root = pathlib.Path(__file__).resolve().parent.parent
    monkeypatch.syspath_prepend(str(root / "experiments"))
    sc = load_scenario(root / "configs" / "plugin_comparison.yaml", overrides=["calibration.duration=300"])
    assert list(sc.filters) == ["GMWM", "AVLR", "MLE", "AllanBI"]
    assert sc.outputs["pairs"] == [["AVLR", "GMWM"], ["MLE", "GMWM"], ["AllanBI", "GMWM"]]
    model, info, data = pipeline.filter_model(sc, 0, "AllanBI", 0)
    assert info["method"] == "plugin_example:allan_bias_instability" and info["options"] == {"width": 4.0}
    assert len(info["diagnostics"]["notes"]) == 6 and data.x.shape == (6, 30000)
    # white noise + bias instability (AR1) + random walk on every channel
    assert all(sorted(t.name for t in ax) == ["AR1", "RW", "WN"] for ax in model.channels())
