"""Calibrator plug-ins: resolution by name, module path or callable; validation of what they return; each
failure mode reported as one TorchinsError naming the calibrator; the built-in gmwm, avlr and mle."""
from __future__ import annotations

import sys
import textwrap

import numpy as np
import pytest

from torchins.calibration import (
    Recording,
    calibrators,
    register_calibrator,
    resolve_calibrator,
    run_calibrator,
)
from torchins.errors import TorchinsError
from torchins.processes import AR1, RW, WN, SensorModel, Sum, parse_model
from torchins.statespace import ImuModel

PLUG = sys.modules["torchins.calibration.plugins"]
TRUE = ImuModel(gyro="WN(sigma2=1e-6) + AR1(phi=0.99, sigma2=1e-9)", accel="WN(sigma2=1e-4) + RW(gamma2=1e-10)")


@pytest.fixture(scope="module")
def recording() -> Recording:
    """Six channels, 2^14 samples at 100 Hz, gravity on accel z."""
    T = 2**14
    x = np.concatenate([TRUE.gyro.sample(1, T, seed=1, tag="g")[0], TRUE.accel.sample(1, T, seed=1, tag="a")[0]], 1)
    x[:, 5] += 9.81
    return Recording(x, 100.0)


@pytest.fixture
def registry(monkeypatch):
    """A private copy of the registry, restored after the test."""
    monkeypatch.setattr(PLUG, "_REGISTRY", dict(PLUG._REGISTRY))


def test_builtins_registered_and_return_imu_models(recording):
    assert {"gmwm", "avlr", "mle"} <= set(calibrators())
    structures = {"gyro": "WN + AR1", "accel": "WN + RW"}
    for method, options in (("gmwm", dict(structures, n_starts=20)), ("avlr", {}),
                            ("mle", dict(structures, n_starts=20, n_polish=2))):
        out = run_calibrator(method, recording, options)
        model = out.imu_model
        assert isinstance(model, ImuModel) and out.name == method
        assert out.diagnostics["method"] == method
        for m in model.channels():
            assert m.is_set
    # the accelerometer white noise is identified by every method within 10%
        assert float(model.accel.axes[0].terms[0].sigma2) == pytest.approx(1e-4, rel=0.1)


def test_callable_and_module_path(recording, tmp_path, monkeypatch):
    def datasheet(rec, n=1e-3):
        return [Sum([WN(sigma2=n**2 * rec.freq)])] * len(rec.channels), {"source": "datasheet"}

    out = run_calibrator(datasheet, recording, {"n": 2e-3})
    assert out.models[0] == Sum([WN(sigma2=4e-6 * 100.0)]) and out.diagnostics == {"source": "datasheet"}
    (tmp_path / "my_cal.py").write_text(textwrap.dedent("""
        from torchins.processes import WN, SensorModel
        def fit(rec, level=1.0):
            return SensorModel(WN(sigma2=level))
    """))
    monkeypatch.syspath_prepend(str(tmp_path))
    three = Recording(recording.samples[:, :3], 100.0, ["gyro.x", "gyro.y", "gyro.z"])
    out = run_calibrator("my_cal:fit", three, {"level": 3.0})
    assert [float(m.terms[0].sigma2) for m in out.models] == [3.0] * 3
    assert resolve_calibrator("my_cal:fit").__name__ == "fit"


def test_register(registry, recording):
    register_calibrator("zero_wn", lambda rec: [Sum([WN(sigma2=1.0)])] * 6)
    assert "zero_wn" in calibrators()
    assert run_calibrator("zero_wn", recording).imu_model.gyro.axes[0] == Sum([WN(sigma2=1.0)])
    with pytest.raises(TorchinsError, match="a new name"):
        register_calibrator("zero_wn", lambda rec: None)
    register_calibrator("zero_wn", lambda rec: [Sum([WN(sigma2=2.0)])] * 6, replace=True)
    with pytest.raises(TorchinsError, match="name"):
        register_calibrator("bad:name", lambda rec: None)
    with pytest.raises(TorchinsError, match="callable"):
        register_calibrator("x", 3)


@pytest.mark.parametrize("spec, msg", [
    ("no_such_module_xyz:fit", "cannot import module 'no_such_module_xyz'.*ModuleNotFoundError"),
    ("torchins.processes:no_such_fn", "has no attribute 'no_such_fn'"),
    ("torchins.processes:PROCESS_TYPES", "is a dict: expected a callable"),
    ("nonexistent", "expected a registered name"),
    ("mod:", "package.module:function"),
])
def test_resolution_failures(spec, msg, recording):
    with pytest.raises(TorchinsError, match=msg):
        run_calibrator(spec, recording)


def test_import_error_inside_module(tmp_path, monkeypatch, recording):
    (tmp_path / "broken_cal.py").write_text("import numpy\nraise RuntimeError('half-written plug-in')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(TorchinsError, match="'broken_cal:fit': cannot import.*RuntimeError: half-written"):
        run_calibrator("broken_cal:fit", recording)


def test_exception_inside(recording):
    def buggy(rec):
        return 1 / 0

    with pytest.raises(TorchinsError, match="calibrator 'test_exception_inside.<locals>.buggy' raised "
                       "ZeroDivisionError"):
        run_calibrator(buggy, recording)
    # an option the calibrator does not take is a TypeError inside it, reported the same way
    with pytest.raises(TorchinsError, match="calibrator 'gmwm'.*unexpected keyword"):
        run_calibrator("gmwm", recording, {"model": "WN", "no_such_option": 1})
    # the built-ins' own bad-input messages keep the calibrator's name
    with pytest.raises(TorchinsError, match="calibrator 'mle': mle: options.*model, or accel or gyro"):
        run_calibrator("mle", recording, {})


@pytest.mark.parametrize("ret, msg", [
    (None, "returned a NoneType"),
    ("WN + AR1", "returned a str"),
    ({"gyro": "WN"}, "returned a dict"),
    ((SensorModel("WN(sigma2=1.0)"), ["not a dict"]), "second item is a list, not a diagnostics dict"),
    ([Sum([WN(sigma2=1.0)])] * 5, "5 channel models for a recording of 6 channels"),
    ([Sum([WN(sigma2=1.0)])] * 5 + [Sum([WN(sigma2=1.0), AR1()])], "channel accel.z: .*unset parameters"),
    ([Sum([])] * 6, "channel gyro.x: empty model"),
    (([Sum([RW(gamma2=1.0)])] * 6, {"x": object()}), "diagnostics are not JSON-serialisable"),
])
def test_invalid_returns(ret, msg, recording):
    with pytest.raises(TorchinsError, match=msg):
        run_calibrator(lambda rec: ret, recording)


def test_bad_recording_and_options(recording):
    with pytest.raises(TorchinsError, match="samples.shape"):
        Recording(np.zeros(10), 100.0)
    with pytest.raises(TorchinsError, match="freq"):
        Recording(np.zeros((10, 6)), -1.0)
    with pytest.raises(TorchinsError, match="channels"):
        Recording(np.zeros((10, 2)), 1.0)
    with pytest.raises(TorchinsError, match="non-finite"):
        Recording(np.full((10, 6), np.nan), 1.0)
    with pytest.raises(TorchinsError, match="options"):
        run_calibrator("gmwm", recording, ["WN"])
    with pytest.raises(TorchinsError, match="a Recording"):
        run_calibrator("gmwm", recording.samples)


def test_per_channel_and_per_sensor_models(recording):
    rec = recording
    opts = {"gyro": ["WN", "WN + AR1", "WN"], "accel": SensorModel("WN + RW")}
    assert [str(m) for m in PLUG.channel_options(rec, dict(opts), "x")] == \
        ["WN", "WN + AR1", "WN"] + [repr(parse_model("WN + RW"))] * 3
    with pytest.raises(TorchinsError, match="either model or per-sensor"):
        PLUG.channel_options(rec, {"model": "WN", "gyro": "WN"}, "x")
    with pytest.raises(TorchinsError, match="one per gyro channel"):
        PLUG.channel_options(rec, {"gyro": ["WN", "WN"], "accel": "WN"}, "x")
