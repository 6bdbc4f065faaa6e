"""Named instances: a sweep parameter given as strings (e.g. built-in sensors) substitutes into the truth's model
strings and labels the report, its tables, summary.csv and the figures' categorical axis; bad names are refused
with the field and the instance."""
import csv

import numpy as np
import pytest

from torchins.errors import TorchinsError
from torchins.scenario import load_scenario
from torchins.sensors import sensor_model, sensor_models

CONFIG = """
name: two_imus
trajectory: {generator: fixed_wing_survey, duration: 40, freq: 50}
gnss: {rate: 1, sigma_h: 1.0, sigma_v: 2.0, outages: [[20, 30]]}
instances:
  parameters:
    imu: [LN200 unit, NavChip unit]
    gyro_imu: [ln200, navchip]
    accel_imu: [ln200, adis16405]
  axis: imu
truth:
  gyro: "sensor:{gyro_imu}"
  accel: "sensor:{accel_imu}"
filters:
  true model: truth
n_runs: 3
seed: 5
output_rate: 1
outputs:
  windows: {converge: 5, after: 5}
"""
NAMES = ["LN200 unit", "NavChip unit"]


@pytest.fixture
def config(tmp_path):
    p = tmp_path / "two.yaml"
    p.write_text(CONFIG)
    return p


def test_string_parameters_substitute_into_the_sensor_models(config):
    sc = load_scenario(config)
    assert [i["imu"] for i in sc.instances] == NAMES and sc.axis == "imu"
    for inst, text in zip(sc.instances, sc.truth_text):
        # the built-in models read directly, at the flight's IMU rate
        expected = sensor_model(inst["gyro_imu"], 50.0, accel=inst["accel_imu"])
        assert text == {"gyro": expected.gyro.to_string(), "accel": expected.accel.to_string()}
    assert sc.truth_text[0] != sc.truth_text[1]


@pytest.mark.parametrize("values, expected", [
    ('[ln200, 3]', "instances.parameters.gyro_imu: got ['ln200', 3]: expected all numbers or all strings"),
    ('[ln200, "  "]', "instances.parameters.gyro_imu: value 1 is an empty string: expected a non-empty name"),
    ('[]', "instances.parameters.gyro_imu: got []: expected a non-empty list of numbers or of strings"),
])
def test_bad_string_parameters_name_the_field(config, values, expected):
    with pytest.raises(TorchinsError) as e:
        load_scenario(config, overrides=[f"instances.parameters.gyro_imu={values}"])
    assert expected in str(e.value)


def test_an_unknown_sensor_names_the_instance_and_the_built_in_sensors(config):
    with pytest.raises(TorchinsError) as e:
        load_scenario(config, overrides=["instances.parameters.gyro_imu=[ln200, kvh1705]"])
    msg = str(e.value)
    assert "truth.gyro: sensor:kvh1705: no such built-in sensor model (did you mean 'kvh1750'?)" in msg
    assert ", ".join(sensor_models()) in msg
    assert "(instance 1: imu = 'NavChip unit', gyro_imu = 'kvh1705', accel_imu = 'adis16405')" in msg


def test_a_name_where_a_number_belongs_names_the_instance(config):
    with pytest.raises(TorchinsError) as e:
        load_scenario(config, overrides=["truth.gyro=WN(sigma2={imu})"])
    assert "truth.gyro:" in str(e.value) and "(instance 0: imu = 'LN200 unit'" in str(e.value)


def test_numeric_parameters_stay_numbers(config):
    sc = load_scenario(config, overrides=["instances.parameters={s: [1, 2]}", "instances.axis=s",
                                          "truth.gyro=WN(sigma2={s}e-9)", "truth.accel=WN(sigma2=1e-6)"])
    assert [i["s"] for i in sc.instances] == [1.0, 2.0] and all(type(i["s"]) is float for i in sc.instances)
    assert sc.truth_text[1]["gyro"] == "WN(sigma2=2e-09)"  # 2.0 substituted, then read as 2.0e-9


def test_named_sweep_reaches_report_summary_and_figures(config, tmp_path):
    from torchins import plots
    from torchins.study import load_study, report, run_study

    sc = load_scenario(config)
    out = tmp_path / "out"
    summary = run_study(sc, out, progress=False)
    assert not summary.failed
    text = report(out)
    data = load_study(out)
    assert data.is_categorical and [data.param(i) for i in data.instances] == NAMES
    # the tables name the instances (the navigation-error table: first column, the axis value)
    for name in NAMES:
        assert f"| {name} | true model | outage |" in text
    with open(out / "summary.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0])[:3] == ["filter", "instance", "imu"]
    assert {(r["instance"], r["imu"]) for r in rows} == {("0", NAMES[0]), ("1", NAMES[1])}
    for name in ("coverage_error.png", "nees.png"):
        assert (out / name).stat().st_size > 0
    # the heatmaps' instance axis: categorical, the names at positions 0..n-1 in instance order, linear
    t = np.arange(5.0)
    fig = plots.heatmaps(t, NAMES[::-1], {"a": np.zeros((2, 5))}, "x", plots.coverage_norm(0.7), "imu")
    ax = fig.axes[0]
    assert ax.get_yscale() == "linear"
    assert [lab.get_text() for lab in ax.get_yticklabels()] == NAMES[::-1]
    assert list(ax.get_yticks()) == [0.0, 1.0]
    fig = plots.nees_figure(t, {"a": np.ones((2, 5))}, NAMES, (0.5, 2.0), "imu")
    assert [lab.get_text() for lab in fig.axes[-1].get_yticklabels()] == NAMES
