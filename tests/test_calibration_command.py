"""The calibrate command: files in, models (YAML, JSON) and figures out."""
from __future__ import annotations

import json
import re

import numpy as np
import pytest
import yaml
from test_calibration_gmwm import simulate

from torchins.calibration import calibrate_command
from torchins.calibration.command import load_recording
from torchins.errors import TorchinsError
from torchins.processes import SensorModel, Sum, parse_model


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    d = tmp_path_factory.mktemp("rec")
    g = parse_model("WN(sigma2=1e-6) + AR1(phi=0.999, sigma2=1e-10)")
    a = parse_model("WN(sigma2=1e-4) + RW(gamma2=1e-11)")
    T = 2**14
    gyro = simulate(g, 3, T, seed=1).T
    accel = simulate(a, 3, T, seed=2).T + np.array([0.0, 0.0, 9.81])
    np.savez(d / "static.npz", gyro=gyro, accel=accel, freq=100.0)
    np.savetxt(d / "static.csv", np.c_[np.arange(T) / 100.0, gyro[:, :2]], delimiter=",",
               header="t,gyro_x,gyro_y", comments="")
    np.save(d / "static.npy", gyro[:, 0])
    return d


def test_npz_both_methods(recording, tmp_path):
    summary = calibrate_command(recording / "static.npz", model="WN + AR1", method="both", out=tmp_path)
    lines = summary.splitlines()
    assert sum(": GMWM " in ln for ln in lines) == 6 and sum(": AVLR " in ln for ln in lines) == 6
    js = json.loads((tmp_path / "models.json").read_text())
    ym = yaml.safe_load((tmp_path / "models.yaml").read_text())
    assert js == ym
    gyro = SensorModel.from_dict(js["sensors"]["gyro"]["gmwm"]["model"])
    assert all(a.is_set and [t.name for t in a] == ["WN", "AR1"] for a in gyro.axes)
    assert abs(gyro.axes[0].terms[0].sigma2 / 1e-6 - 1) < 0.1
    assert [t.name for t in SensorModel.from_dict(js["sensors"]["accel"]["avlr"]["model"]).axes[0]] == ["WN", "RW"]
    for f in ("gyro_wv.png", "accel_wv.png", "gyro_av.png", "accel_av.png"):
        assert (tmp_path / f).stat().st_size > 10_000


def test_csv_npy_and_channel_choice(recording, tmp_path):
    sensors, f = load_recording(recording / "static.csv")
    assert f == pytest.approx(100.0) and sensors["gyro"][1] == ["gyro 0", "gyro 1"]
    out = calibrate_command(recording / "static.csv", model="WN + AR1", out=tmp_path, channels=["gyro 1"])
    # the default method is the CLI's: both fits, both figures
    assert out.splitlines()[0].startswith("gyro 1: GMWM") and "gyro 1: AVLR" in out
    assert (tmp_path / "gyro_wv.png").stat().st_size > 10_000 and (tmp_path / "gyro_av.png").stat().st_size > 10_000
    js = json.loads((tmp_path / "models.json").read_text())
    (only,) = js["sensors"]["gyro"]["gmwm"]["model"]["channels"]
    assert [t["type"] for t in Sum.from_dict(only).to_dict()["terms"]] == ["WN", "AR1"]
    out = calibrate_command(recording / "static.npy", freq=100.0, method="avlr", out=tmp_path)
    assert out.startswith("data: AVLR")


def test_bad_input(recording, tmp_path):
    with pytest.raises(TorchinsError, match="existing"):
        calibrate_command(tmp_path / "missing.npz", out=tmp_path)
    with pytest.raises(TorchinsError, match="freq"):
        calibrate_command(recording / "static.npy", out=tmp_path)
    with pytest.raises(TorchinsError, match="channels"):
        calibrate_command(recording / "static.npz", channels=["mag x"], out=tmp_path)
    with pytest.raises(TorchinsError, match="method"):
        calibrate_command(recording / "static.npz", method="psd", out=tmp_path)
    with pytest.raises(TorchinsError, match="process"):
        calibrate_command(recording / "static.npz", model="WN + FOO", out=tmp_path)
    (tmp_path / "x.txt").write_text("1\n2\n")
    with pytest.raises(TorchinsError, match=r"\.csv, \.npz, \.npy, \.mat file or a data-set name"):
        calibrate_command(tmp_path / "x.txt", out=tmp_path)


def test_default_method_is_the_cli_default():
    import inspect

    from torchins.cli import build_parser

    cli = build_parser().parse_args(["calibrate", "rec.npz"]).method
    assert inspect.signature(calibrate_command).parameters["method"].default == cli == "both"


def test_unreadable_recordings_are_named(recording, tmp_path):
    text = tmp_path / "notes.npz"
    text.write_text("gyro, accel\n1, 2\n")
    with pytest.raises(TorchinsError) as e:
        load_recording(text)
    assert str(e.value) == f"calibrate: {text}: cannot read as an .npz file (not a zip archive: it begins with b'gyro')"
    whole = (recording / "static.npz").read_bytes()
    cut = tmp_path / "cut.npz"
    cut.write_bytes(whole[: len(whole) // 3])
    with pytest.raises(TorchinsError, match=re.escape(f"calibrate: {cut}: cannot read as an .npz file (")):
        load_recording(cut)
    npy = tmp_path / "notes.npy"
    npy.write_text("1 2 3")
    with pytest.raises(TorchinsError, match=re.escape(f"calibrate: {npy}: cannot read as an .npy file (no .npy header")):
        load_recording(npy, freq=100.0)
    np.savez(tmp_path / "rates.npz", gyro=np.zeros((10, 3)), freq=[100.0, 200.0])
    with pytest.raises(TorchinsError, match=r"rates.npz: freq.shape = \(2,\): expected a scalar"):
        load_recording(tmp_path / "rates.npz")


def test_missing_rate_names_the_freq_option(recording, tmp_path):
    for path, why in ((recording / "static.npy", "an .npy file holds samples only (an .npz can store the rate"),
                      (_write_npz(tmp_path / "norate.npz", gyro=np.zeros((10, 3))), "the file has no scalar array freq")):
        with pytest.raises(TorchinsError) as e:
            load_recording(path)
        msg = str(e.value)
        assert msg.startswith(f"calibrate: {path}: no sampling rate: expected --freq (the freq argument in Python)")
        assert "the rate in Hz" in msg and why in msg and "None" not in msg


def _write_npz(path, **arrays):
    np.savez(path, **arrays)
    return path


def test_long_paths_are_shown_whole(tmp_path):
    from torchins.errors import describe

    deep = tmp_path.joinpath(*[f"folder-{i:02d}-of-a-long-tree" for i in range(8)], "recording.npz")
    with pytest.raises(TorchinsError) as e:
        calibrate_command(deep, out=tmp_path / "out")
    assert f"calibrate: data = {str(deep)!r}: expected" in str(e.value)
    assert describe(deep) == repr(str(deep))
    long = list(range(100))
    short = describe(long)
    assert len(short) == 60 and short.startswith("[0, 1, 2, ") and short.endswith(", 98, 99]") and "..." in short
    assert describe("line\n" * 40).endswith("line\\n'") and len(describe("line\n" * 40)) == 60
