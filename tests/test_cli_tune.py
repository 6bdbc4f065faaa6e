"""The experimental `torchins tune` subcommand: bad input in one line, and its held-out comparison of the tuned,
starting and true models (checked against `torchins.monte_carlo` on the same replicates)."""
import math
import pathlib

import numpy as np
import pytest
from scipy.stats import chi2

from torchins import generators
from torchins.aiding import GNSS
from torchins.cli import main
from torchins.ekf import InitialError
from torchins.metrics import nees
from torchins.montecarlo import monte_carlo
from torchins.options import RunOptions
from torchins.statespace import ImuModel
from torchins.tuning import TuningProblem
from torchins.tuning.train import heldout_comparison, heldout_table

ROOT = pathlib.Path(__file__).resolve().parent.parent


def test_tune_without_a_tuning_section_is_a_one_line_error(capsys):
    assert main(["tune", str(ROOT / "configs" / "quickstart.yaml"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("torchins: error:") and "tuning: missing required section" in err[0]


def test_tune_on_a_missing_file_is_a_one_line_error(capsys, tmp_path):
    assert main(["tune", str(tmp_path / "absent.yaml")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "absent.yaml" in err[0]


def _tiny_tuning(tmp_path, **tuning):
    import yaml

    cfg = {"name": "tiny", "trajectory": {"generator": "figure_eight", "duration": 4, "freq": 20},
           "truth": {"gyro": "WN(sigma2=1e-6)", "accel": "WN(sigma2=1e-4)"}, "filters": {"true": "truth"},
           "tuning": {"init": {"gyro": "WN(sigma2=1e-5) + AR1(phi=0.9, sigma2=1e-8)", "accel": "WN(sigma2=1e-4)"},
                      "tie_axes": True, "iterations": 1, "train": {"runs": 2}, "validation": {"runs": 2}, **tuning}}
    path = tmp_path / "tune.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


PARAMETERS = "gyro.xyz.WN[0].sigma2, gyro.xyz.AR1[0].phi, gyro.xyz.AR1[0].variance, accel.xyz.WN[0].sigma2"


def test_a_learn_pattern_matching_nothing_names_the_field_and_the_parameters(capsys, tmp_path):
    path = _tiny_tuning(tmp_path, learn=["gyro.*", "gyro.x.*"])
    assert main(["tune", str(path), "--quiet", "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"torchins: error: {path}: tuning.learn: pattern 'gyro.x.*' matches no parameter: expected "
                   f"patterns over the model's parameters: {PARAMETERS}"]
    path = _tiny_tuning(tmp_path, learn=["gyro.*"], freeze=["gyro.*"])
    assert main(["tune", str(path), "--quiet", "--out", str(tmp_path / "out")]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert "tuning.freeze: ['gyro.*'] freezes every parameter that learn selects" in line and PARAMETERS in line
    assert not (tmp_path / "out").exists()


def test_tune_writes_and_prints_a_heldout_comparison_on_fresh_replicates(capsys, tmp_path):
    path = _tiny_tuning(tmp_path, heldout={"runs": 3, "seed": 5})
    assert main(["tune", str(path), "--quiet", "--out", str(tmp_path / "out")]) == 0
    out = capsys.readouterr().out
    text = (tmp_path / "out" / "heldout.md").read_text()
    rows = [line for line in text.splitlines() if line.startswith("| ")]
    assert [r.split(" | ")[0] for r in rows] == ["| model", "| start", "| tuned", "| true"]
    assert all(r.count(" | ") == rows[0].count(" | ") for r in rows)
    # 1 iteration of 2 training runs (ids 0..1, then 2..3 allowed), 2 validation runs: held-out ids from 4 on
    assert "replicates 4..6 (seed 5, 3 runs" in text and "over the flight (no outage)" in text
    assert rows[2] in out and "heldout.md" in out


def test_tune_from_the_gmwm_fit_compares_with_that_fit(capsys, tmp_path):
    import yaml

    path = _tiny_tuning(tmp_path, init="gmwm", structure={"gyro": "WN", "accel": "WN"}, learn=["gyro.*"],
                        heldout={"runs": 2})
    cfg = yaml.safe_load(path.read_text())
    cfg["calibration"] = {"methods": ["gmwm"], "duration": 600, "gmwm": {"gyro": "WN", "accel": "WN"}}
    path.write_text(yaml.safe_dump(cfg))
    assert main(["tune", str(path), "--quiet", "--out", str(tmp_path / "out")]) == 0, capsys.readouterr().err
    text = (tmp_path / "out" / "heldout.md").read_text()
    assert text.startswith("# tiny: held-out comparison (start: gmwm (synthetic static series")
    start = yaml.safe_load((tmp_path / "out" / "tuned_model.yaml").read_text())["start"]
    # the GMWM fit of 600 s of the true white noise: close to the truth's variances (1e-6 and 1e-4 per sample)
    wn = float(start["gyro"].split("sigma2=")[1].rstrip(")"))
    assert abs(wn / 1e-6 - 1) < 0.05
    assert "| true |" in text


def test_a_heldout_seed_shared_with_training_is_a_one_line_error(capsys, tmp_path):
    path = _tiny_tuning(tmp_path, heldout={"seed": 1})
    assert main(["tune", str(path), "--quiet", "--out", str(tmp_path / "out")]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert "tuning.heldout.seed: got 1, the train.seed: expected a seed of its own" in line
    assert not (tmp_path / "out").exists()


def test_heldout_comparison_equals_a_direct_computation_on_monte_carlo_runs():
    traj = generators.figure_eight(duration=8.0, freq=50.0)
    gnss = GNSS(outages=[(3.0, 6.0)])
    truth = ImuModel(gyro="WN(sigma2=1e-6) + AR1(phi=0.99, sigma2=1e-8)", accel="WN(sigma2=1e-4)")
    start = ImuModel(gyro="WN(sigma2=1e-4)", accel="WN(sigma2=1e-2)")
    models = {"start": start, "true": truth}
    ids, seed = range(5, 11), 7
    cmp = heldout_comparison(TuningProblem(traj, gnss, truth, p0=InitialError()), models, ["nll"], ids, seed)
    assert cmp["window"] == "outage" and cmp["ids"] == (5, 10) and cmp["runs"] == 6
    per_run = {}
    for label, model in models.items():
        ref = monte_carlo(traj, truth=truth, filter_model=model, aiding=gnss, n_runs=6, seed=seed,
                          options=RunOptions(first_run=5, progress=False))
        t = ref.times.numpy()
        w = (t >= 3.0) & (t < 6.0)
        q = nees(ref).numpy()
        L = np.linalg.cholesky(ref.covariance.numpy())
        nll = 0.5 * (q + 2 * np.log(np.diagonal(L, axis1=-2, axis2=-1)).sum(-1) + 6 * math.log(2 * math.pi))
        per_run[label] = {"nll": nll.mean(1), "position": np.linalg.norm(ref.position_error.numpy(), axis=-1)[:, w].mean(1),
                          "attitude": np.degrees(np.linalg.norm(ref.orientation_error.numpy(), axis=-1))[:, w].mean(1),
                          "nees": q[:, w].mean(1), "coverage": (q <= chi2.ppf(0.95, 6))[:, w].mean(1)}
    z = 1.959963984540054
    for row in cmp["rows"]:
        mine = per_run[row["model"]]
        for key, x in mine.items():
            se = x.std(ddof=1) / math.sqrt(x.size)
            assert row["stats"][key] == pytest.approx((x.mean(), x.mean() - z * se, x.mean() + z * se),
                                                      rel=1e-7, abs=1e-12), (row["model"], key)
        a, b = mine["position"], per_run["start"]["position"]
        var = np.var(a, ddof=1) / a.mean() ** 2 + np.var(b, ddof=1) / b.mean() ** 2 \
            - 2 * np.cov(a, b)[0, 1] / (a.mean() * b.mean())
        r = a.mean() / b.mean()
        expect = (r, r * math.exp(-z * math.sqrt(max(var, 0) / a.size)), r * math.exp(z * math.sqrt(max(var, 0) / a.size)))
        assert row["vs"]["position"] == pytest.approx(expect, rel=1e-7, abs=1e-12)
        d = mine["coverage"] - per_run["start"]["coverage"]
        assert row["vs"]["coverage"][0] == pytest.approx(d.mean(), abs=1e-12)
    # white noises 100x the truth's overstate the filter's uncertainty: its NEES is below the true model's
    assert cmp["rows"][0]["stats"]["nees"][0] < cmp["rows"][1]["stats"]["nees"][0]
    table = heldout_table(cmp)
    assert "in the GNSS outages" in table and table.count("\n| ") == 3
