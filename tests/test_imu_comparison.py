"""The IMU comparison study: one file flies every built-in sensor model as truth and filter (one instance each),
the headline intervals are the delta method over runs, and the error budget's source groups of each sum to the
whole."""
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
    sc = load_scenario(imu_comparison.CONFIG, overrides=imu_comparison.overrides(3, 200.0))
    assert {i["gyro_imu"] for i in sc.instances} == set(sensor_models()) and sc.selected == list(range(5))
    assert sc.axis == "imu" and len({i["imu"] for i in sc.instances}) == len(sc.instances)
    for inst, text in zip(sc.instances, sc.truth_text):
        gyro, accel = inst["gyro_imu"], inst["accel_imu"]
        # the iMAR has gyroscopes only: every other sensor flies its own accelerometers
        assert accel == (gyro if gyro != "imar" else "ln200")
        true = sensor_model(gyro, 100.0, accel=None if gyro == accel else accel)
        assert text == {"gyro": true.gyro.to_string(), "accel": true.accel.to_string()}
    assert sc.filters[imu_comparison.FILTER].kind == "truth" and sc.n_runs == 3
    assert [(o.start, o.end) for o in sc.gnss.outages] == [(100.0, 160.0)]
    assert sc.outputs["runs"]


def test_rms_interval_is_the_delta_method_over_runs():
    """The headline RMS and its interval from the per-run window mean squares, against a direct computation."""
    from types import SimpleNamespace

    import torch

    rng = np.random.default_rng(3)
    n, e = 40, 30
    t = np.arange(e, dtype=float)
    p = rng.normal(size=(n, e, 3)) * np.linspace(1, 3, e)[None, :, None]
    res = SimpleNamespace(times=torch.as_tensor(t), position_error=torch.as_tensor(p),
                          orientation_error=torch.as_tensor(0.01 * p))
    arrays = {"nees_mean": np.full(e, 6.0), "nees_bounds": (5.0, 7.0), "coverage": np.full(e, 0.7),
              "coverage_band": (0.6, 0.8), "predicted_var": np.ones((e, 6)), "times": t}
    wins = {"outage": (10.0, 20.0)}
    got = imu_comparison.monte_carlo_stats(res, arrays, wins)["outage"]
    ms = (p[:, 10:20, :2] ** 2).sum(-1).mean(1)  # (N,) each run's window mean square
    rms = np.sqrt(ms.mean())
    se = ms.std(ddof=1) / (2 * np.sqrt(n) * ms.mean())
    assert got["horizontal"] == pytest.approx(rms, rel=1e-12)
    assert got["interval"]["horizontal"] == pytest.approx((rms * np.exp(-1.959964 * se),
                                                           rms * np.exp(1.959964 * se)), rel=1e-6)
    assert got["filter_horizontal"] == pytest.approx(np.sqrt(2.0), rel=1e-12)


def test_budget_source_groups_add_up(tmp_path):
    from torchins.budget import error_budget
    from torchins.budget_command import scenario_inputs

    ov = imu_comparison.overrides(3, 200.0)
    sc = load_scenario(imu_comparison.CONFIG, overrides=ov)
    navchip = [k for k, i in enumerate(sc.instances) if i["gyro_imu"] == "navchip"][0]
    kw, _ = scenario_inputs(imu_comparison.CONFIG, ov, imu_comparison.FILTER, instance=navchip)
    assert kw["truth"].gyro.to_string() == sensor_model("navchip", 100.0).gyro.to_string()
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
