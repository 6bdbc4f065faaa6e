"""Vehicle and heading aiding: Jacobians against autodiff and finite differences, truth, plans, noise, config."""
import math

import numpy as np
import pytest
import torch

from torchins import generators, imu, so3
from torchins.aiding import (
    GNSS,
    Heading,
    Measurement,
    NonHolonomic,
    Odometer,
    Reference,
    ZeroVelocity,
    aiding_from_config,
    check_distinct_names,
    wrap_angle,
)
from torchins.errors import TorchinsError

SOURCES = [NonHolonomic(sigma_lateral=0.1, sigma_vertical=0.2), Odometer(), Heading(), ZeroVelocity()]
IDS = [type(m).__name__ for m in SOURCES]


@pytest.fixture(scope="module")
def car():
    traj = generators.car_drive(duration=200.0)
    p, v, R = imu.reference_states(traj)
    t = np.asarray(traj.t, dtype=np.float64)
    return Reference(t=t[: len(p)], p=p, v=v, R=R, freq=traj.freq, span=(float(t[0]), float(t[-1])))


def random_states(B=64, seed=3):
    """Nominal states (B, 3), (B, 3), (B, 3, 3) with roll, pitch and yaw all over, yaw also at and near +-pi."""
    g = torch.Generator().manual_seed(seed)
    p = 100 * torch.randn(B, 3, generator=g, dtype=torch.float64)
    v = 10 * torch.randn(B, 3, generator=g, dtype=torch.float64)
    rpy = torch.stack([0.6 * (2 * torch.rand(B, generator=g, dtype=torch.float64) - 1),
                       1.2 * (2 * torch.rand(B, generator=g, dtype=torch.float64) - 1),
                       math.pi * (2 * torch.rand(B, generator=g, dtype=torch.float64) - 1)], -1)
    rpy[:6, 2] = torch.tensor([math.pi, -math.pi, math.pi - 1e-9, -math.pi + 1e-9, math.pi - 1e-3, -math.pi + 1e-3])
    return p, v, so3.euler_to_matrix(rpy)


@pytest.mark.parametrize("m", SOURCES, ids=IDS)
def test_analytic_jacobian_matches_autodiff(m):
    p, v, R = random_states()
    h, H = m.predict(p, v, R)
    h_ad, H_ad = Measurement.predict(m, p, v, R)  # the protocol's default: autodiff of h
    assert H.shape == (64, len(m.rows()), 9) and h.shape == (64, len(m.rows()))
    torch.testing.assert_close(h, h_ad, rtol=0, atol=0)
    torch.testing.assert_close(H, H_ad, rtol=0, atol=1e-10)


@pytest.mark.parametrize("m", SOURCES, ids=IDS)
def test_jacobian_matches_finite_differences_of_the_error_convention(m):
    """Column j of H is d h(p + dp, v + dv, R Exp(dtheta)) / d dx_j, by central differences (wrapped for yaw)."""
    p, v, R = random_states()
    _, H = m.predict(p, v, R)
    eps = 1e-5
    for j in range(9):
        dx = torch.zeros(9, dtype=torch.float64)
        dx[j] = eps

        def h_at(d):
            return m.h(p + d[0:3], v + d[3:6], R @ so3.exp(d[6:9]).expand_as(R))

        fd = m.innovation(h_at(dx), h_at(-dx)) / (2 * eps)
        torch.testing.assert_close(H[:, :, j], fd, rtol=0, atol=1e-6)


def test_body_velocity_jacobian_has_the_documented_form():
    p, v, R = random_states(B=8)
    _, H = NonHolonomic().predict(p, v, R)
    u = (R.transpose(-1, -2) @ v[..., None])[..., 0]
    torch.testing.assert_close(H[:, :, 3:6], R.transpose(-1, -2)[:, 1:], rtol=0, atol=0)
    torch.testing.assert_close(H[:, :, 6:9], so3.hat(u)[:, 1:], rtol=0, atol=0)
    assert torch.all(H[:, :, 0:3] == 0)


def test_heading_jacobian_of_a_level_body_is_the_yaw_axis():
    R = so3.euler_to_matrix(torch.tensor([[0.0, 0.0, 2.5], [0.0, 0.0, -math.pi]], dtype=torch.float64))
    _, H = Heading().predict(torch.zeros(2, 3, dtype=torch.float64), torch.zeros(2, 3, dtype=torch.float64), R)
    expect = torch.zeros(2, 1, 9, dtype=torch.float64)
    expect[:, 0, 8] = 1.0
    torch.testing.assert_close(H, expect, rtol=0, atol=1e-15)


def test_wrap_angle_maps_to_minus_pi_exclusive_pi_inclusive():
    x = torch.tensor([math.pi, -math.pi, 3 * math.pi, 0.0, 7.0, -7.0, 2 * math.pi - 0.1], dtype=torch.float64)
    w = wrap_angle(x)
    assert torch.all(w > -math.pi) and torch.all(w <= math.pi)
    assert w[0] == math.pi and w[1] == math.pi
    torch.testing.assert_close(torch.cos(w), torch.cos(x), rtol=0, atol=1e-15)
    torch.testing.assert_close(torch.sin(w), torch.sin(x), rtol=0, atol=1e-15)
    m = Heading()
    y = torch.tensor([[math.pi - 0.01]], dtype=torch.float64)
    h = torch.tensor([[-math.pi + 0.01]], dtype=torch.float64)
    torch.testing.assert_close(m.innovation(y, h), torch.tensor([[-0.02]], dtype=torch.float64), rtol=0, atol=1e-14)
    torch.testing.assert_close(m.innovation(h, y), torch.tensor([[0.02]], dtype=torch.float64), rtol=0, atol=1e-14)


@pytest.mark.parametrize("m", SOURCES, ids=IDS)
def test_truth_is_h_at_the_reference(m, car):
    plan = m.plan(car)
    assert len(plan) > 0
    y = m.truth(car, plan.epochs)
    ep = torch.as_tensor(plan.epochs)
    torch.testing.assert_close(y, m.h(car.p[ep], car.v[ep], car.R[ep]), rtol=0, atol=0)


def test_the_car_drives_non_holonomically_and_the_odometer_reads_its_speed(car):
    """The reference's body velocity: u_y, u_z only from the forward-difference velocity against the epoch's
    attitude (|u_y| <= speed * yaw rate * dt / 2 = 6 m/s * 0.4 rad/s * 0.005 s = 0.012 m/s in the turns)."""
    ep = np.arange(len(car.t))
    u = NonHolonomic().truth(car, ep)
    assert u[:, 0].abs().max() < 0.0125 and u[:, 1].abs().max() < 0.0125
    speed = torch.linalg.vector_norm(car.v, dim=-1)
    torch.testing.assert_close(Odometer().truth(car, ep)[:, 0], speed, rtol=0, atol=1e-4)


def test_plans_fall_on_the_rate_grid_outside_outages(car):
    m = Odometer(rate=20.0, outages=[(50.0, 60.0), (10.0, 12.5)])
    plan = m.plan(car)
    assert np.all(plan.epochs % 5 == 0) and np.array_equal(plan.index, plan.epochs // 5)
    t = car.t[plan.epochs]
    assert not np.any((t >= 10.0) & (t < 12.5)) and not np.any((t >= 50.0) & (t < 60.0))
    grid = np.arange(0, len(car.t), 5)
    tg = car.t[grid]
    assert len(plan) == np.sum(~(((tg >= 10.0) & (tg < 12.5)) | ((tg >= 50.0) & (tg < 60.0))))
    assert m.outages[0].start == 10.0  # sorted
    assert m.plan(car).rows == ("vx_body",)


def test_zero_velocity_plan_is_the_stops(car):
    m = ZeroVelocity(rate=10.0, speed_threshold=0.05)
    plan = m.plan(car)
    grid = np.arange(0, len(car.t), 10)
    speed = np.linalg.norm(car.v.numpy(), axis=-1)
    assert np.array_equal(plan.epochs, grid[speed[grid] < 0.05])
    # car_drive starts standing for 5 s (stop_time) and stops once per ~76.5 s cycle: 3 stops in 200 s
    assert set(range(0, 500, 10)) <= set(plan.epochs.tolist())
    starts = plan.epochs[np.flatnonzero(np.diff(plan.epochs, prepend=-100) > 10)]
    assert len(starts) == 3
    assert torch.all(m.truth(car, plan.epochs).abs() < 0.05)


def test_nhc_min_speed_drops_the_stops(car):
    every = NonHolonomic(rate=10.0).plan(car)
    moving = NonHolonomic(rate=10.0, min_speed=0.5).plan(car)
    speed = np.linalg.norm(car.v.numpy(), axis=-1)
    assert np.array_equal(every.epochs, np.arange(0, len(car.t), 10))
    assert np.array_equal(moving.epochs, every.epochs[speed[every.epochs] > 0.5])
    assert 0 < len(moving) < len(every)


@pytest.mark.parametrize("rate, expected", [(3.0, "dividing the IMU rate"), (200.0, "at most the IMU rate")])
def test_rates_off_the_imu_grid_are_refused(car, rate, expected):
    with pytest.raises(TorchinsError, match=expected):
        Heading(rate=rate).plan(car)


def test_outages_outside_the_span_are_refused(car):
    with pytest.raises(TorchinsError, match="Heading: outages = .*inside the trajectory's time span"):
        Heading(outages=[(150.0, 250.0)]).plan(car)


@pytest.mark.parametrize("cls", [GNSS, NonHolonomic, Odometer, Heading])
def test_bad_outage_windows_name_their_source(cls):
    with pytest.raises(TorchinsError, match=rf"^{cls.__name__}: outages = .*overlap \(one window \[0, 12\]"):
        cls(outages=[[0, 10], [5, 12]])
    with pytest.raises(TorchinsError, match=rf"^{cls.__name__}: outages = 3: expected a list of"):
        cls(outages=[3])


@pytest.mark.parametrize("m", SOURCES, ids=IDS)
def test_noise_does_not_depend_on_batching_or_on_the_epochs_asked(m):
    index = np.array([0, 3, 4, 9, 300, 301])
    full = m.noise(7, list(range(8)), index)
    assert full.shape == (8, 6, len(m.rows()))
    torch.testing.assert_close(m.noise(7, [5, 2], index), full[[5, 2]], rtol=0, atol=0)
    torch.testing.assert_close(m.noise(7, list(range(8)), index[3:]), full[:, 3:], rtol=0, atol=0)
    torch.testing.assert_close(m.noise(7, [1], index[:1]), full[1:2, :1], rtol=0, atol=0)
    assert not torch.equal(m.noise(8, list(range(8)), index), full)


def test_noise_has_the_stated_standard_deviation_and_streams_differ_by_name():
    m = NonHolonomic(sigma_lateral=0.1, sigma_vertical=0.3)
    z = m.noise(1, list(range(400)), np.arange(500))  # 200000 draws per row
    # the sample sd of n normals has relative sd 1 / sqrt(2 n) = 0.0016: 5 of them
    torch.testing.assert_close(z.std(dim=(0, 1)), torch.tensor([0.1, 0.3], dtype=torch.float64), rtol=0.008, atol=0)
    a, b = Odometer(name="left"), Odometer(name="right")
    assert not torch.equal(a.noise(1, [0], np.arange(10)), b.noise(1, [0], np.arange(10)))
    assert len({type(m).name for m in SOURCES} | {GNSS.name}) == len(SOURCES) + 1


@pytest.mark.parametrize("make, message", [
    (lambda: NonHolonomic(sigma_lateral=0.0), "NonHolonomic: sigma_lateral = 0.0: expected a finite number > 0"),
    (lambda: NonHolonomic(min_speed=-1.0), "NonHolonomic: min_speed = -1.0"),
    (lambda: Odometer(sigma=True), "Odometer: sigma = True"),
    (lambda: Odometer(rate="10"), "Odometer: rate = '10'"),
    (lambda: Heading(sigma=float("nan")), "Heading: sigma = nan"),
    (lambda: ZeroVelocity(speed_threshold=0), "ZeroVelocity: speed_threshold = 0"),
    (lambda: ZeroVelocity(name="zupt 2"), "ZeroVelocity: name = 'zupt 2': expected a name of letters"),
    (lambda: Odometer(outages=[(5.0, 1.0)]), "Outage: end = 1.0"),
    (lambda: Odometer(outages=[(0.0, 5.0), (4.0, 6.0)]), "Odometer: outages = .*disjoint windows"),
    (lambda: Heading(outages=[1.0]), "Heading: outages = 1.0: expected a list of"),
])
def test_bad_parameters_are_refused_with_the_field(make, message):
    with pytest.raises(TorchinsError, match=message):
        make()


CAR_SECTION = {"nhc": {"sigma": 0.1, "rate": 10}, "odometer": {"sigma": 0.05, "rate": 10},
               "heading": {"sigma_deg": 1, "rate": 1}, "zupt": {"sigma": 0.01, "rate": 10, "speed_threshold": 0.05}}


def test_aiding_from_config_builds_the_sources():
    nhc, odo, hdg, zupt = aiding_from_config(CAR_SECTION, "car.yaml: aiding")
    assert nhc == NonHolonomic(sigma_lateral=0.1, sigma_vertical=0.1, rate=10.0)
    assert odo == Odometer(sigma=0.05, rate=10.0)
    assert hdg == Heading(sigma=math.radians(1.0), rate=1.0)
    assert zupt == ZeroVelocity(sigma=0.01, rate=10.0, speed_threshold=0.05)
    assert aiding_from_config(None, "a") == [] and aiding_from_config({}, "a") == []
    assert aiding_from_config({"nhc": None}, "a") == [NonHolonomic()]
    two = aiding_from_config({"odometer": [{"name": "left"}, {"name": "right", "outages": [[1, 2]]}]}, "a")
    assert [m.name for m in two] == ["left", "right"] and two[1].outages[0].end == 2


def test_config_round_trips():
    sources = [NonHolonomic(0.1, 0.2, 5.0, min_speed=0.5, outages=[(1.0, 2.0)], name="n2"), Odometer(0.07, 20.0),
               Heading(0.02, 2.0, name="mag"), ZeroVelocity(0.02, 5.0, 0.1)]
    section = {m.kind: dict(m.config(), name=m.name) for m in sources}
    assert aiding_from_config(section, "a") == sources


@pytest.mark.parametrize("section, message", [
    ({"wheel": {}}, "car.yaml: aiding: key = 'wheel': expected one of nhc, odometer, heading or zupt"),
    ({"nhc": {"sigma_lat": 0.1}}, r"car.yaml: aiding.nhc: key = 'sigma_lat': expected one of sigma, sigma_lateral"),
    ({"nhc": {"sigma": 0.1, "sigma_vertical": 0.2}}, "aiding.nhc: sigma_vertical = 0.2: expected no sigma_lateral"),
    ({"heading": {"sigma": 0.1, "sigma_deg": 1}}, "aiding.heading: sigma = 0.1: expected either sigma"),
    ({"heading": {"sigma_deg": -1}}, "aiding.heading: sigma_deg = -1: expected a finite number of degrees"),
    ({"zupt": {"rate": 0}}, r"car.yaml: aiding.zupt: ZeroVelocity: rate = 0: expected a finite number > 0"),
    ({"zupt": {"speed_threshold": "slow"}}, "aiding.zupt: ZeroVelocity: speed_threshold = 'slow'"),
    ({"odometer": {"outages": 5}}, "aiding.odometer: outages = 5: expected a list of"),
    ({"odometer": [{"sigma": 0.1}, {"sigma": -1}]}, r"aiding.odometer\[1\]: Odometer: sigma = -1"),
    ({"odometer": [{}, {}]}, "car.yaml: aiding: name = 'odometer': expected a name distinct"),
    ({"odometer": 0.05}, "car.yaml: aiding.odometer = 0.05: expected a mapping of field names to values"),
    ([1, 2], r"car.yaml: aiding = \[1, 2\]: expected a mapping of aiding kinds"),
])
def test_aiding_from_config_errors(section, message):
    with pytest.raises(TorchinsError, match=message):
        aiding_from_config(section, "car.yaml: aiding")


def test_distinct_names_across_kinds():
    check_distinct_names([GNSS(), NonHolonomic(), Odometer(name="left"), Odometer(name="right")], "aiding")
    with pytest.raises(TorchinsError, match="aiding: name = 'gnss'"):
        check_distinct_names([GNSS(), Heading(name="gnss")], "aiding")
