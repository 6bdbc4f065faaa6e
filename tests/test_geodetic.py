"""WGS-84 geodetic coordinates to local NED, against published reference values, and trajectory CSV files in
geodetic or NED coordinates (angle units, origins, irregular time stamps)."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from torchins import generators, geodetic
from torchins.errors import TorchinsError
from torchins.trajectory_csv import read_trajectory_csv, write_geodetic_csv

DEG = math.pi / 180.0


def test_ecef_of_published_points_to_1_mm():
    # WGS-84 definition (NIMA TR8350.2, Table 3.1): a = 6378137 m, b = 6356752.3142 m
    np.testing.assert_allclose(geodetic.geodetic_to_ecef(0.0, 0.0, 0.0), [6378137.0, 0.0, 0.0], atol=1e-3)
    np.testing.assert_allclose(geodetic.geodetic_to_ecef(0.0, 90 * DEG, 0.0), [0.0, 6378137.0, 0.0], atol=1e-3)
    np.testing.assert_allclose(geodetic.geodetic_to_ecef(90 * DEG, 0.0, 0.0), [0.0, 0.0, 6356752.3142], atol=1e-3)
    # FFI n-vector documentation, Example 4 (Gade 2010, www.ffi.no/en/research/n-vector): latitude 1 deg,
    # longitude 2 deg, height 3 m (depth z = -3) on WGS-84 -> p_EB_E
    np.testing.assert_allclose(geodetic.geodetic_to_ecef(1 * DEG, 2 * DEG, 3.0),
                               [6373290.27721828, 222560.20067474, 110568.82718179], rtol=0, atol=1e-3)


def test_ned_of_published_points_to_1_mm():
    # FFI n-vector documentation, Example 1: A at (1 deg, 2 deg, depth 3 m), B at (4 deg, 5 deg, depth 6 m),
    # WGS-84: B - A in the NED frame of A = (331730.23478089, 332997.87498927, 17404.27136194) m
    ned = geodetic.geodetic_to_ned(4 * DEG, 5 * DEG, -6.0, origin=(1 * DEG, 2 * DEG, -3.0))
    np.testing.assert_allclose(ned, [331730.23478089, 332997.87498927, 17404.27136194], rtol=0, atol=1e-3)


def test_round_trips():
    rng = np.random.default_rng(3)
    lat = rng.uniform(-89.9, 89.9, 200) * DEG
    lon = rng.uniform(-180, 180, 200) * DEG
    h = rng.uniform(-500, 20_000, 200)
    lat2, lon2, h2 = geodetic.ecef_to_geodetic(geodetic.geodetic_to_ecef(lat, lon, h))
    np.testing.assert_allclose(lat2, lat, atol=1e-12)
    np.testing.assert_allclose(np.angle(np.exp(1j * (lon2 - lon))), 0, atol=1e-12)
    np.testing.assert_allclose(h2, h, atol=1e-6)
    # the NED axes are orthonormal, down is minus the ellipsoid normal
    C = geodetic.ecef_to_ned_matrix(lat, lon)
    np.testing.assert_allclose(C @ np.swapaxes(C, -1, -2), np.broadcast_to(np.eye(3), C.shape), atol=1e-15)
    normal = np.stack([np.cos(lat) * np.cos(lon), np.cos(lat) * np.sin(lon), np.sin(lat)], -1)
    np.testing.assert_allclose(C[:, 2], -normal, atol=1e-15)


@pytest.fixture(scope="module")
def flight():
    return generators.fixed_wing_survey(duration=60, freq=50)


ORIGIN = (46.52, 6.57, 420.0)  # deg, deg, m


def test_geodetic_csv_reads_back_the_ned_flight(tmp_path, flight):
    path = tmp_path / "flight.csv"
    write_geodetic_csv(path, flight, ORIGIN)
    # at the origin the flight was written from: the same positions and attitudes (17 digits of degrees)
    back = read_trajectory_csv(path, angles="deg", origin=list(ORIGIN))
    assert float((back.p - flight.p).abs().max()) < 1e-6 and float((back.R - flight.R).abs().max()) < 1e-12
    # default origin: the first sample
    first = read_trajectory_csv(path, angles="deg")
    assert float((first.p - (flight.p - flight.p[0])).abs().max()) < 1e-6
    # the local NED frames along an 800 m flight turn by up to ~1e-4 rad: the attitudes are rotated into the
    # origin's frame (reading them as if in it would be off by that angle)
    lat, lon, _ = geodetic.ned_to_geodetic(flight.p.numpy(), (ORIGIN[0] * DEG, ORIGIN[1] * DEG, ORIGIN[2]))
    turn = np.arccos(np.clip(np.einsum("tij,ij->t", geodetic.ecef_to_ned_matrix(lat, lon),
                                       geodetic.ecef_to_ned_matrix(ORIGIN[0] * DEG, ORIGIN[1] * DEG)) / 2 - 0.5, -1, 1))
    assert turn.max() > 2e-5


def test_degrees_read_as_radians_are_refused(tmp_path, flight):
    path = tmp_path / "flight.csv"
    write_geodetic_csv(path, flight, ORIGIN)
    with pytest.raises(TorchinsError, match=r"angles in degrees\? expected the unit given \(angles: deg\)"):
        read_trajectory_csv(path)
    # a NED file of a level flight with its heading in degrees: no pitch beyond 90, but absurd angular rates
    e = flight.euler.numpy() * [0.0, 0.0, 1.0]
    ned = tmp_path / "ned.csv"
    rows = np.column_stack([flight.t.numpy(), flight.p.numpy(), np.degrees(e)])
    np.savetxt(ned, rows, delimiter=",", header="t,north,east,down,roll,pitch,yaw", comments="", fmt="%.17g")
    with pytest.raises(TorchinsError, match=r"angular rate .* rad/s between rows .*: angles in degrees\?"):
        read_trajectory_csv(ned)
    ok = read_trajectory_csv(ned, angles="deg")
    torch.testing.assert_close(ok.euler, torch.from_numpy(e), atol=1e-12, rtol=0)
    # a study file naming it is refused when it is read, before any work, with the key
    import yaml

    from torchins.scenario import load_scenario

    (tmp_path / "s.yaml").write_text(yaml.safe_dump({"trajectory": {"file": "ned.csv"},
                                                     "truth": {"gyro": "WN(sigma2=1e-6)", "accel": "WN(sigma2=1e-4)"},
                                                     "filters": {"f": "truth"}}))
    with pytest.raises(TorchinsError, match=r"s.yaml: trajectory.file: .*ned.csv: angular rate .*angles in degrees\?"):
        load_scenario(tmp_path / "s.yaml")


def test_irregular_stamps_named_or_resampled(tmp_path, flight):
    path = tmp_path / "flight.csv"
    write_geodetic_csv(path, flight, ORIGIN)
    lines = path.read_text().splitlines()
    rows = [ln.split(",") for ln in lines[1:]]
    for k in (100, 101, 250):   # three stamps 3 ms late (a logger's jitter at 50 Hz)
        rows[k][0] = repr(float(rows[k][0]) + 0.003)
    path.write_text("\n".join([lines[0]] + [",".join(r) for r in rows]) + "\n")
    with pytest.raises(TorchinsError, match=r"irregular time stamps at rows 100, 101, 250 \(file lines 102, 103, 252\)"
                                            r".*resample: true \(or a rate in Hz\)"):
        read_trajectory_csv(path, angles="deg")
    back = read_trajectory_csv(path, angles="deg", origin=list(ORIGIN), resample=50)
    assert len(back) == len(flight) and back.freq == pytest.approx(50.0)
    # off the moved samples, the spline reproduces the smooth flight closely
    err = (back.p - flight.p).norm(dim=-1)
    assert float(err[:90].max()) < 1e-6 and float(err.max()) < 0.2


def test_scenario_takes_a_geodetic_flight_and_a_csv_recording(tmp_path, flight):
    from torchins.imu import GRAVITY
    from torchins.scenario import load_scenario

    write_geodetic_csv(tmp_path / "flight.csv", flight, ORIGIN)
    rng = np.random.default_rng(0)
    n = 4000
    gyro = 0.5 * rng.standard_normal((n, 3))                 # deg/s
    accel = 0.01 * rng.standard_normal((n, 3)) + [0, 0, 1]   # g
    np.savetxt(tmp_path / "static.csv", np.column_stack([np.arange(n) / 50.0, gyro, accel]), delimiter=",",
               header="time,wx,wy,wz,ax,ay,az", comments="", fmt="%.17g")
    rec = {"file": "static.csv", "columns": {"gyro": ["wx", "wy", "wz"], "accel": ["ax", "ay", "az"]},
           "units": {"gyro": "deg/s", "accel": "g"}}
    import yaml

    (tmp_path / "s.yaml").write_text(yaml.safe_dump({
        "trajectory": {"file": "flight.csv", "angles": "deg", "smooth": False},
        "truth": {"static": rec}, "calibration": {"methods": ["avlr"], "static": rec},
        "gnss": {"outages": [[20, 30]]}, "n_runs": 2}))
    sc = load_scenario(tmp_path / "s.yaml")
    assert float((sc.trajectory.p - (flight.p - flight.p[0])).abs().max()) < 1e-6
    np.testing.assert_allclose(sc.calibration.static.gyro.numpy(), np.radians(gyro), rtol=1e-14)
    np.testing.assert_allclose(sc.calibration.static.accel.numpy(), accel * GRAVITY, rtol=1e-14)
    assert sc.truth_text[0] == {"static": ["static"]}
    # the unit is part of what a study is: another unit, another digest
    data = yaml.safe_load((tmp_path / "s.yaml").read_text())
    data["calibration"]["static"]["units"]["gyro"] = "rad/s"
    (tmp_path / "s2.yaml").write_text(yaml.safe_dump(data))
    assert load_scenario(tmp_path / "s2.yaml").digest != sc.digest
    # a bad unit is named with its key
    data["calibration"]["static"]["units"]["gyro"] = "rpm"
    (tmp_path / "s3.yaml").write_text(yaml.safe_dump(data))
    with pytest.raises(TorchinsError, match=r"s3.yaml: truth.static.file: .*static.csv: units.gyro = 'rpm': expected rad/s, deg/s"):
        load_scenario(tmp_path / "s3.yaml")


def test_a_project_config_finds_its_data_from_any_folder(tmp_path, monkeypatch, flight):
    import yaml

    from torchins.scenario import load_scenario

    data = tmp_path / "shared" / "data" / "trajectories"
    data.mkdir(parents=True)
    flight.to_csv(data / "my_flight.csv")
    project = tmp_path / "project" / "configs"
    project.mkdir(parents=True)
    (project / "s.yaml").write_text(yaml.safe_dump({
        "trajectory": {"data": "my_flight", "smooth": False},
        "truth": {"gyro": "WN(sigma2=1e-6)", "accel": "WN(sigma2=1e-4)"}, "filters": {"f": "truth"}}))
    elsewhere = tmp_path / "a" / "b"
    elsewhere.mkdir(parents=True)
    monkeypatch.chdir(elsewhere)
    monkeypatch.delenv("TORCHINS_DATA", raising=False)
    sc = load_scenario(project / "s.yaml")
    assert len(sc.trajectory) == len(flight)
