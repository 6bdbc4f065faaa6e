"""Studies: cells written atomically and skipped on rerun, folder checks, common random numbers, statistics
against brute force, calibration data, executors, failures, reports, a store readable without torchins."""
import csv
import json
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
import torch
from scipy.stats import chi2

from torchins.calibration import wavelet_variance
from torchins.errors import TorchinsError
from torchins.scenario import load_scenario
from torchins.study import FuturesExecutor, Store, load_study, pipeline, raise_failures, report, run_study

SWEEP = {
    "name": "tiny",
    "trajectory": {"generator": "figure_eight", "duration": 12, "freq": 100},
    "gnss": {"rate": 1, "outages": [[5, 8]]},
    "instances": {"parameters": {"tau_c": [2.0, 200.0]}, "unit": "s"},
    "truth": {"gyro": "WN(sigma2=1e-6) + GM(tau_c={tau_c}, variance=1e-6)", "accel": "WN(sigma2=1e-4)"},
    "calibration": {"methods": ["gmwm"], "duration": 200, "gmwm": {"gyro": "WN + AR1", "accel": "WN", "n_starts": 20}},
    "filters": {"true": "truth", "same": {"gyro": "WN(sigma2=1e-6)", "accel": "WN(sigma2=1e-4)"},
                "again": {"gyro": "WN(sigma2=1e-6)", "accel": "WN(sigma2=1e-4)"}},
    "n_runs": 6,
    "seed": 3,
}


@pytest.fixture(scope="module")
def done(config, tmp_path_factory):
    """A finished study folder (2 instances x 4 filters)."""
    out = tmp_path_factory.mktemp("study") / "out"
    calls = []
    summary = run_study(load_scenario(config), out, progress=lambda d, t, eta: calls.append((d, t)))
    return out, summary, calls


def test_run_writes_every_cell_and_a_rerun_skips_them(config, done):
    out, summary, calls = done
    assert (summary.planned, summary.ran, summary.skipped, summary.failed) == (8, 8, 0, {})
    assert calls == [(k, 8) for k in range(1, 9)]  # progress after each cell
    store = Store(out)
    sc = load_scenario(config)
    assert all(store.finished(sc.cell_id(i, f, d), sc.digest) for i, f, d in sc.cells())
    assert not list(store.cells_dir.glob("*.tmp")) and not list(store.cells_dir.glob(".*"))
    again = run_study(sc, out, progress=False)
    assert (again.ran, again.skipped) == (0, 8)
    # a cell whose metadata is missing (killed before its last write) is run again, the others are not
    os.unlink(store.meta_path("i001-same"))
    before = store.arrays_path("i000-true").stat().st_mtime_ns
    third = run_study(sc, out, progress=False)
    assert (third.ran, third.skipped) == (1, 7)
    assert store.arrays_path("i000-true").stat().st_mtime_ns == before
    with open(out / "cells.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 8 and {r["status"] for r in rows} == {"ok"}
    assert sorted({float(r["tau_c"]) for r in rows}) == [2.0, 200.0]


def test_another_study_in_the_folder_is_refused_before_any_work(config, done, tmp_path):
    out, _, _ = done
    stamp = {p.name: p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file()}
    other = load_scenario(config, n_runs=7)
    with pytest.raises(TorchinsError, match=r"holds the results of another study \('tiny', digest .*--overwrite"):
        run_study(other, out, progress=False)
    assert {p.name: p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file()} == stamp
    (tmp_path / "foreign").mkdir()
    (tmp_path / "foreign" / "notes.txt").write_text("mine")
    with pytest.raises(TorchinsError, match="not empty and holds no study"):
        run_study(other, tmp_path / "foreign", progress=False)
    assert (tmp_path / "foreign" / "notes.txt").read_text() == "mine"


def test_overwrite_discards_only_study_files(config, tmp_path):
    sc = load_scenario(config, instances=[0], overrides=["filters={same: {gyro: 'WN(sigma2=1e-6)', accel: "
                                                         "'WN(sigma2=1e-4)'}}", "calibration={}", "n_runs=2"])
    out = tmp_path / "o"
    run_study(sc, out, progress=False)
    (out / "keep.txt").write_text("x")
    other = load_scenario(config, instances=[0], overrides=["filters={again: {gyro: 'WN(sigma2=2e-6)', accel: "
                                                            "'WN(sigma2=1e-4)'}}", "calibration={}", "n_runs=2"])
    run_study(other, out, progress=False, overwrite=True)
    assert sorted(p.name for p in (out / "cells").iterdir()) == ["i000-again.json", "i000-again.npz"]
    assert (out / "keep.txt").read_text() == "x"
    assert json.loads((out / "study.json").read_text())["digest"] == other.digest


def test_filters_share_the_noise_realisations(done):
    out, _, _ = done
    data = load_study(out)
    for i in (0, 1):
        same, again = data.arrays(data.cell(i, "same")), data.arrays(data.cell(i, "again"))
        for k in ("position_mean", "orientation_axis", "nees_mean", "coverage"):
            np.testing.assert_array_equal(same[k], again[k])  # same model, same noise: identical
        true = data.arrays(data.cell(i, "true"))
        # epoch 0 precedes any noise: the initial errors are the same draws for every filter
        np.testing.assert_array_equal(true["position_axis"][0], same["position_axis"][0])
        assert not np.array_equal(true["nees_mean"], same["nees_mean"])


def test_summary_statistics_match_brute_force(config):
    sc = load_scenario(config, instances=[1])
    arrays, meta, res = pipeline.run_cell(sc, 1, "true")
    pe, oe = res.position_error.numpy(), res.orientation_error.numpy()
    np.testing.assert_allclose(arrays["position_mean"], np.abs(pe).mean((0, 2)), rtol=1e-13)
    np.testing.assert_allclose(arrays["orientation_axis"], np.abs(oe).mean(0), rtol=1e-13)
    e = np.concatenate([pe, oe], -1)
    cov = res.covariance.numpy()
    nees = np.einsum("nei,nei->ne", e, np.linalg.solve(cov, e[..., None])[..., 0])
    np.testing.assert_allclose(arrays["nees_mean"], nees.mean(0), rtol=1e-9)
    np.testing.assert_array_equal(arrays["coverage"], (nees <= chi2.ppf(0.7, 6)).mean(0))
    N = sc.n_runs
    np.testing.assert_allclose(arrays["nees_bounds"], [chi2.ppf(0.025, 6 * N) / N, chi2.ppf(0.975, 6 * N) / N])
    np.testing.assert_allclose(arrays["predicted_sd"], np.sqrt(np.diagonal(cov, axis1=-2, axis2=-1)).mean(0))
    np.testing.assert_allclose(arrays["t_rel"], res.times.numpy() - 5.0)
    assert meta["filter_model"]["gyro"] == sc.truth_models[1].gyro.to_string()


def test_calibration_recording_is_a_sample_of_the_true_model(config):
    sc = load_scenario(config)
    d = pipeline.calibration_data(sc, 1)
    n = 200 * 100
    g = sc.truth_models[1].gyro.sample([0], n, seed=sc.seed, tag="calibration/gyro")[0].T.numpy()
    np.testing.assert_array_equal(d.x[:3], g)
    assert d.x.shape == (6, n)
    wv = wavelet_variance(d.x, 100.0)
    np.testing.assert_array_equal(d.wv.variance.numpy(), wv.variance.numpy())
    # the fit is of the configured structures, one per channel
    model, info, _ = pipeline.filter_model(sc, 1, "GMWM")
    assert [t.name for t in model.gyro.axes[0]] == ["WN", "AR1"] and [t.name for t in model.accel.axes[2]] == ["WN"]
    assert len(info["objective"]) == 6


def test_pool_executor_gives_the_serial_results(config, done, tmp_path):
    out, _, _ = done
    sc = load_scenario(config, overrides=["calibration={}", "filters={'true': truth, same: {gyro: 'WN(sigma2=1e-6)', "
                                          "accel: 'WN(sigma2=1e-4)'}}"])
    with ThreadPoolExecutor(max_workers=2) as pool:
        run_study(sc, tmp_path / "pool", executor=FuturesExecutor(pool), progress=False)
    a, b = load_study(out), load_study(tmp_path / "pool")
    assert sorted(b.cells) == ["i000-same", "i000-true", "i001-same", "i001-true"]
    for c in b.cells:
        for k, v in a.arrays(c).items():
            np.testing.assert_array_equal(v, b.arrays(c)[k], err_msg=f"{c}: {k}")


def test_failed_cells_are_recorded_reported_and_retried(config, tmp_path, monkeypatch):
    sc = load_scenario(config, instances=[0], overrides=["calibration={}", "filters={a: truth, b: truth}", "n_runs=2"])
    real = pipeline.run_cell

    def flaky(sc_, i, name, progress=None, draw=None, **kw):
        if name == "b":
            raise TorchinsError("monte_carlo: replicate 1 diverged")
        return real(sc_, i, name, progress, draw, **kw)

    monkeypatch.setattr(pipeline, "run_cell", flaky)
    out = tmp_path / "f"
    summary = run_study(sc, out, progress=False)
    assert summary.failed == {"i000-b": "TorchinsError: monte_carlo: replicate 1 diverged"}
    with pytest.raises(TorchinsError, match=r"1 of 2 cells failed \(first: i000-b: .*diverged\)"):
        raise_failures(summary)
    text = report(out)
    assert "## Failed cells" in text and "diverged" in text
    monkeypatch.setattr(pipeline, "run_cell", real)
    again = run_study(sc, out, progress=False)
    assert (again.ran, again.failed) == (1, {})


def test_report_is_markdown_and_self_contained_html(done):
    out, _, _ = done
    text = report(out)
    for name in ("coverage_error.png", "nees.png", "relative_error.png"):
        assert (out / name).stat().st_size > 10_000, name
    assert "| tau_c [s] | filter |" in text and "(coverage_error.png)" in text
    html = (out / "report.html").read_text()
    assert html.count("data:image/png;base64,") == text.count("![")
    assert "src=\"http" not in html and "<table>" in html
    assert (out / "report.md").read_text() == text


def test_store_reads_with_numpy_alone(done):
    out, _, _ = done
    code = (
        "import csv, json, sys, numpy as np\n"
        f"root = {str(out)!r}\n"
        "rows = list(csv.DictReader(open(root + '/cells.csv')))\n"
        "for r in rows:\n"
        "    z = np.load(root + '/cells/' + r['cell'] + '.npz', allow_pickle=False)\n"
        "    m = json.load(open(root + '/cells/' + r['cell'] + '.json'))\n"
        "    assert z['position_mean'].shape == z['times'].shape and m['status'] == 'ok'\n"
        "assert 'torchins' not in sys.modules and 'torch' not in sys.modules\n"
        "print(len(rows))\n"
    )
    r = subprocess.run([sys.executable, "-I", "-c", code], capture_output=True, text=True, cwd="/", timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "8"


def test_long_correlation_times_are_bounded_at_the_recording_length():
    from torchins.processes import AR1, WN
    from torchins.statespace import ImuModel

    freq, cap = 100.0, 600.0
    long = AR1(phi=1 - 1e-12, sigma2=1e-13)
    model = ImuModel(gyro=WN(1e-12) + long, accel=[WN(1e-9), WN(1e-9) + AR1.from_tau_variance(10.0, 1e-6, freq), WN(1e-9)])
    assert len(pipeline.long_memory_warnings(model, int(cap * freq), freq)) == 3  # the 3 gyro axes
    bounded, notes = pipeline.bound_correlation_times(model, cap, freq)
    assert len(notes) == 3 and pipeline.long_memory_warnings(bounded, int(cap * freq), freq) == []
    b = bounded.gyro.axes[0].terms[1]
    assert float(b.phi) == pytest.approx(np.exp(-1 / (cap * freq)), rel=1e-15) and float(b.sigma2) == 1e-13
    assert float(b.variance) == pytest.approx(1e-13 / (1 - np.exp(-2 / (cap * freq))), rel=1e-12)
    assert bounded.accel == model.accel  # shorter correlation times are kept as fitted
    # well below the bound both are the same random walk to the wavelet variance
    tau = torch.tensor([2.0, 8.0, 64.0, 512.0])
    np.testing.assert_allclose(b.haar_wv(tau).numpy(), long.haar_wv(tau).numpy(), rtol=2e-2)


def test_process_pool_workers_rebuild_the_study_from_the_task(config, done, tmp_path):
    """A spawned worker knows nothing of this process: it validates the task's config again and writes its cell."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    out, _, _ = done
    sc = load_scenario(config, instances=[1], overrides=["filters={same: {gyro: 'WN(sigma2=1e-6)', accel: "
                                                         "'WN(sigma2=1e-4)'}}", "calibration={}"])
    with ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn")) as pool:
        summary = run_study(sc, tmp_path / "proc", executor=FuturesExecutor(pool), progress=False)
    assert (summary.ran, summary.failed) == (1, {})
    a, b = load_study(out), load_study(tmp_path / "proc")
    for k in ("position_mean", "nees_mean", "coverage"):
        np.testing.assert_array_equal(a.arrays("i001-same")[k], b.arrays("i001-same")[k])
