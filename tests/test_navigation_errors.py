"""Navigation errors and their statistics: components against direct NumPy, closed forms of Gaussian errors
(RMS -> sigma, CEP of a circular normal), interval coverage (bounds from the sampling laws), tidy tables."""
import csv
import io
import math

import numpy as np
import pytest
import torch
from scipy.stats import binom

from torchins import navigation_errors as ne
from torchins import so3
from torchins.errors import TorchinsError
from torchins.results import MonteCarloResult


def result_of(p, v=None, d=None, cov=None, times=None):
    """A MonteCarloResult holding position errors p (N, E, 3) m and optionally velocity, orientation errors."""
    N, E, _ = p.shape
    zeros = np.zeros((N, E, 3))
    cov = np.broadcast_to(np.eye(6), (N, E, 6, 6)).copy() if cov is None else cov
    z = torch.zeros(N, E, 0)
    return MonteCarloResult(times=torch.arange(E, dtype=torch.float64) if times is None else torch.as_tensor(times),
                            run_ids=torch.arange(N), position_error=torch.tensor(p),
                            velocity_error=torch.tensor(zeros if v is None else v),
                            orientation_error=torch.tensor(zeros if d is None else d), covariance=torch.tensor(cov),
                            sensor_states=z, sensor_variances=z)


def test_components_are_the_direct_numpy_quantities():
    rng = np.random.default_rng(1)
    p, v, d = (rng.standard_normal((5, 4, 3)) * s for s in (2.0, 0.1, 0.01))
    c = ne.components(result_of(p, v, d))
    np.testing.assert_allclose(c["pos_horizontal"], np.sqrt(p[..., 0] ** 2 + p[..., 1] ** 2))
    np.testing.assert_allclose(c["pos_vertical"], np.abs(p[..., 2]))
    np.testing.assert_allclose(c["pos_3d"], np.sqrt((p**2).sum(-1)))
    np.testing.assert_allclose(c["pos_mean_abs_axes"], np.abs(p).sum(-1) / 3)
    np.testing.assert_allclose(c["vel_east"], v[..., 1])
    np.testing.assert_allclose(c["vel_horizontal"], np.sqrt(v[..., 0] ** 2 + v[..., 1] ** 2))
    np.testing.assert_allclose(c["att_z"], d[..., 2])
    np.testing.assert_allclose(c["att_3d"], np.sqrt((d**2).sum(-1)))
    assert "att_roll" not in c


def test_roll_pitch_yaw_errors_are_euler_differences_wrapped():
    # reference attitudes far from level, one with yaw near pi so that the estimate's yaw wraps around
    rpy = torch.tensor([[0.4, -0.3, 3.1], [-0.2, 0.6, -1.0], [0.0, 0.0, 0.5]], dtype=torch.float64)
    off = torch.tensor([[0.01, -0.02, 0.1], [-0.03, 0.005, -0.04], [0.2, 0.1, -0.3]], dtype=torch.float64)
    R, R_hat = so3.euler_to_matrix(rpy), so3.euler_to_matrix(rpy + off)
    d = so3.log(R_hat.transpose(-1, -2) @ R)  # the stored orientation error
    c = ne.components(result_of(np.zeros((1, 3, 3)), d=d[None].numpy()), attitude=R)
    got = np.stack([c["att_roll"][0], c["att_pitch"][0], c["att_yaw"][0]], -1)
    np.testing.assert_allclose(got, off.numpy(), atol=1e-12)
    # level reference: the body-axis errors are minus the Euler errors to first order
    lvl = so3.euler_to_matrix(torch.tensor([[0.0, 0.0, 2.0]], dtype=torch.float64))
    small = torch.tensor([[[1e-4, -2e-4, 3e-4]]], dtype=torch.float64)
    c = ne.components(result_of(np.zeros((1, 1, 3)), d=small.numpy()), attitude=lvl)
    np.testing.assert_allclose([c[k][0, 0] for k in ("att_roll", "att_pitch", "att_yaw")], -small[0, 0], rtol=1e-3)
    with pytest.raises(TorchinsError, match="attitude"):
        ne.components(result_of(np.zeros((1, 2, 3))), attitude=lvl)


def test_rms_of_gaussian_errors_tends_to_sigma_and_its_interval_covers_it():
    sigma, N = 2.0, 20_000
    x = np.random.default_rng(2).normal(0.0, sigma, (N, 1))
    v, lo, hi = ne.rms_interval(x**2)[:, 0]
    # sd of the sample RMS of a normal: sigma / sqrt(2N)
    assert abs(v - sigma) < 4 * sigma / math.sqrt(2 * N)
    assert lo < v < hi and abs((hi - lo) / 2 - 1.96 * sigma / math.sqrt(2 * N)) < 0.05 * (hi - lo)
    # coverage over 2000 independent studies of 200 runs (one column each): 95% within its binomial band
    xs = np.random.default_rng(3).normal(0.0, sigma, (200, 2000))
    v, lo, hi = ne.rms_interval(xs**2)
    cover = np.mean((lo <= sigma) & (sigma <= hi))
    assert abs(cover - 0.95) < 4 * math.sqrt(0.95 * 0.05 / 2000)


def test_mean_interval_covers_a_known_bias():
    xs = np.random.default_rng(4).normal(0.3, 1.5, (100, 2000))
    v, lo, hi = ne.mean_interval(xs)
    assert abs(v.mean() - 0.3) < 4 * 1.5 / math.sqrt(100 * 2000)
    assert abs(np.mean((lo <= 0.3) & (0.3 <= hi)) - 0.95) < 4 * math.sqrt(0.95 * 0.05 / 2000)


@pytest.mark.parametrize("q,closed", [(0.5, math.sqrt(2 * math.log(2))), (0.95, math.sqrt(-2 * math.log(0.05)))])
def test_cep_of_a_circular_normal(q, closed):
    sigma, N = 3.0, 20_000
    p = np.zeros((N, 1, 3))
    p[..., :2] = np.random.default_rng(5).normal(0.0, sigma, (N, 1, 2))
    stats = ne.epoch_statistics(ne.components(result_of(p))["pos_horizontal"], "pos_horizontal")
    v, lo, hi = stats[f"cep{round(q * 100)}"][:, 0]
    r = closed * sigma
    dens = r / sigma**2 * math.exp(-(r**2) / (2 * sigma**2))  # Rayleigh density at the quantile
    sd = math.sqrt(q * (1 - q) / N) / dens  # asymptotic sd of the sample quantile
    assert abs(v - r) < 4 * sd
    assert lo <= r <= hi and lo < v < hi


def test_percentile_interval_coverage_is_at_least_the_level():
    for n, q in ((200, 0.95), (40, 0.5), (1000, 0.95)):
        lr, ur = ne.order_statistic_ranks(n, q)
        # exact coverage of [x_(l), x_(u)]: P(l <= B <= u - 1), B ~ Binomial(n, q)
        exact = binom.cdf(ur - 1, n, q) - binom.cdf(lr - 1, n, q)
        assert exact >= 0.95 and binom.cdf(lr - 1, n, q) < 0.025 and binom.sf(ur - 1, n, q) <= 0.025
    xs = np.random.default_rng(6).exponential(1.0, (200, 3000))
    true = -math.log(1 - 0.95)
    v, lo, hi = ne.percentile_interval(xs, 0.95)
    cover = np.mean((lo <= true) & (true <= hi))
    lr, ur = ne.order_statistic_ranks(200, 0.95)
    exact = binom.cdf(ur - 1, 200, 0.95) - binom.cdf(lr - 1, 200, 0.95)
    assert abs(cover - exact) < 4 * math.sqrt(exact * (1 - exact) / 3000)
    # too few runs to bound the 95th percentile from above: hi is infinite, never a made-up number
    v, lo, hi = ne.percentile_interval(np.arange(1.0, 7.0)[:, None], 0.95)
    assert np.isinf(hi[0]) and lo[0] >= 1 and v[0] == np.percentile(np.arange(1.0, 7.0), 95)


def test_window_statistics_against_direct_numpy():
    rng = np.random.default_rng(7)
    x = rng.normal(0.2, 1.0, (50, 10))
    mask = np.zeros(10, bool)
    mask[3:8] = True
    s = ne.window_statistics(x, {"w": mask}, "pos_north")["w"]
    np.testing.assert_allclose(s["mean"][0], x[:, mask].mean())
    np.testing.assert_allclose(s["rms"][0], np.sqrt((x[:, mask] ** 2).mean()))
    per_run_rms = np.sqrt((x[:, mask] ** 2).mean(1))
    np.testing.assert_allclose(s["p95"][0], np.percentile(per_run_rms, 95))
    np.testing.assert_allclose(s["p50"][0], np.median(per_run_rms))
    m = x[:, mask].mean(1)
    np.testing.assert_allclose(s["mean"][1:], m.mean() + np.array([-1, 1]) * 1.959964 * m.std(ddof=1) / np.sqrt(50),
                               rtol=1e-6)


def test_summary_table_rows_csv_and_study_arrays_agree():
    rng = np.random.default_rng(8)
    p, v, d = rng.normal(0, 1, (30, 12, 3)), rng.normal(0, 0.1, (30, 12, 3)), rng.normal(0, 0.01, (30, 12, 3))
    p[4], v[4], d[4] = np.nan, np.nan, np.nan  # a diverged run is left out
    res = result_of(p, v, d)
    windows = {"early": (0.0, 6.0), "late": (6.0, 12.0)}
    rows = res.summary_table(windows, filter="A", instance=0)
    assert {r["window"] for r in rows} == {"early", "late"}
    qs = {(r["quantity"], r["statistic"]) for r in rows}
    assert ("pos_horizontal", "cep95") in qs and ("pos_horizontal", "p95") not in qs and ("att_z", "p50") in qs
    keep = np.arange(30) != 4
    row = next(r for r in rows if (r["window"], r["quantity"], r["statistic"]) == ("late", "pos_vertical", "rms"))
    assert row["unit"] == "m" and math.isclose(row["value"], np.sqrt((p[keep, 6:, 2] ** 2).mean()))
    att = next(r for r in rows if (r["window"], r["quantity"], r["statistic"]) == ("early", "att_3d", "mean"))
    assert att["unit"] == "deg"
    assert math.isclose(att["value"], np.degrees(np.linalg.norm(d[keep, :6], axis=-1).mean()))
    assert all(r["lo"] <= r["value"] <= r["hi"] for r in rows)
    text = ne.write_csv(rows)
    back = list(csv.DictReader(io.StringIO(text)))
    assert tuple(back[0]) == ne.COLUMNS and len(back) == len(rows)
    assert math.isclose(float(back[0]["value"]), rows[0]["value"], rel_tol=1e-5)
    # the study cell's arrays give the same rows
    masks = {k: (res.times.numpy() >= a) & (res.times.numpy() < b) for k, (a, b) in windows.items()}
    arrays = ne.study_arrays(res, masks, diverged=~keep)
    again = ne.rows_from_study_arrays(arrays, list(masks), filter="A", instance=0)
    for r, s in zip(rows, again):
        assert r["quantity"] == s["quantity"] and r["statistic"] == s["statistic"]
        np.testing.assert_allclose([r["value"], r["lo"], r["hi"]], [s["value"], s["lo"], s["hi"]], rtol=1e-12)
    np.testing.assert_allclose(arrays["predicted_var"], np.ones((12, 6)))
    np.testing.assert_allclose(arrays["err_epoch_rms"][0], np.sqrt((p[keep, :, 0] ** 2).mean(0)))


def test_bad_windows_and_levels_are_named():
    res = result_of(np.zeros((3, 4, 3)))
    with pytest.raises(TorchinsError, match="windows\\['w'\\]"):
        res.summary_table({"w": (10.0, 20.0)})
    with pytest.raises(TorchinsError, match="windows\\['w'\\]"):
        res.summary_table({"w": "outage"})
    with pytest.raises(TorchinsError, match="level"):
        res.summary_table(level=95)
    with pytest.raises(TorchinsError, match="angle_unit"):
        res.summary_table(angle_unit="grad")
