"""Static recordings as users have them: CSV with units and a column mapping, .npz, .mat, data-set names; and the
checks of shapes, dtypes, time stamps and rates that keep a wrong file from being calibrated silently."""
from __future__ import annotations

import math
import re

import numpy as np
import pytest

from torchins.calibration.command import load_recording
from torchins.errors import TorchinsError
from torchins.imu import GRAVITY
from torchins.recordings import read_recording

N = 512
FREQ = 100.0


def _samples(seed=0):
    rng = np.random.default_rng(seed)
    gyro = 0.01 * rng.standard_normal((N, 3))                       # rad/s
    accel = 0.02 * rng.standard_normal((N, 3)) + [0.0, 0.0, GRAVITY]  # m/s^2
    return gyro, accel


def _csv(path, t, cols: dict, fmt="%.17g"):
    names = ["t"] + [c for c in cols]
    data = np.column_stack([t] + [cols[c] for c in cols])
    np.savetxt(path, data, delimiter=",", header=",".join(names), comments="", fmt=fmt)
    return path


def _imu_csv(path, t, gyro, accel):
    cols = {f"gyro_{a}": gyro[:, i] for i, a in enumerate("xyz")}
    cols.update({f"accel_{a}": accel[:, i] for i, a in enumerate("xyz")})
    return _csv(path, t, cols)


def test_csv_in_deg_s_and_g_with_a_column_mapping(tmp_path):
    gyro, accel = _samples()
    t = np.arange(N) / FREQ
    # a logger's own names and units: deg/s and g
    p = _csv(tmp_path / "log.csv", t, {"wx": np.degrees(gyro[:, 0]), "wy": np.degrees(gyro[:, 1]),
                                        "wz": np.degrees(gyro[:, 2]), "fx": accel[:, 0] / GRAVITY,
                                        "fy": accel[:, 1] / GRAVITY, "fz": accel[:, 2] / GRAVITY})
    rec = read_recording(p, columns={"gyro": ["wx", "wy", "wz"], "accel": ["fx", "fy", "fz"]},
                         units={"gyro": "deg/s", "accel": "g"})
    assert rec.freq == pytest.approx(FREQ, rel=1e-12)
    np.testing.assert_allclose(rec.sensors["gyro"], gyro, rtol=1e-14, atol=1e-17)
    np.testing.assert_allclose(rec.sensors["accel"], accel, rtol=1e-14)
    # deg/h and mg, the other datasheet units
    p2 = _csv(tmp_path / "dh.csv", t, {"gyro_x": np.degrees(gyro[:, 0]) * 3600.0, "accel_x": accel[:, 0] / GRAVITY * 1e3})
    rec2 = read_recording(p2, units={"gyro": "deg/h", "accel": "mg"})
    np.testing.assert_allclose(rec2.sensors["gyro"][:, 0], gyro[:, 0], rtol=1e-13)
    np.testing.assert_allclose(rec2.sensors["accel"][:, 0], accel[:, 0], rtol=1e-13)
    with pytest.raises(TorchinsError, match=r"units.gyro = 'g': expected rad/s, deg/s, deg/h or rad/h"):
        read_recording(p, columns={"gyro": ["wx", "wy", "wz"]}, units={"gyro": "g"})
    with pytest.raises(TorchinsError, match=r"columns.gyro = \['omega'\]: expected columns of the header"):
        read_recording(p, columns={"gyro": ["omega"]})


def test_an_accelerometer_in_g_declared_in_m_s2_is_refused(tmp_path):
    gyro, accel = _samples()
    p = _imu_csv(tmp_path / "g.csv", np.arange(N) / FREQ, gyro, accel / GRAVITY)
    with pytest.raises(TorchinsError, match=r"accel mean norm 0.9999: .* accel in g\? expected the unit given"):
        read_recording(p)
    assert read_recording(p, units={"accel": "g"}).sensors["accel"][:, 2].mean() == pytest.approx(GRAVITY, rel=1e-2)


def test_constant_and_duplicate_times_name_their_rows(tmp_path):
    gyro, accel = _samples()
    p = _imu_csv(tmp_path / "const.csv", np.zeros(N), gyro, accel)
    with pytest.raises(TorchinsError, match=r"time at rows 1, 2, 3, 4, 5 and 506 more \(file lines 3, 4, 5, 6, 7\) "
                                            r"not increasing \(t\[1\] = 0.0 repeats t\[0\] = 0.0"):
        load_recording(p)
    t = np.arange(N) / FREQ
    t[100] = t[99]
    p = _imu_csv(tmp_path / "dup.csv", t, gyro, accel)
    with pytest.raises(TorchinsError, match=r"time at row 100 \(file lines 102\) not increasing"):
        load_recording(p)


def test_out_of_order_times_are_refused(tmp_path):
    gyro, accel = _samples()
    t = np.arange(N) / FREQ
    t[[200, 201]] = t[[201, 200]]
    with pytest.raises(TorchinsError, match=r"time at row 201 .* goes back from .*expected strictly increasing"):
        load_recording(_imu_csv(tmp_path / "swap.csv", t, gyro, accel))


def test_jittered_times_are_refused_not_read_as_another_rate(tmp_path):
    gyro, accel = _samples()
    # 100 Hz on average, steps alternating 6 ms and 14 ms: the median step alone reads 166.67 Hz
    t = np.cumsum(np.r_[0.0, np.tile([0.006, 0.014], N // 2)[: N - 1]])
    p = _imu_csv(tmp_path / "jitter.csv", t, gyro, accel)
    with pytest.raises(TorchinsError, match=r"irregular time stamps at rows .*expected regular sampling"):
        load_recording(p)
    # the rate given: the samples are taken as regular at that rate (the stamps must still increase)
    _, f = load_recording(p, freq=100.0)
    assert f == 100.0
    # a gap of one sample is irregular too
    gap = np.r_[np.arange(300), np.arange(301, N + 1)] / FREQ
    with pytest.raises(TorchinsError, match=r"irregular time stamps at row"):
        load_recording(_imu_csv(tmp_path / "gap.csv", gap, gyro, accel))


def test_times_in_ms_need_their_unit(tmp_path):
    gyro, accel = _samples()
    p = _imu_csv(tmp_path / "ms.csv", np.arange(N) * 10.0, gyro, accel)
    with pytest.raises(TorchinsError, match=r"a rate of 0.1 Hz if they are in s: time stamps in ms\?"):
        load_recording(p)
    _, f = load_recording(p, time_unit="ms")
    assert f == pytest.approx(100.0, rel=1e-12)


def test_a_short_row_names_its_line(tmp_path):
    gyro, accel = _samples()
    p = _imu_csv(tmp_path / "short.csv", np.arange(N) / FREQ, gyro, accel)
    lines = p.read_text().splitlines()
    lines[10] = ",".join(lines[10].split(",")[:4])
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(TorchinsError, match=r"line 11 = .*expected 7 comma-separated fields \(found 4"):
        load_recording(p)


@pytest.mark.parametrize("array, message", [
    (np.zeros((N, 3, 2)), r"gyro.shape = \(512, 3, 2\): expected \(N,\) or \(N, channels\): at most 2 dimensions"),
    (np.zeros((N, 3), dtype=bool), r"gyro.dtype = 'bool': expected numeric samples"),
    (np.zeros((N, 3), dtype=complex), r"gyro.dtype = 'complex128': expected real samples"),
    (np.zeros((3, N)), r"gyro.shape = \(3, 512\): expected \(N, channels\) with the samples along the first axis"),
])
def test_npz_arrays_are_checked_not_dropped_or_cast(tmp_path, array, message):
    _, accel = _samples()
    np.savez(tmp_path / "r.npz", gyro=array, accel=accel, freq=FREQ)
    with pytest.raises(TorchinsError, match=message):
        load_recording(tmp_path / "r.npz")


def test_npz_with_integer_counts_and_times(tmp_path):
    gyro, accel = _samples()
    counts = np.round(gyro * 1e4).astype(np.int16)
    np.savez(tmp_path / "c.npz", gyro=counts, accel=accel, time=np.arange(N) / 200.0, note=np.array("bench log"))
    sensors, f = load_recording(tmp_path / "c.npz")
    assert f == pytest.approx(200.0, rel=1e-12) and set(sensors) == {"gyro", "accel"}
    np.testing.assert_array_equal(sensors["gyro"][0].T, counts.astype(np.float64))


def test_matlab_files(tmp_path):
    from scipy.io import savemat

    gyro, accel = _samples()
    savemat(tmp_path / "r.mat", {"w": np.degrees(gyro), "f": accel, "fs": FREQ})
    rec = read_recording(tmp_path / "r.mat", columns={"gyro": "w", "accel": "f"}, units={"gyro": "deg/s"})
    assert rec.freq == FREQ
    np.testing.assert_allclose(rec.sensors["gyro"], gyro, rtol=1e-14, atol=1e-18)
    np.testing.assert_array_equal(rec.sensors["accel"], accel)
    # MATLAB's -v7.3 files are HDF5; without h5py the message says how to re-save them
    fake = tmp_path / "v73.mat"
    fake.write_bytes(b"MATLAB 7.3 MAT-file, Platform: GLNXA64, Created on: Mon Jan  1 00:00:00 2024 HDF5 schema 1.00 ."
                     .ljust(512, b" ") + b"\x89HDF\r\n\x1a\n" + bytes(64))
    try:
        import h5py  # noqa: F401
    except ImportError:
        with pytest.raises(TorchinsError, match=r"v7.3 \(HDF5\) file, which needs h5py: expected a v7 file "
                                                r"\(in MATLAB: save\(name, ..., '-v7'\)\)"):
            read_recording(fake)
    (tmp_path / "bad.mat").write_text("not a mat file")
    with pytest.raises(TorchinsError, match=r"bad.mat: cannot read as a MATLAB .mat file"):
        read_recording(tmp_path / "bad.mat")


def test_data_set_names(shared_data):
    rec = read_recording("adis16405_imu1")
    assert rec.name == "adis16405_imu1" and rec.freq == 100.0 and rec.sensors["gyro"].shape == (1_000_000, 3)
    with pytest.raises(TorchinsError, match=r"data = 'adis16405_imu9': expected an existing file or a data set of .*"
                                            r"adis16405_imu1, "):
        read_recording("adis16405_imu9")


def test_recording_too_short(tmp_path):
    np.savez(tmp_path / "s.npz", gyro=np.zeros((10, 3)), freq=FREQ)
    with pytest.raises(TorchinsError, match=r"samples = 10: expected at least 64 samples"):
        read_recording(tmp_path / "s.npz")
    assert math.isfinite(FREQ)


@pytest.mark.parametrize("args, message", [
    (["--units", "gyro=rpm"], r"units.gyro = 'rpm': expected rad/s, deg/s, deg/h or rad/h"),
    (["--columns", "gyro"], r"--columns 'gyro': expected SENSOR=VALUE, e.g. --columns gyro=wx,wy,wz"),
    (["--max-tau-c", "-3"], r"--max-tau-c = '-3': expected a time in s > 0, 'recording' or 'none'"),
    (["--columns", "gyro=a,b"], r"columns.gyro = \['a', 'b'\]: expected columns of the header"),
])
def test_cli_recording_options_are_one_line_errors_before_any_work(tmp_path, capsys, args, message):
    from torchins.cli import main

    gyro, accel = _samples()
    p = _imu_csv(tmp_path / "r.csv", np.arange(N) / FREQ, gyro, accel)
    assert main(["calibrate", str(p), "--out", str(tmp_path / "out"), *args]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("torchins: error: ") and re.search(message, err), err
    assert not (tmp_path / "out").exists()
