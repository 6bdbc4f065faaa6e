"""Scenario and study files: validation before any work, instances, model templates, digests, recording pools."""
import math
import pathlib

import numpy as np
import pytest
import torch
import yaml

from torchins.errors import TorchinsError
from torchins.noise import StaticNoise
from torchins.rng import derive_seed
from torchins.scenario import RecordingPool, apply_overrides, builtin_scenarios, load_scenario, random_generator

BASE = {
    "name": "t",
    "trajectory": {"generator": "figure_eight", "duration": 20, "freq": 100},
    "gnss": {"rate": 1, "outages": [[8, 12]]},
    "truth": {"gyro": "WN(sigma2=1e-6)", "accel": "WN(sigma2=1e-4)"},
    "filters": {"wn": {"gyro": "WN(sigma2=1e-6)", "accel": "WN(sigma2=1e-4)"}},
    "n_runs": 4,
}


def write(tmp_path, data, name="s.yaml"):
    p = tmp_path / name
    p.write_text(yaml.safe_dump(data))
    return p


def merged(**changes):
    d = yaml.safe_load(yaml.safe_dump(BASE))
    for k, v in changes.items():
        if v is None:
            d.pop(k, None)
        else:
            d[k] = v
    return d


def sweep(**changes):
    d = merged(
        instances={"parameters": {"tau_c": {"logspace": [0, 3], "count": 4}}, "unit": "s"},
        truth={"gyro": "WN(sigma2=1e-6) + GM(tau_c={tau_c}, variance=1e-8)", "accel": "WN(sigma2=1e-4)"},
        calibration={"methods": "both", "duration": 100, "gmwm": {"gyro": "WN + AR1", "accel": "WN"}},
        filters={"true": "truth"},
    )
    d.update(changes)
    return d


def error(tmp_path, data, match, **kw):
    with pytest.raises(TorchinsError, match=match):
        load_scenario(write(tmp_path, data), **kw)


# ------------------------------------------------------------------------------------------ bad input
def test_unknown_keys_name_the_path_and_suggest(tmp_path):
    error(tmp_path, merged(n_run=3), r"s.yaml: n_run: unknown key; did you mean 'n_runs'\?")
    error(tmp_path, merged(gnss={"rate": 1, "outage": [[1, 2]]}), r"gnss.outage: unknown key; did you mean 'outages'")
    d = sweep()
    d["calibration"]["gmwn"] = {}
    error(tmp_path, d, r"calibration.gmwn: unknown key; did you mean 'gmwm'")
    d = sweep()
    d["instances"]["parameters"]["tau_c"]["cuont"] = 3
    error(tmp_path, d, r"instances.parameters.tau_c.cuont: unknown key; did you mean 'count'")


def test_wrong_types_and_ranges(tmp_path):
    error(tmp_path, merged(n_runs="ten"), r"n_runs: got 'ten': expected an integer")
    error(tmp_path, merged(n_runs=0), r"n_runs: got 0: expected an integer in \[1, inf\)")
    error(tmp_path, merged(output_rate=3), r"output_rate: got 3: expected a rate dividing the IMU rate 100 Hz")
    error(tmp_path, merged(gnss={"rate": 3}), r"s.yaml: gnss: rate = 3: expected a rate dividing")
    error(tmp_path, merged(gnss={"outages": [8, 12]}), r"s.yaml: gnss: outages = 8.0: expected a list of \(t_start, "
                                                       r"t_end\) pairs in s$")
    error(tmp_path, merged(truth={"gyro": 3, "accel": "WN(sigma2=1)"}), r"truth.gyro: got 3: expected a model string")
    error(tmp_path, merged(truth={"gyro": "WN", "accel": "WN(sigma2=1)"}), r"truth.gyro: 'WN' has unset parameters")
    error(tmp_path, merged(truth={"gyro": "XX(1)", "accel": "WN(sigma2=1)"}), r"truth.gyro: .*process = 'XX'")
    error(tmp_path, merged(device="gpu"), r"device: got 'gpu': expected cpu, cuda")
    error(tmp_path, sweep(calibration={"methods": "gmvm", "duration": 100}), r"did you mean 'gmwm'")


def test_missing_files_and_outages_outside_the_flight(tmp_path):
    error(tmp_path, merged(trajectory={"file": "nope.csv"}), r"trajectory.file: file 'nope.csv' does not exist")
    error(tmp_path, merged(gnss={"outages": [[15, 25]]}), r"gnss: outages = \(15.0, 25.0\): expected a window inside "
                                                            r"the trajectory's time span \[0, 20\] s")
    d = merged(truth={"static": "missing.npz"})
    error(tmp_path, d, r"truth.static: file 'missing.npz' does not exist")


def test_static_recording_shorter_than_the_flight_is_refused(tmp_path):
    rng = np.random.default_rng(0)
    np.savez(tmp_path / "short.npz", gyro=rng.normal(size=(1000, 3)), accel=rng.normal(size=(1000, 3)), freq=100.0)
    d = merged(truth={"static": "short.npz"}, filters={"wn": BASE["filters"]["wn"]})
    error(tmp_path, d, r"truth.static: recording short.npz holds 1000 samples \(10 s\): expected at least the "
                       r"flight's 2000 IMU samples")
    np.savez(tmp_path / "slow.npz", gyro=rng.normal(size=(5000, 3)), accel=rng.normal(size=(5000, 3)), freq=50.0)
    error(tmp_path, merged(truth={"static": "slow.npz"}), r"slow.npz is sampled at 50 Hz: expected the IMU rate 100")
    # a true model is needed for a 'truth' filter or a synthetic calibration recording
    np.savez(tmp_path / "long.npz", gyro=rng.normal(size=(3000, 3)), accel=rng.normal(size=(3000, 3)), freq=100.0)
    error(tmp_path, merged(truth={"static": "long.npz"}, filters={"t": "truth"}), r"filters.t: 'truth' needs a true")
    error(tmp_path, merged(truth={"static": "long.npz"}, calibration={"methods": "avlr", "duration": 10}),
          r"calibration.static: the truth is static recordings")


def test_placeholders_and_calibration_keys(tmp_path):
    d = sweep(truth={"gyro": "WN(sigma2=1e-6) + GM(tau_c={tauc}, variance=1e-8)", "accel": "WN(sigma2=1e-4)"})
    error(tmp_path, d, r"truth.gyro: placeholder \{tauc\} is not an instance parameter; did you mean \{tau_c\}")
    error(tmp_path, merged(truth={"gyro": "GM(tau_c={x}, variance=1)", "accel": "WN(sigma2=1)"}),
          r"parameters: none; add an instances section")
    # a filter model is the same for every instance, even in a sweep
    d = sweep(filters={"f": {"gyro": "WN(sigma2=1e-6) + GM(tau_c={tau_c}, variance=1e-8)", "accel": "WN(sigma2=1)"}})
    error(tmp_path, d, r"filters.f.gyro: placeholder \{tau_c\}: instance parameters are allowed in truth models "
                       r"only: expected fixed values")
    d = sweep()
    d["calibration"]["gmwm"]["gyro"] = "WN + AR1({tau_c})"
    error(tmp_path, d, r"calibration.gmwm.gyro: placeholder \{tau_c\}: instance parameters are allowed in truth")
    error(tmp_path, merged(truth={"gyro": "GM(tau_c=1, sigma2=1)", "accel": "WN(sigma2=1)"}),
          r"expected tau_c \(s\) and one of variance")
    d = sweep()
    del d["calibration"]["duration"]
    error(tmp_path, d, r"calibration.duration: missing: expected the length in s")
    d = sweep()
    del d["calibration"]["gmwm"]["accel"]
    error(tmp_path, d, r"calibration.gmwm.accel: missing: expected the model structure")
    error(tmp_path, sweep(filters={"GMWM": BASE["filters"]["wn"]}), r"filters.GMWM: the name 'GMWM' is taken")
    wn = BASE["filters"]["wn"]
    error(tmp_path, merged(filters={"a b": wn, "a_b": wn}), r"filters.a_b: its results file name 'a_b' is that of "
                                                            r"filter 'a b': expected names that differ")
    error(tmp_path, sweep(filters={"gmwm": wn}), r"filters.gmwm: its results file name 'gmwm' is that of filter 'GMWM'")
    assert list(load_scenario(write(tmp_path, merged(filters={"a b": wn, "a-b": wn}))).filters) == ["a b", "a-b"]
    error(tmp_path, sweep(filters={True: "truth"}), r"filters.True: filter name True is read as bool: expected a "
                                                    r"string \(quote it")
    error(tmp_path, sweep(outputs={"compare": ["AVLR", "GMVM"]}), r"outputs.compare: 'GMVM' is not a filter "
                                                                  r"\(did you mean 'GMWM'\?\)")
    error(tmp_path, sweep(outputs={"compare": ["GMWM", "GMWM"]}), r"outputs.compare: got \['GMWM', 'GMWM'\]: "
                                                                   r"expected two different filters")
    error(tmp_path, sweep(calibration={"methods": "avlr", "duration": 10, "max_tau_c": "data"}),
          r"calibration.max_tau_c: got 'data': expected a time in s, 'recording' or null")
    assert load_scenario(write(tmp_path, sweep(calibration={"methods": "avlr", "duration": 10, "max_tau_c": 5}))
                         ).calibration.max_tau_c == 5.0
    d = sweep()
    d["calibration"]["avlr"] = {"gyro": {"wn": [1, 0.1]}}
    error(tmp_path, d, r"calibration.avlr.gyro.wn: got \[1, 0.1\]: expected a region")



def test_each_message_names_the_file_once(tmp_path):
    """GNSS fields are checked by `GNSS` itself, named as keys of the file's gnss section: one `file: path`
    prefix, not two."""
    for gnss, match in [({"sigma_h": [1, 2]}, r"s.yaml: gnss: sigma_h = \[1, 2\]: expected a finite number > 0$"),
                        ({"sigma_v": float("nan")}, r"s.yaml: gnss: sigma_v = nan: expected a finite number > 0$"),
                        ({"baro": -1}, r"s.yaml: gnss: baro = -1: expected a finite number > 0$"),
                        ({"velocity": "yes"}, r"s.yaml: gnss: velocity = 'yes': expected True or False$")]:
        with pytest.raises(TorchinsError, match=match) as e:
            load_scenario(write(tmp_path, merged(gnss=gnss)))
        assert str(e.value).count("s.yaml") == 1, e.value


def test_folders_and_unreadable_files_given_as_data_files(tmp_path):
    (tmp_path / "rec").mkdir()
    error(tmp_path, merged(trajectory={"file": "rec/"}), r"s.yaml: trajectory.file: file 'rec/' is a folder \(.*rec\): "
                                                         r"expected a file")
    error(tmp_path, merged(truth={"static": "rec/"}), r"truth.static: file 'rec/' is a folder")
    error(tmp_path, sweep(calibration={"methods": "avlr", "static": "rec/"}), r"calibration.static: file 'rec/' is a "
                                                                              r"folder")
    (tmp_path / "flight.csv").write_text("a,b\n1,2\n")
    error(tmp_path, merged(trajectory={"file": "flight.csv"}), r"s.yaml: trajectory.file: .*flight.csv: header = "
                                                               r"'a,b': expected columns t,north,east,down")


def test_outage_windows_and_probabilities_are_checked_before_any_work(tmp_path):
    error(tmp_path, merged(gnss={"outages": [[12, 8]]}), r"s.yaml: gnss: Outage: end = 8.0: expected a time after "
                                                         r"start = 12 s$")
    error(tmp_path, merged(gnss={"outages": [[-1, 3]]}), r"gnss: outages = \(-1.0, 3.0\): expected a window inside "
                                                         r"the trajectory's time span \[0, 20\] s$")
    # coverage of the 100% region and NEES bounds of level 0 do not exist: refused here, not in every cell
    error(tmp_path, merged(outputs={"level": 1}), r"outputs.level: got 1: expected a number in \(0, 1\)$")
    error(tmp_path, merged(outputs={"alpha": 1.0}), r"outputs.alpha: got 1.0: expected a number in \(0, 1\)$")
    assert load_scenario(write(tmp_path, merged(outputs={"level": 0.99, "alpha": 0.01}))).outputs["level"] == 0.99


def test_rates_generators_and_names(tmp_path):
    error(tmp_path, merged(output_rate=200), r"s.yaml: output_rate: got 200: expected at most the IMU rate 100 Hz$")
    error(tmp_path, merged(gnss={"rate": 200}), r"s.yaml: gnss: rate = 200: expected at most the IMU rate 100 Hz$")
    error(tmp_path, merged(output_rate=0.3), r"output_rate: got 0.3: expected a rate dividing the IMU rate 100 Hz "
                                             r"\(IMU rate / rate = 333.333 is not an integer\)$")
    error(tmp_path, merged(gnss={"rate": 0.3}), r"gnss: rate = 0.3: expected a rate dividing the IMU rate 100 Hz \(")
    assert load_scenario(write(tmp_path, merged(output_rate=100, gnss={"rate": 0.1}))).output_rate == 100.0
    error(tmp_path, merged(trajectory={"generator": "static", "duration": 1, "freq": 1}, gnss={}),
          r"s.yaml: trajectory: generators.static: duration\*freq = 1.0: expected at least 2 sampling intervals")
    error(tmp_path, merged(name=" "), r"s.yaml: name: got ' ': expected a non-empty name")


def test_per_axis_models_and_empty_data_folders_are_named(tmp_path, monkeypatch):
    gyro = ["WN(sigma2=1e-6)", "WN(sigma2=1e-6)", "WN(sigma2=-1e-6)"]
    error(tmp_path, merged(truth={"gyro": gyro, "accel": "WN(sigma2=1e-4)"}),
          r"s.yaml: truth.gyro\[2\]: WN: sigma2 = -1e-06: expected")
    error(tmp_path, merged(filters={"f": {"gyro": gyro[:2] + ["GM(tau_c=1)"], "accel": "WN(sigma2=1e-4)"}}),
          r"filters.f.gyro\[2\]: 'GM\(tau_c=1\)': expected tau_c \(s\) and one of variance")
    (tmp_path / "data" / "trajectories").mkdir(parents=True)
    monkeypatch.setenv("TORCHINS_DATA", str(tmp_path / "data"))
    error(tmp_path, merged(trajectory={"data": "flight"}),
          r"trajectory.data: no data-set file 'flight' in .*trajectories; expected a path \(the folder holds no .csv "
          r"files\)$")


def test_devices_are_checked_against_this_machine(tmp_path, monkeypatch):
    if not (torch.backends.mps.is_available() or torch.cuda.is_available()):
        error(tmp_path, merged(device="mps"), r"s.yaml: device: got 'mps', but no MPS \(Apple GPU\) device is "
                                              r"available here: expected cpu")
        error(tmp_path, merged(device="cuda:1"), r"device: got 'cuda:1', but no CUDA device is available here")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 2)
    error(tmp_path, merged(device="cuda:2"), r"device: got 'cuda:2', but this machine has 2 CUDA device\(s\): "
                                             r"expected cuda:0 .. cuda:1$")
    assert load_scenario(write(tmp_path, merged(device="cuda:1"))).device == "cuda:1"
    # a device given by the caller is named as such, not as the file's key
    with pytest.raises(TorchinsError, match=r"^device \(the --device option, device= in Python\): got 'gpu'"):
        load_scenario(write(tmp_path, merged()), device="gpu")
    assert load_scenario(write(tmp_path, merged()), device=torch.device("cuda", 1)).device == "cuda:1"


def test_exponents_without_decimal_point_are_numbers_in_files_and_overrides(tmp_path):
    p = tmp_path / "e.yaml"
    p.write_text(yaml.safe_dump(merged()).replace("rate: 1", "rate: 1\n  sigma_h: 5e-1"))
    sc = load_scenario(p, overrides=["gnss.sigma_v=3e0"])
    assert (sc.gnss.sigma_h, sc.gnss.sigma_v) == (0.5, 3.0)
    assert apply_overrides({}, ["a.b=1e-3", "c='1e-3'"], "f") == {"a": {"b": 1e-3}, "c": "1e-3"}

# ------------------------------------------------------------------------------------------ what it builds
def test_continuous_gauss_markov_is_the_discrete_ar1():
    from torchins.config import Section
    from torchins.processes import parse_model
    from torchins.scenario import _continuous

    text = _continuous("WN(sigma2=1e-6) + GM(tau_c=100, variance=1e-8)", 100.0, Section({}, "x"), "gyro")
    ar = [t for t in parse_model(text) if t.name == "AR1"][0]
    phi = math.exp(-1 / (100 * 100))
    assert float(ar.phi) == pytest.approx(phi, rel=1e-15)
    assert float(ar.sigma2) == pytest.approx(1e-8 * (1 - phi**2), rel=1e-12)  # stationary variance kept
    assert float(ar.variance) == pytest.approx(1e-8, rel=1e-12)


def test_sweep_instances_filters_and_selection(tmp_path):
    sc = load_scenario(write(tmp_path, sweep()))
    assert sc.is_sweep and sc.axis == "tau_c" and sc.unit == "s"
    np.testing.assert_allclose([p["tau_c"] for p in sc.instances], [1, 10, 100, 1000])
    assert list(sc.filters) == ["GMWM", "AVLR", "true"]
    assert [f.kind for f in sc.filters.values()] == ["gmwm", "avlr", "truth"]
    assert sc.outputs["compare"] == ["AVLR", "GMWM"]
    assert sc.calibration.n_samples == 100 * 100
    for m, p in zip(sc.truth_models, sc.instances):
        ar = m.gyro.axes[0].terms[1]
        assert float(ar.tau_c(100.0)) == pytest.approx(p["tau_c"], rel=1e-12)
    assert sc.cells()[:3] == [(0, "GMWM", 0), (0, "AVLR", 0), (0, "true", None)]
    assert sc.cell_id(2, "AVLR") == "i002-AVLR"
    assert load_scenario(write(tmp_path, sweep()), instances=2).selected == [0, 3]
    assert load_scenario(write(tmp_path, sweep()), instances=[3, 1]).selected == [1, 3]
    error(tmp_path, sweep(), r"instances.select: indices \[7\] out of range", instances=[7])
    error(tmp_path, merged(), r"no instances section", instances=2)


def test_digest_tracks_what_changes_results(tmp_path):
    p = write(tmp_path, sweep())
    d0 = load_scenario(p).digest
    assert load_scenario(p, instances=2).digest == d0  # a selection reuses the same study's cells
    assert load_scenario(p, overrides=["chunk_size=7", "threads=2", "name=other"]).digest == d0
    assert load_scenario(p, n_runs=5).digest != d0
    assert load_scenario(p, overrides=["calibration.duration=50"]).digest != d0
    # a data file is hashed by content
    rng = np.random.default_rng(1)
    np.savez(tmp_path / "rec.npz", gyro=rng.normal(size=(2500, 3)), accel=rng.normal(size=(2500, 3)), freq=100.0)
    q = write(tmp_path, merged(truth={"static": "rec.npz"}), "r.yaml")
    d1 = load_scenario(q).digest
    np.savez(tmp_path / "rec.npz", gyro=rng.normal(size=(2500, 3)), accel=rng.normal(size=(2500, 3)), freq=100.0)
    assert load_scenario(q).digest != d1


def test_digest_does_not_depend_on_the_backend(tmp_path, monkeypatch):
    """One random generator with or without the compiled kernels, on every device: one digest."""
    import torchins.rng

    p = write(tmp_path, sweep())
    d0 = load_scenario(p).digest
    monkeypatch.setattr(torchins.rng, "native_library", lambda: None)
    assert load_scenario(p).digest == d0
    assert random_generator("cpu") == random_generator("cuda:0") == random_generator("mps") == "counter"


def test_a_folder_of_the_earlier_generator_is_refused_for_that_reason(tmp_path):
    import json

    from torchins.study.runner import run_study, study_description
    from torchins.study.store import STUDY_FORMAT

    sc = load_scenario(write(tmp_path, sweep()))
    out = tmp_path / "out"
    out.mkdir()
    old = dict(study_description(sc), format=STUDY_FORMAT, digest=sc.earlier_digests[0])
    (out / "study.json").write_text(json.dumps(old, default=str))
    with pytest.raises(TorchinsError, match=r"random generator of an earlier torchins version: the random generator "
                                            r"changed, not the configuration.*--overwrite"):
        run_study(sc, out, progress=False)


def test_overrides():
    d = apply_overrides({"a": {"b": 1}}, ["a.c=[1, 2]", "x.y.z=true", "a.b=3.5"], "f")
    assert d == {"a": {"b": 3.5, "c": [1, 2]}, "x": {"y": {"z": True}}}
    with pytest.raises(TorchinsError, match=r"f: override 'a.b.c=1': a.b is 3.5, not a mapping"):
        apply_overrides(d, ["a.b.c=1"], "f")
    with pytest.raises(TorchinsError, match="expected KEY.PATH=VALUE"):
        apply_overrides(d, ["n_runs"], "f")
    with pytest.raises(TorchinsError, match=r"f: override 'gnss=\{rate: 1, rate: 2\}': value .* is not valid YAML "
                                            r"\(key 'rate' given twice"):
        apply_overrides(d, ["gnss={rate: 1, rate: 2}"], "f")
    with pytest.raises(TorchinsError, match=r"value '\[\[1, 2\]' is not valid YAML \(expected ',' or '\]'"):
        apply_overrides(d, ["gnss.outages=[[1, 2]"], "f")


def test_builtin_quickstart_validates():
    assert "quickstart" in builtin_scenarios()
    sc = load_scenario("quickstart")
    assert not sc.is_sweep and list(sc.filters) == ["true model", "white noise only"]
    assert sc.cells() == [(0, "true model", None), (0, "white noise only", None)]
    assert sc.gnss.outages[0].start == 60.0
    # the README points users to configs/quickstart.yaml as the file `torchins run` runs
    root = pathlib.Path(__file__).resolve().parent.parent
    assert pathlib.Path(sc.source).resolve() == root / "configs" / "quickstart.yaml"


# ------------------------------------------------------------------------------------------ recording pools
def test_recording_pool_draws_each_run_from_one_recording():
    rng = np.random.default_rng(3)
    recs = [StaticNoise(rng.normal(size=(400, 3)) + k, rng.normal(size=(400, 3)) - k, 100.0, name=f"r{k}")
            for k in range(3)]
    pool = RecordingPool(recs)
    ids = list(range(12))
    which = pool.assignment(ids, seed=5)
    assert len(set(which)) > 1
    assert which == [derive_seed(5, "static-pool", "imu", i) % 3 for i in ids]  # the documented definition
    g, a = pool.open(ids, 5, 50).next(50)
    assert g.shape == (12, 50, 3) and a.shape == (12, 50, 3)
    for j, i in enumerate(ids):
        # brute force: the same run read from its recording alone
        gi, ai = recs[which[j]].open([i], 5, 50).next(50)
        torch.testing.assert_close(g[j], gi[0], rtol=0, atol=0)
        torch.testing.assert_close(a[j], ai[0], rtol=0, atol=0)
    # batch composition does not matter
    g2, _ = pool.open([7, 2], 5, 50).next(50)
    torch.testing.assert_close(g2, g[[7, 2]], rtol=0, atol=0)
    with pytest.raises(TorchinsError, match="different rates"):
        RecordingPool([recs[0], StaticNoise(np.zeros((400, 3)), np.zeros((400, 3)), 50.0)])


# ------------------------------------------------------------------------------------------ conventions
def test_conventions_preset_and_explicit_initial_keys(tmp_path):
    paper = load_scenario(write(tmp_path, sweep(conventions="paper")))
    assert (paper.truth_start, paper.sensor_p0) == ("zero", "zero")
    assert np.all(paper.initial.covariance() == 0)
    assert all(m.gyro.axes[0].terms[1].name == "AR1" for m in paper.truth_models)
    assert paper.noise[0].gyro.start == "zero"
    default = load_scenario(write(tmp_path, sweep()))
    assert (default.truth_start, default.sensor_p0, default.conventions) == ("stationary", "stationary", "realistic")
    mixed = load_scenario(write(tmp_path, sweep(conventions="paper", initial={"position": 2.0,
                                                                             "sensors": {"gyro": {"RW": 1e-12}}})))
    assert mixed.initial.position == 2.0 and mixed.initial.velocity == 0.0 and mixed.truth_start == "zero"
    assert mixed.sensor_p0 == {"gyro": {"RW": 1e-12}}
    assert paper.digest != default.digest
    error(tmp_path, sweep(conventions="authors"), r"conventions: .*expected one of")
    error(tmp_path, sweep(initial={"truth": "random"}), r"initial.truth: .*expected one of")
    error(tmp_path, sweep(initial={"sensors": {"gyro": {"AR1": -1}}}), r"initial.sensors.gyro.AR1: got -1")
    error(tmp_path, sweep(initial={"position": -1}), r"initial.position")


def test_calibration_variants_repeats_and_windows(tmp_path):
    cal = {"methods": ["gmwm", "avlr", {"method": "avlr", "name": "AVLR-long", "rule": "long"},
                       {"method": "avlr", "name": "AVLR-bias", "turn_on_bias": True}],
           "duration": 100, "repeats": 3, "gmwm": {"gyro": "WN + AR1", "accel": "WN"}, "avlr": {"rule": "short"}}
    sc = load_scenario(write(tmp_path, sweep(calibration=cal, outputs={"windows": {"converge": 30, "after": 20}})))
    assert list(sc.filters) == ["GMWM", "AVLR", "AVLR-long", "AVLR-bias", "true"]
    assert sc.filters["AVLR-long"].options["rule"] == "long" and sc.filters["AVLR"].options["rule"] == "short"
    assert sc.filters["AVLR-bias"].options["turn_on_bias"] and not sc.filters["AVLR"].options["turn_on_bias"]
    assert sc.outputs["pairs"][0] == ["AVLR", "GMWM"] and ["AVLR-bias", "GMWM"] in sc.outputs["pairs"]
    assert sc.outputs["windows"] == {"converge": 30.0, "after": 20.0}
    cells = sc.cells()
    assert len(cells) == 4 * (3 * 4 + 1)  # instances x (draws x calibrated filters + the fixed one)
    assert cells[:5] == [(0, "GMWM", 0), (0, "AVLR", 0), (0, "AVLR-long", 0), (0, "AVLR-bias", 0), (0, "GMWM", 1)]
    assert sc.cell_id(1, "AVLR-long", 2) == "i001-d02-AVLR-long" and sc.cell_id(1, "true") == "i001-true"
    seeds = {sc.calibration.seed_of(d) for d in range(3)}
    assert len(seeds) == 3 and sc.calibration.seed_of(0) == sc.calibration.seed
    bad = dict(cal, methods=["gmwm", {"method": "avlr", "name": "GMWM"}])
    error(tmp_path, sweep(calibration=bad), r"calibration.methods\[1\]: filter name 'GMWM' is given twice")
    bad = dict(cal, methods=[{"method": "alvr"}])
    error(tmp_path, sweep(calibration=bad), r"got method 'alvr' \(did you mean 'avlr'\?\)")
    bad = dict(cal, methods=[{"method": "avlr", "rule": "middle"}])
    error(tmp_path, sweep(calibration=bad), r"calibration.methods\[0\].rule: .*expected one of")
    error(tmp_path, sweep(calibration=dict(cal, repeats=0)), r"calibration.repeats")


def test_repeated_draws_of_a_real_recording_are_consecutive_windows(tmp_path, shared_data):
    from torchins.study import pipeline

    d = merged(truth={"gyro": "WN(sigma2=1e-6)", "accel": "WN(sigma2=1e-4)"},
               calibration={"methods": ["avlr"], "static": "adis16405_imu1", "duration": 1000, "repeats": 2})
    sc = load_scenario(write(tmp_path, d))
    assert sc.calibration.n_samples == 100_000
    a, b = pipeline.calibration_data(sc, 0, 0), pipeline.calibration_data(sc, 0, 1)
    rec = sc.calibration.static
    np.testing.assert_array_equal(a.x[0], rec.gyro[:100_000, 0].numpy())
    np.testing.assert_array_equal(b.x[0], rec.gyro[100_000:200_000, 0].numpy())
    error(tmp_path, dict(d, calibration=dict(d["calibration"], repeats=20)), r"20 draw\(s\) of 1000 s")


# ------------------------------------------------------------------------------------------ caches on objects
def test_a_scenario_cache_shares_flights_and_digests_and_nothing_is_shared_without_one(tmp_path):
    from torchins import generators
    from torchins.scenario import ScenarioCache

    generators.figure_eight(duration=20, freq=100).to_csv(tmp_path / "flight.csv")
    p = write(tmp_path, merged(trajectory={"file": "flight.csv", "smooth": False}))
    cache = ScenarioCache()
    a, b = load_scenario(p, cache=cache), load_scenario(p, cache=cache, n_runs=7)
    assert b.trajectory is a.trajectory and len(cache.digests) == 1
    c = load_scenario(p)  # no cache: read afresh, the same flight and the same study
    assert c.trajectory is not a.trajectory and torch.equal(c.trajectory.p, a.trajectory.p) and c.digest == a.digest
    # the file changes: the cache reads it again, and the study is another one
    generators.figure_eight(duration=20, freq=50).to_csv(tmp_path / "flight.csv")
    d = load_scenario(p, cache=cache)
    assert float(d.trajectory.freq) == 50.0 and d.digest != a.digest and len(cache.digests) == 2


def test_a_cell_runner_travels_empty_and_builds_the_study_where_it_runs(tmp_path):
    import pickle

    from torchins.study import Store
    from torchins.study.pipeline import CellRunner, CellTask

    sc = load_scenario(write(tmp_path, merged(n_runs=2)))
    task = CellTask(source=sc.source, config=sc.config, digest=sc.digest, instance=0, filter="wn", cell="wn",
                    out=str(tmp_path / "out"))
    runner = CellRunner(sc)
    assert runner.scenario(task) is sc
    sent = pickle.dumps(runner)
    assert len(sent) < 1000  # the study is not sent along: the worker builds it from the task
    clone = pickle.loads(sent)
    assert clone.scenario(task) is not sc and clone.scenario(task).digest == sc.digest
    meta = clone(task)
    assert meta["status"] == "ok" and Store(tmp_path / "out").finished("wn", sc.digest)
    stale = CellTask(**{**task.__dict__, "digest": "0" * 16})
    assert "its data files changed" in CellRunner()(stale)["error"]


def test_the_aiding_section_is_kept_as_given_and_is_part_of_the_study(tmp_path):
    aiding = {"nhc": {"sigma": 0.1}, "zupt": {"sigma": 0.01}}
    a = load_scenario(write(tmp_path, merged()))
    b = load_scenario(write(tmp_path, merged(aiding=aiding)))
    assert a.aiding is None and b.aiding == aiding and a.digest != b.digest
    error(tmp_path, merged(aiding=3), r"s.yaml: aiding: got 3: expected a mapping \{nhc: ")
    # the section builds its sources, which every cell's filter applies after the GNSS fixes
    assert a.measurements == () and [type(m).__name__ for m in b.measurements] == ["NonHolonomic", "ZeroVelocity"]
    assert b.measurements[0].sigmas() == (0.1, 0.1)
    error(tmp_path, merged(aiding={"nhc": {"sigma": -1}}), r"s.yaml: aiding.nhc: .*sigma")
