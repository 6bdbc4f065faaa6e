"""The IMU comparison study: one file flies every built-in sensor model as truth and filter, and the error
budget's source groups of each sum to the whole."""
import pathlib
import sys

import numpy as np
import pytest

from torchins.scenario import load_scenario
from torchins.sensors import sensor_model, sensor_models

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "experiments"))

import imu_comparison  # noqa: E402


def test_every_built_in_sensor_is_flown_as_truth_and_filter():
    assert {g for g, _ in imu_comparison.SENSORS.values()} == set(sensor_models())
    for gyro, accel in imu_comparison.SENSORS.values():
        sc = load_scenario(imu_comparison.CONFIG, overrides=imu_comparison.overrides(gyro, accel, 3, 200.0))
        true = sensor_model(gyro, 100.0, accel=None if gyro == accel else accel)
        assert sc.truth_text[0] == {"gyro": true.gyro.to_string(), "accel": true.accel.to_string()}
        assert sc.filters[imu_comparison.FILTER].kind == "truth" and sc.n_runs == 3
        assert [(o.start, o.end) for o in sc.gnss.outages] == [(100.0, 160.0)]
        assert sc.outputs["runs"]


def test_budget_source_groups_add_up(tmp_path):
    from torchins.budget import error_budget
    from torchins.budget_command import scenario_inputs

    ov = imu_comparison.overrides("navchip", "navchip", 3, 200.0)
    kw, _ = scenario_inputs(imu_comparison.CONFIG, ov, imu_comparison.FILTER)
    budget = error_budget(**kw)
    wins = imu_comparison.windows(200.0, converge=10.0)
    shares = imu_comparison.grouped_shares(budget, wins, "position horizontal")
    assert list(shares) == list(wins)
    for w, groups in shares.items():
        assert sum(groups.values()) == pytest.approx(1.0, abs=1e-12), w
        assert {"gnss.position", "initial"} <= set(groups) and "gyro AR1" in groups
    # grouped over the axes: no axis letter left in a sensor group's name
    assert all(len(g.split()) == 2 for g in shares["outage"] if g.split(".")[0] in ("gyro", "accel"))
    rms = imu_comparison.budget_rms(budget, wins)
    curves = imu_comparison.budget_curves(budget)
    t = budget.times.numpy()
    sel = (t >= wins["outage"][0]) & (t < wins["outage"][1])
    assert rms["outage"]["horizontal"] == pytest.approx(float(np.sqrt((curves["horizontal"][sel] ** 2).mean())),
                                                        rel=1e-12)
