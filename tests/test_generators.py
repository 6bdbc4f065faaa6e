"""The car-drive generator: stops, 90-degree turns, non-holonomic motion on a graded road, its noise-free IMU and a
filter's consistency on it. (Round trips through the mechanisation for every generator are in test_imu.py.)"""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import yaml
from scipy import stats

from torchins import generators, metrics
from torchins.aiding import GNSS
from torchins.errors import TorchinsError
from torchins.imu import GRAVITY, imu_from_trajectory
from torchins.montecarlo import monte_carlo
from torchins.options import RunOptions
from torchins.processes import AR1, WN
from torchins.scenario import load_scenario
from torchins.statespace import ImuModel

G_N = torch.tensor([0.0, 0.0, GRAVITY], dtype=torch.float64)
# the defaults of car_drive, restated so that the tests check the documented geometry independently
V_CRUISE, V_TURN, ACCEL, STOP, BLOCK, RADIUS, STEER = 14.0, 6.0, 1.5, 5.0, 300.0, 15.0, 1.5
AMPLITUDE, WAVELENGTH = 3.0, 600.0


@pytest.fixture(scope="module")
def drive():
    return generators.car_drive()


def runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, end) index ranges of the runs of True in `mask` (T,)."""
    m = np.concatenate(([False], mask, [False])).astype(np.int8)
    d = np.diff(m)
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


def stop_intervals(traj) -> tuple[np.ndarray, list[tuple[int, int]]]:
    """Forward-difference velocity `(T-1, 3)` m/s and the index runs where it is exactly zero."""
    v = traj.velocity
    return v, runs((v == 0).all(-1).numpy())


def jerk_bound() -> float:
    """Upper bound (m/s^3) of |d^3 p / dt^3| for the defaults, from the pattern's definition.

    In a turn at constant speed V with yaw rate psi': |p'''| = V sqrt(psi''^2 + psi'^4) <= V (psi''max +
    psi'max^2), psi'max = V / radius, psi''max = 15/8 psi'max / steer (peak slope of a quintic ramp). On a
    speed ramp dv over tau = 15/8 dv / accel: |s'''| <= 60 dv / tau^3 (peak third derivative of the quintic).
    Road grade: h(s) = A sin(k s) gives |d^3 h / dt^3| <= A (k^3 V^3 + 3 k^2 V accel + k s'''max).
    """
    rate = V_TURN / RADIUS
    turn = V_TURN * (15 / 8 * rate / STEER + rate**2)
    s3 = max(60 * dv / (15 / 8 * dv / ACCEL) ** 3 for dv in (V_CRUISE, V_CRUISE - V_TURN))
    k = 2 * math.pi / WAVELENGTH
    grade = AMPLITUDE * (k**3 * V_CRUISE**3 + 3 * k * k * V_CRUISE * ACCEL + k * s3)
    return turn + s3 + grade


# ------------------------------------------------------------------------------------------ the pattern
def test_stops_are_exact_and_regular(drive):
    v, stops = stop_intervals(drive)
    freq = drive.freq
    # the first stop holds from t = 0; every later one lasts STOP s: STOP * freq intervals, one less when its ends
    # fall between samples, one more when a ramp's first displacement (~x^4) is below the positions' rounding
    assert stops[0][0] == 0 and stops[0][1] == round(STOP * freq)
    assert len(stops) >= 8  # ~76.5 s per cycle over 600 s
    for a, b in stops[1:-1]:
        assert abs(b - a - STOP * freq) <= 1
    # the distance between stops is two blocks of straight road plus the turn's arc: the quarter circle and the
    # steering transitions, driven at turn speed (steer_time s of the yaw-rate ramps' length beyond the circle)
    step = drive.p[1:, :2] - drive.p[:-1, :2]
    dist = np.cumsum(step.norm(dim=-1).numpy())
    arc = V_TURN * STEER + RADIUS * math.pi / 2
    # the polygon of samples is shorter than the path by at most (kappa ds)^2 / 24 relative on the curved part
    # (curvature <= 1 / radius, step ds = V dt): ~2e-5 m on the ~33 m of the turn, exact on the straights
    short = arc * (V_TURN * drive.dt / RADIUS) ** 2 / 24
    for (_, b0), (a1, _) in zip(stops[:-1], stops[1:]):
        missing = 2 * BLOCK + arc - (dist[a1 - 1] - dist[b0 - 1])
        assert -1e-9 <= missing <= short + 1e-9


def test_speed_is_never_negative_and_bounded(drive):
    dt = drive.dt
    vc = (drive.p[2:] - drive.p[:-2]) / (2 * dt)  # central difference: velocity at t_1 .. t_{T-2}
    forward = (drive.R[1:-1].transpose(-1, -2) @ vc[..., None])[..., 0, 0]
    assert float(forward.min()) >= 0.0  # never reverses
    vh = drive.velocity[:, :2].norm(dim=-1)
    assert float(vh.max()) <= V_CRUISE * (1 + 1e-9) and float(vh.max()) > V_CRUISE * (1 - 1e-6)
    along = (vh[1:] - vh[:-1]) / dt
    assert float(along.abs().max()) <= ACCEL * (1 + 1e-3)  # peak longitudinal acceleration
    assert float(along.abs().max()) >= ACCEL * (1 - 1e-3)


def test_heading_turns_by_90_degrees_alternately_and_holds_while_stopped(drive):
    _, stops = stop_intervals(drive)
    yaw = drive.euler[:, 2].numpy()
    for a, b in stops:
        assert np.ptp(yaw[a:b + 1]) == 0.0  # heading kept while standing
    at_stops = np.array([yaw[a] for a, _ in stops])
    turns = np.diff(at_stops)
    expected = np.where(np.arange(turns.size) % 2 == 0, 1.0, -1.0) * math.pi / 2  # right, left, ...
    assert np.abs(turns - expected).max() < 1e-12
    square = generators.car_drive(duration=320.0, turns=(1, 1, 1, 1), altitude_amplitude=0.0, heading=0.3)
    _, sq_stops = stop_intervals(square)
    sq_yaw = square.euler[:, 2].numpy()
    assert np.abs(np.diff([sq_yaw[a] for a, _ in sq_stops]) - math.pi / 2).max() < 1e-12
    assert sq_yaw[0] == pytest.approx(0.3, abs=1e-15)
    # four cycles are rotated copies of one another, so the fifth stop is the start: back to the origin up to
    # the running sum's rounding, at most half an ulp of the < 1 km coordinates per sample
    assert float(square.p[sq_stops[4][0]].abs().max()) <= len(square) * math.ulp(1000.0) / 2
    assert float(square.p[:, 2].abs().max()) == 0.0  # flat road


def test_motion_is_non_holonomic_on_the_graded_road(drive):
    # the central difference (p_{k+1} - p_{k-1}) / 2dt is the velocity at t_k up to dt^2/6 p'''(xi) per
    # component (positions are C^3), and the true velocity is along the body x axis, so the body y and z
    # components of the difference are at most dt^2/6 max|p'''| (+ rounding of the ~1e3 m positions)
    dt = drive.dt
    vc = (drive.p[2:] - drive.p[:-2]) / (2 * dt)
    vb = (drive.R[1:-1].transpose(-1, -2) @ vc[..., None])[..., 0]
    bound = dt**2 / 6 * jerk_bound() + 1e-10
    assert float(vb[:, 1].abs().max()) <= bound and float(vb[:, 2].abs().max()) <= bound
    # the road does climb and the car pitches with it: up to the grade 2 pi A / L
    pitch = drive.euler[:, 1]
    assert float(pitch.abs().max()) == pytest.approx(math.atan(2 * math.pi * AMPLITUDE / WAVELENGTH), rel=1e-4)
    assert float(drive.p[:, 2].max()) == pytest.approx(AMPLITUDE, abs=1e-6)
    assert float(drive.euler[:, 0].abs().max()) == 0.0  # no roll


def test_profile_is_smooth_and_turns_are_unbanked(drive):
    dt = drive.dt
    jerk = (drive.p[3:] - 3 * drive.p[2:-1] + 3 * drive.p[1:-2] - drive.p[:-3]) / dt**3
    gyro, accel = imu_from_trajectory(drive)
    # a jump of 0.1 m/s^2 would show as a jerk of 10 m/s^3, one of 0.1 rad/s as 10 rad/s^2 in the gyro's slope
    assert float(jerk.norm(dim=-1).max()) <= jerk_bound() * (1 + 1e-3)
    psi2 = 15 / 8 * (V_TURN / RADIUS) / STEER
    assert float(((gyro[1:] - gyro[:-1]) / dt).norm(dim=-1).max()) <= psi2 + 1e-2
    # zero roll: a turn's centripetal acceleration V^2 / r is felt laterally (a_k is centred at t_{k+1})
    a = (drive.p[2:] - 2 * drive.p[1:-1] + drive.p[:-2]) / dt**2
    f = (drive.R[1:-1].transpose(-1, -2) @ (a - G_N)[..., None])[..., 0]
    assert float(f[:, 1].max()) == pytest.approx(V_TURN**2 / RADIUS, rel=1e-3)
    assert float(f[:, 1].min()) == pytest.approx(-V_TURN**2 / RADIUS, rel=1e-3)


def test_imu_at_a_stop_reads_zero_rate_and_the_reaction_to_gravity(drive):
    v, stops = stop_intervals(drive)
    gyro, accel = imu_from_trajectory(drive)
    # reading k uses samples k, k+1 (gyro) and k..k+2 (accelerometer): inside a stop when v_k = v_{k+1} = 0
    still = np.zeros(gyro.shape[0], dtype=bool)
    for a, b in stops:
        still[a:b - 1] = True
    assert still.sum() >= len(stops) * (STOP * drive.freq - 2) - 1
    assert float(gyro[still].abs().max()) <= 1e-13
    expected = -(drive.R[:-2][still].transpose(-1, -2) @ G_N[:, None])[..., 0]
    assert float((accel[still] - expected).abs().max()) <= 1e-12
    # on a grade the accelerometer's x axis sees g sin(pitch): some stop is on a slope
    assert float(expected[:, 0].abs().max()) > 1e-2


# ------------------------------------------------------------------------------------------ input checks
@pytest.mark.parametrize("kw,field", [
    ({"cruise_speed": -1.0}, "cruise_speed"), ({"turn_speed": 0.0}, "turn_speed"),
    ({"turn_speed": 14.0}, "turn_speed"), ({"accel": float("nan")}, "accel"),
    ({"stop_time": -1.0}, "stop_time"), ({"block_length": 100.0}, "block_length"),
    ({"turn_radius": 0.0}, "turn_radius"), ({"steer_time": 10.0}, "steer_time"),
    ({"turns": (1, 0)}, "turns"), ({"turns": ()}, "turns"), ({"turns": (True,)}, "turns"),
    ({"altitude_amplitude": -2.0}, "altitude_amplitude"), ({"altitude_wavelength": 0}, "altitude_wavelength"),
    ({"heading": float("inf")}, "heading"), ({"duration": 0.0}, "duration"), ({"freq": "100"}, "freq"),
])
def test_bad_parameters_name_the_field(kw, field):
    with pytest.raises(TorchinsError, match=rf"generators.car_drive: {field} = "):
        generators.car_drive(**kw)


def test_block_too_short_says_how_long_it_must_be():
    # ramps 0 -> 14 (17.5 s) and 14 -> 6 m/s (10 s) cover 14 * 17.5 / 2 + 20 * 10 / 2 = 222.5 m
    with pytest.raises(TorchinsError, match=r"block_length = 200.0: expected at least 222.5 m"):
        generators.car_drive(block_length=200.0)
    generators.car_drive(duration=10.0, block_length=222.5)  # just fits: no cruise


# ------------------------------------------------------------------------------------------ wiring
def test_scenario_file_with_a_car_drive_loads(tmp_path):
    data = {
        "name": "car",
        "trajectory": {"generator": "car_drive", "duration": 60},
        "gnss": {"rate": 1, "outages": [[30, 45]]},
        "truth": {"gyro": "WN(sigma2=1e-6)", "accel": "WN(sigma2=1e-4)"},
        "filters": {"wn": {"gyro": "WN(sigma2=1e-6)", "accel": "WN(sigma2=1e-4)"}},
        "n_runs": 2,
    }
    path = tmp_path / "car.yaml"
    path.write_text(yaml.safe_dump(data))
    sc = load_scenario(path)
    traj = sc.trajectory
    assert traj.name == "car_drive" and len(traj) == 6001 and traj.freq == pytest.approx(100.0)
    ref = generators.car_drive(duration=60.0)
    assert torch.equal(traj.p, ref.p) and torch.equal(traj.R, ref.R)


def test_filter_is_consistent_on_a_car_drive():
    """Replicates are independent, so each one's time-averaged NEES has expectation 6 for a filter that knows
    the true model, whatever the correlation in time; their mean over N runs is held within 5 standard errors
    (estimated from the replicates; 5 rather than 3 because the per-run averages are right-skewed, see
    test_consistency.py). Same for the share of epochs inside the 70% region, and for the outage alone."""
    freq, n_runs = 100.0, 300

    def gauss_markov(tau, sd):
        phi = math.exp(-1.0 / (tau * freq))
        return AR1(phi, sd * sd * (1 - phi * phi))

    model = ImuModel(gyro=WN(1e-3**2) + gauss_markov(5.0, 5e-5) + gauss_markov(200.0, 1e-4),
                     accel=WN(1e-2**2) + gauss_markov(100.0, 5e-3))
    outage = (60.0, 90.0)  # includes the stop at 76.5 .. 81.5 s
    res = monte_carlo(generators.car_drive(duration=120.0, freq=freq), truth=model, filter_model=model,
                      aiding=GNSS(rate=1.0, sigma_h=1.0, sigma_v=2.0, outages=[outage]), n_runs=n_runs, seed=0,
                      options=RunOptions(chunk_size=n_runs))
    q = metrics.nees(res).numpy()  # (N, E)
    t = res.times.numpy()
    during = (t >= outage[0]) & (t < outage[1])
    level = 0.7
    inside = q <= stats.chi2.ppf(level, 6)
    for x, expected, what in ((q.mean(1), 6.0, "NEES"), (q[:, during].mean(1), 6.0, "NEES in the outage"),
                              (inside.mean(1), level, "coverage"), (inside[:, during].mean(1), level,
                                                                      "coverage in the outage")):
        se = x.std(ddof=1) / np.sqrt(n_runs)
        assert abs(x.mean() - expected) < 5 * se, f"{what}: {x.mean():.4g} vs {expected} +- 5 x {se:.3g}"
