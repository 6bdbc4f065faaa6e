"""Trajectory construction, validation, I/O, resampling and smoothing (incl. the real UAV flight)."""
from __future__ import annotations

import math
import re

import numpy as np
import pytest
import torch

from torchins import generators, so3
from torchins.errors import TorchinsError
from torchins.trajectory import TIME_TOL, Trajectory, _spline_smooth

HEADER = "t,north,east,down,roll,pitch,yaw"


def _write(tmp_path, text, name="traj.csv"):
    path = tmp_path / name
    path.write_text(text)
    return path


def _good_lines(n=5):
    return [f"{0.01 * k:.2f},{k},{2 * k},{-k},0.1,0.2,{0.01 * k}" for k in range(n)]


def _rot_err(A, B):
    return so3.log(A.transpose(-1, -2) @ B).norm(dim=-1)


# ------------------------------------------------------------------------------------------ reading files
def test_shared_flight_reads_with_its_columns(shared_data):
    path = shared_data / "trajectories" / "uav_flight_600s.csv"
    traj = Trajectory.from_csv(path)
    raw = np.loadtxt(path, delimiter=",", skiprows=1)
    assert len(traj) == 60000 and traj.name == "uav_flight_600s"
    assert traj.dt == pytest.approx(0.01, rel=1e-12) and traj.freq == pytest.approx(100.0, rel=1e-12)
    assert traj.duration == pytest.approx(599.99, abs=1e-9)
    assert torch.equal(traj.p, torch.from_numpy(raw[:, 1:4]))
    # yaw in the file is unwrapped (reaches -12 rad); the euler property must give it back
    assert float((traj.euler - torch.from_numpy(raw[:, 4:7])).abs().max()) < 1e-12
    assert float(so3.orthonormality_error(traj.R).max()) < 1e-14
    assert traj.velocity.shape == (59999, 3)


@pytest.mark.parametrize("attitude", ["euler", "quat"])
def test_csv_round_trip_both_headers(tmp_path, attitude):
    traj = generators.figure_eight(duration=20.0, freq=50.0)
    path = tmp_path / f"fig8_{attitude}.csv"
    traj.to_csv(path, attitude=attitude)
    assert path.read_text().splitlines()[0] == ",".join(
        ["t", "north", "east", "down"] + (["roll", "pitch", "yaw"] if attitude == "euler" else ["qw", "qx", "qy", "qz"]))
    back = Trajectory.from_csv(path)
    assert torch.equal(back.t, traj.t) and torch.equal(back.p, traj.p)
    assert float(_rot_err(back.R, traj.R).max()) < 1e-14


def test_columns_in_any_order(tmp_path):
    lines = ["yaw,pitch,roll,down,east,north,t"] + [",".join(reversed(ln.split(","))) for ln in _good_lines()]
    traj = Trajectory.from_csv(_write(tmp_path, "\n".join(lines)))
    assert torch.allclose(traj.p[:, 0], torch.arange(5.0)) and torch.allclose(traj.euler[:, 2], 0.01 * torch.arange(5.0))


# ------------------------------------------------------------------------------------------ bad inputs
BAD_FILES = {
    "empty": ("", r"file is empty"),
    "header_only": (HEADER + "\n", r"number of samples = 0: expected at least 3"),
    "wrong_columns": ("t,north,east,altitude,roll,pitch,yaw\n" + "\n".join(_good_lines()), r"header = .*missing down"),
    "truncated": (HEADER + "\n" + "\n".join(_good_lines()) + "\n0.05,5,10", r"line 7 = .*truncated"),
    "not_a_number": (HEADER + "\n" + "\n".join(_good_lines()[:2] + ["0.02,2,abc,-2,0,0,0"] + _good_lines()[3:]),
                     r"line 4, column east = 'abc': expected a number"),
    "nan": (HEADER + "\n" + "\n".join(_good_lines()[:1] + ["0.01,nan,2,-1,0,0,0"] + _good_lines()[2:]),
            r"north\[1\] = nan: expected a finite number"),
    "inf_attitude": (HEADER + "\n" + "\n".join(_good_lines()[:3] + ["0.03,3,6,-3,0,inf,0"] + _good_lines()[4:]),
                     r"pitch\[3\] = inf"),
    "non_monotonic": (HEADER + "\n" + "\n".join(_good_lines()[:3] + ["0.01,3,6,-3,0,0,0"] + _good_lines()[4:]),
                      r"t\[3\] = 0.01: expected strictly increasing"),
    "irregular": (HEADER + "\n" + "\n".join(_good_lines()[:2] + ["0.0201,2,4,-2,0,0,0"] + _good_lines()[3:]),
                  r"t\[2\] = 0.0201: expected regular sampling"),
    "too_few": (HEADER + "\n" + "\n".join(_good_lines(2)), r"number of samples = 2"),
    "quat_norm": ("t,north,east,down,qw,qx,qy,qz\n0,0,0,0,1,0,0,0\n0.01,0,0,0,0.5,0,0,0\n0.02,0,0,0,1,0,0,0",
                  r"\|quat\[1\]\| = 0.5: expected unit norm"),
}


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_bad_files_name_file_field_value(tmp_path, case):
    text, pattern = BAD_FILES[case]
    path = _write(tmp_path, text, f"{case}.csv")
    with pytest.raises(TorchinsError, match=re.escape(str(path)) + ".*" + pattern):
        Trajectory.from_csv(path)


def test_missing_file(tmp_path):
    with pytest.raises(TorchinsError, match=r"nowhere.csv: cannot read"):
        Trajectory.from_csv(tmp_path / "nowhere.csv")


def test_timing_jitter_within_tolerance_is_accepted():
    t = 0.01 * np.arange(100)
    t[50] += 0.5 * TIME_TOL * 0.01
    traj = Trajectory.from_arrays(t, np.zeros((100, 3)), euler=np.zeros((100, 3)))
    assert len(traj) == 100
    t[50] += 1.0 * TIME_TOL * 0.01
    with pytest.raises(TorchinsError, match=r"arrays: t\[50\] = .*regular sampling"):
        Trajectory.from_arrays(t, np.zeros((100, 3)), euler=np.zeros((100, 3)))


def test_array_validation_messages():
    t, p, e = np.arange(4) * 0.1, np.zeros((4, 3)), np.zeros((4, 3))
    R = so3.euler_to_matrix(torch.from_numpy(e)).clone()
    R[1, 0, 0] = 1.01
    with pytest.raises(TorchinsError, match=r"sim: R\[1\] is not a rotation matrix"):
        Trajectory.from_arrays(t, p, R=R, where="sim")
    with pytest.raises(TorchinsError, match=r"sim: attitude = \['R', 'euler'\]: expected exactly one"):
        Trajectory.from_arrays(t, p, R=R, euler=e, where="sim")
    with pytest.raises(TorchinsError, match=r"sim: p.shape = \(3, 3\): expected \(4, 3\)"):
        Trajectory.from_arrays(t, p[:3], euler=e, where="sim")
    with pytest.raises(TorchinsError, match=r"sim: euler.shape = \(4, 2\): expected \(4, 3\)"):
        Trajectory.from_arrays(t, p, euler=e[:, :2], where="sim")
    with pytest.raises(TorchinsError, match=r"sim: number of samples = 2: expected at least 3"):
        Trajectory.from_arrays(t[:2], p[:2], euler=e[:2], where="sim")
    with pytest.raises(TorchinsError, match=r"sim: t = .*numeric array"):
        Trajectory.from_arrays(["a", "b", "c", "d"], p, euler=e, where="sim")


def test_slightly_non_orthonormal_input_is_projected():
    t, p = np.arange(4) * 0.1, np.zeros((4, 3))
    R = so3.euler_to_matrix(torch.tensor([[0.1, 0.2, 0.3]] * 4)) * (1 + 1e-8)
    traj = Trajectory.from_arrays(t, p, R=R)
    assert float(so3.orthonormality_error(traj.R).max()) < 1e-14
    assert float((traj.R - R).abs().max()) < 2e-8


# ------------------------------------------------------------------------------------------ operations
def test_segment_keeps_absolute_times():
    traj = generators.figure_eight(duration=10.0)
    seg = traj.segment(2.0, 3.5)
    assert len(seg) == 151 and float(seg.t[0]) == pytest.approx(2.0) and float(seg.t[-1]) == pytest.approx(3.5)
    assert torch.equal(seg.p, traj.p[200:351])
    with pytest.raises(TorchinsError, match=r"figure_eight: segment = \(20.0, 30.0\)"):
        traj.segment(20.0, 30.0)


@pytest.mark.parametrize("freq", [50.0, 200.0])
def test_resample_matches_the_closed_form_at_the_new_rate(freq):
    # the lemniscate is analytic, so the generator at the new rate is an independent reference
    src = generators.figure_eight(duration=30.0, freq=100.0)
    ref = generators.figure_eight(duration=30.0, freq=freq)
    out = src.resample(freq)
    assert len(out) == len(ref) and out.freq == pytest.approx(freq, rel=1e-12)
    assert float((out.t - ref.t).abs().max()) < 1e-12
    assert float((out.p - ref.p).abs().max()) < 1e-8
    # scipy's RotationSpline is second-order accurate: 1.3e-7 rad at 200 Hz from 100 Hz (5.2e-7 from 50 Hz)
    assert float(_rot_err(out.R, ref.R).max()) < 3e-7
    with pytest.raises(TorchinsError, match=r"freq = -1"):
        src.resample(-1)


def test_spline_smoother_matches_scipy():
    from scipy.interpolate import make_smoothing_spline

    rng = np.random.default_rng(3)
    y = rng.standard_normal((400, 2)).cumsum(0)
    h = 0.01
    t = h * np.arange(400)
    for fc in (1.0, 5.0, 20.0):
        lam = 1.0 / (h * (2 * math.pi * fc) ** 4)
        ref = np.stack([make_smoothing_spline(t, y[:, i], lam=lam)(t) for i in range(2)], 1)
        assert np.abs(_spline_smooth(y, h, fc) - ref).max() < 1e-7 * np.abs(y).max()


@pytest.mark.parametrize("ratio", [0.5, 1.0, 2.0])
def test_smoother_gain_is_the_documented_filter(ratio):
    # away from the ends a sinusoid at f is scaled by 1 / (1 + (f / fc)^4)
    h, fc = 0.01, 2.0
    t = h * np.arange(20000)
    y = np.sin(2 * math.pi * ratio * fc * t)[:, None]
    ys = _spline_smooth(y, h, fc)[2000:-2000, 0]
    gain = ys @ y[2000:-2000, 0] / (y[2000:-2000, 0] @ y[2000:-2000, 0])
    assert gain == pytest.approx(1 / (1 + ratio**4), abs=2e-3)


def test_smoothing_a_smooth_trajectory_changes_little():
    traj = generators.figure_eight(duration=60.0)
    sm = traj.smooth()
    assert float((sm.p - traj.p).abs().max()) < 1e-4
    assert float(_rot_err(sm.R, traj.R).max()) < 1e-5
    with pytest.raises(TorchinsError, match=r"cutoff = 0: expected a cutoff frequency > 0"):
        traj.smooth(cutoff=0)
    with pytest.raises(TorchinsError, match=r"figure_eight: attitude_cutoff = -1: expected a cutoff frequency"):
        traj.smooth(attitude_cutoff=-1)
    with pytest.raises(TorchinsError, match=r"cutoff = \(1, 2\): expected one cutoff frequency or \(north"):
        traj.smooth(cutoff=(1, 2))


@pytest.fixture(scope="module")
def uav_pair(request):
    shared = request.getfixturevalue("shared_data")
    raw = Trajectory.from_csv(shared / "trajectories" / "uav_flight_600s.csv")
    return raw, raw.smooth()


def test_uav_smoothing_acceptance(uav_pair):
    raw, sm = uav_pair
    dt = raw.dt
    acc_raw = ((raw.p[2:] - 2 * raw.p[1:-1] + raw.p[:-2]) / dt**2).norm(dim=-1)
    acc = ((sm.p[2:] - 2 * sm.p[1:-1] + sm.p[:-2]) / dt**2).norm(dim=-1)
    assert float(torch.quantile(acc_raw, 0.999)) > 1000  # the recording itself is unusable for eq. (2)
    assert float(torch.quantile(acc, 0.999)) < 30.0  # measured 24.2 m/s^2 (max 31.6)
    dev = (sm.p - raw.p).norm(dim=-1)
    dev_h = (sm.p[:, :2] - raw.p[:, :2]).norm(dim=-1)
    assert float(dev.pow(2).mean().sqrt()) < 0.012  # measured 9.0 mm
    assert float(dev.max()) < 0.25  # measured 0.21 m, in the down channel
    assert float(dev_h.max()) < 0.02  # measured 14 mm
    att = _rot_err(sm.R, raw.R)
    assert float(att.max()) < 5e-3 and float(att.pow(2).mean().sqrt()) < 5e-4  # measured 4.3 / 0.37 mrad


def test_uav_large_deviations_sit_at_altitude_steps(uav_pair):
    # The down channel steps at every 50th sample (a 2 Hz altitude source). A smooth curve must spread each
    # step, so the samples that deviate from the recording by more than 5 cm all lie within 0.15 s of a step
    # larger than 5 cm.
    raw, sm = uav_pair
    dev = (sm.p - raw.p).norm(dim=-1)
    far = torch.nonzero(dev > 0.05).reshape(-1)
    assert 0 < far.numel() < 500  # measured 317 of 60000
    dp = raw.p[1:, 2] - raw.p[:-1, 2]
    jump = torch.zeros_like(dp)
    jump[1:-1] = (dp[1:-1] - 0.5 * (dp[:-2] + dp[2:])).abs()  # step between samples k and k+1
    peak = jump == torch.nn.functional.max_pool1d(jump[None, None], 5, 1, 2)[0, 0]
    steps = torch.nonzero(peak & (jump > 0.05)).reshape(-1)
    assert steps.numel() > 50 and bool(torch.all(steps % 50 == 49))
    distance = (far[:, None] - steps[None, :]).abs().min(dim=1).values
    assert int(distance.max()) <= 15  # measured 11 samples
