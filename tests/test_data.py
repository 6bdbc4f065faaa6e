"""Data loaders: folder discovery, static recordings, trajectories, published WV/AV curves."""
from __future__ import annotations

import json
import re

import numpy as np
import pytest
import torch

from torchins import data, files
from torchins.errors import TorchinsError
from torchins.imu import GRAVITY

SENSORS = ("kvh1750", "navchip", "ln200", "imar")


def test_data_dir_honours_the_environment(tmp_path, monkeypatch):
    monkeypatch.setenv("TORCHINS_DATA", str(tmp_path))
    assert data.data_dir() == tmp_path
    monkeypatch.setenv("TORCHINS_DATA", str(tmp_path / "absent"))
    with pytest.raises(TorchinsError, match=r"\$TORCHINS_DATA = .*absent.*: expected an existing directory"):
        data.data_dir()


def test_data_dir_finds_the_shared_folder(shared_data, monkeypatch):
    monkeypatch.delenv("TORCHINS_DATA", raising=False)
    assert data.data_dir().resolve() == shared_data.resolve()


# ------------------------------------------------------------------------------------------ static
def test_load_static_by_name_and_path(shared_data):
    rec = data.load_static("adis16405_imu1")
    assert rec.name == "adis16405_imu1" and rec.freq == 100.0 and len(rec) == 1_000_000
    assert rec.gyro.shape == (1_000_000, 3) and rec.accel.shape == (1_000_000, 3)
    assert rec.gyro.dtype == torch.float64 and rec.duration == pytest.approx(10_000.0)
    # a static sensor measures ~1 g of specific force and a small mean rate
    assert abs(float(rec.accel.mean(0).norm()) - GRAVITY) < 0.3
    assert float(rec.gyro.mean(0).abs().max()) < 0.01
    same = data.load_static(shared_data / "static" / "adis16405_imu1.npz")
    assert torch.equal(same.gyro, rec.gyro)


def _npz(tmp_path, **arrays):
    path = tmp_path / "rec.npz"
    np.savez(path, **arrays)
    return path


def test_load_static_errors(tmp_path, shared_data):
    good = {"gyro": np.zeros((10, 3)), "accel": np.zeros((10, 3)), "freq": 100.0}
    cases = [
        ({k: v for k, v in good.items() if k != "freq"}, r"freq = 'missing': expected arrays gyro, accel, freq"),
        ({**good, "gyro": np.zeros((10, 2))}, r"gyro.shape = \(10, 2\): expected \(N, 3\)"),
        ({**good, "accel": np.zeros((9, 3))}, r"accel.shape = \(9, 3\): expected the gyro shape"),
        ({**good, "freq": -1.0}, r"freq = -1.0: expected one sampling frequency"),
        ({**good, "accel": np.full((10, 3), np.nan)}, r"accel\[0, 0\] = nan: expected a finite number"),
    ]
    for arrays, pattern in cases:
        path = _npz(tmp_path, **arrays)
        with pytest.raises(TorchinsError, match=re.escape(str(path)) + ": " + pattern):
            data.load_static(path)
    with pytest.raises(TorchinsError, match=r"load_static: name = 'adis_imu9': expected an existing file or one of "
                                            r"adis16405_imu1, "):
        data.load_static("adis_imu9")
    with pytest.raises(TorchinsError, match=r"load_static: path = '.*absent.npz': expected an existing file"):
        data.load_static(tmp_path / "absent.npz")


def _damaged(tmp_path) -> dict:
    """{fault: path} of files named .npz that are not readable archives."""
    np.savez(tmp_path / "whole.npz", gyro=np.zeros((10, 3)), accel=np.zeros((10, 3)), freq=100.0)
    whole = (tmp_path / "whole.npz").read_bytes()
    contents = {"text": b"not a zip", "empty": b"", "truncated": whole[: len(whole) // 2]}
    paths = {}
    for fault, content in contents.items():
        paths[fault] = tmp_path / f"{fault}.npz"
        paths[fault].write_bytes(content)
    paths["objects"] = tmp_path / "objects.npz"
    np.savez(paths["objects"], gyro=np.array([{}], dtype=object))
    return paths


def test_damaged_npz_is_named_with_the_reason(tmp_path):
    paths = _damaged(tmp_path)
    reasons = {"text": "not a zip archive: it begins with b'not '", "empty": "the file is empty",
               "truncated": "File is not a zip file", "objects": "Object arrays cannot be loaded"}
    for fault, path in paths.items():
        with pytest.raises(TorchinsError) as e:
            data.load_static(path)
        assert str(e.value).startswith(f"load_static: {path}: cannot read as an .npz file (")
        assert reasons[fault] in str(e.value) and "pickled" not in str(e.value)
        with pytest.raises(TorchinsError, match=re.escape(f"where: {path}: cannot read as an .npz file")):
            files.read_npz(path, "where")
    npy = tmp_path / "text.npy"
    npy.write_text("1 2 3")
    with pytest.raises(TorchinsError, match=re.escape(f"w: {npy}: cannot read as an .npy file (no .npy header")):
        files.read_npy(npy, "w")
    np.save(npy, np.arange(4.0))
    assert files.read_npy(npy, "w").tolist() == [0.0, 1.0, 2.0, 3.0]
    assert sorted(files.read_npz(tmp_path / "whole.npz", "w")) == ["accel", "freq", "gyro"]


# ------------------------------------------------------------------------------------------ trajectories
def test_load_trajectory_variants(shared_data):
    raw = data.load_trajectory("uav_segment_60s")
    assert len(raw) == 6000 and raw.name == "uav_segment_60s"
    smooth = data.load_trajectory("uav_segment_60s", smooth=True)
    custom = data.load_trajectory("uav_segment_60s.csv", smooth={"cutoff": 1.0, "attitude_cutoff": None})
    assert torch.equal(custom.R, raw.R) and not torch.equal(smooth.p, raw.p)
    assert float((smooth.p - raw.p).abs().max()) < 0.5
    with pytest.raises(TorchinsError, match=r"load_trajectory: smooth = 'yes'"):
        data.load_trajectory("uav_segment_60s", smooth="yes")
    with pytest.raises(TorchinsError, match=r"load_trajectory: name = 'nope'"):
        data.load_trajectory("nope")


# ------------------------------------------------------------------------------------------ variances
@pytest.mark.parametrize("sensor", SENSORS)
def test_load_variances_matches_the_json(shared_data, sensor):
    for kind in ("wv", "av"):
        path = shared_data / "variances" / f"{sensor}_{kind}.json"
        raw = json.loads(path.read_text())
        got = data.load_variances(sensor, kind)
        names = tuple(raw["channels"])
        assert got.channels == names and got.kind == kind and got.freq == raw["freq"] and got.n == raw["n"]
        C, J = got.variance.shape
        assert C == len(names) and got.s.shape == (C, J) == got.ci_low.shape == got.ci_high.shape
        ch = raw["channels"][names[-1]]
        if kind == "wv":
            assert np.array_equal(got.s[-1].numpy(), np.asarray(ch["scales"]).reshape(-1))
            assert np.array_equal(got.variance[-1].numpy(), np.asarray(ch["variance"]))
        else:
            # the file's bounds are on the Allan deviation adev = sqrt(allan); squared they bound the variance
            assert np.allclose(np.sqrt(got.variance[-1].numpy()), ch["adev"], rtol=1e-9)
            assert np.allclose(got.ci_high[-1].numpy(), np.square(ch["uci"]), rtol=1e-12)
        # the first scale is two samples; scales double
        assert float(got.s[0, 0]) == pytest.approx(2 / raw["freq"])
        assert torch.allclose(got.s[:, 1:] / got.s[:, :-1], torch.full((C, J - 1), 2.0))
        assert bool(((got.ci_low <= got.variance) & (got.variance <= got.ci_high)).all())
        assert got.channel(names[0]) == 0
        assert data.load_variances(path, kind).variance.equal(got.variance)


def test_load_variances_errors(tmp_path, shared_data):
    src = json.loads((shared_data / "variances" / "kvh1750_wv.json").read_text())

    def write(doc):
        path = tmp_path / "x_wv.json"
        path.write_text(json.dumps(doc))
        return path

    no_freq = {k: v for k, v in src.items() if k != "freq"}
    path = write(no_freq)
    with pytest.raises(TorchinsError, match=re.escape(str(path)) + r": freq = 'missing': expected top-level"):
        data.load_variances(path)
    doc = json.loads(json.dumps(src))
    del doc["channels"]["Gyro. Y"]["ci_low"]
    path = write(doc)
    with pytest.raises(TorchinsError, match=re.escape(str(path)) + r": channels\['Gyro. Y'\].ci_low = 'missing'"):
        data.load_variances(path)
    doc = json.loads(json.dumps(src))
    doc["channels"]["Accel. X"]["variance"] = doc["channels"]["Accel. X"]["variance"][:-1]
    path = write(doc)
    with pytest.raises(TorchinsError, match=r"channels\['Accel. X'\] lengths = \[18, 17, 18, 18\]"):
        data.load_variances(path)
    path.write_text("{not json")
    with pytest.raises(TorchinsError, match=re.escape(str(path)) + ": cannot read as JSON"):
        data.load_variances(path)
    with pytest.raises(TorchinsError, match=r"load_variances: kind = 'psd'"):
        data.load_variances("kvh1750", kind="psd")
    with pytest.raises(TorchinsError, match=r"channel = 'Mag. X': expected 'Gyro. X', 'Gyro. Y', .* or 'Accel. Z'$"):
        data.load_variances("kvh1750").channel("Mag. X")
