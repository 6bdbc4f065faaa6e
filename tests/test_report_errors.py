"""Study reports: summary.csv against direct NumPy on the stored full results, the conclusion first, the new
figures written, and a report of cells without full results that says what is missing."""
import csv
import math

import numpy as np
import pytest

from torchins import navigation_errors as ne
from torchins.results import MonteCarloResult
from torchins.scenario import load_scenario
from torchins.study import report, run_study

SINGLE = {
    "name": "errs",
    "trajectory": {"generator": "figure_eight", "duration": 12, "freq": 100},
    "gnss": {"rate": 1, "outages": [[5, 8]]},
    "truth": {"gyro": "WN(sigma2=1e-6) + GM(tau_c=20, variance=1e-6)", "accel": "WN(sigma2=1e-4)"},
    "filters": {"true": "truth", "white": {"gyro": "WN(sigma2=1e-6)", "accel": "WN(sigma2=1e-4)"}},
    "n_runs": 30,
    "seed": 5,
    "outputs": {"runs": True, "windows": {"converge": 2, "after": 3}},
}


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    import yaml

    root = tmp_path_factory.mktemp("errs")
    cfg = root / "errs.yaml"
    cfg.write_text(yaml.safe_dump(SINGLE))
    out = root / "out"
    run_study(load_scenario(cfg), out, progress=False)
    return out, report(out)


def test_summary_csv_matches_direct_numpy_on_the_stored_results(study):
    out, _ = study
    with open(out / "summary.csv") as f:
        rows = list(csv.DictReader(f))
    assert tuple(rows[0]) == ne.COLUMNS
    assert {r["filter"] for r in rows} == {"true", "white"} and {r["window"] for r in rows} == {
        "before", "outage", "after"}
    res = MonteCarloResult.load(out / "cells" / "white.result.npz")
    t = res.times.numpy()
    m = (t >= 5) & (t < 8)
    p = res.position_error.numpy()[:, m]
    h = np.hypot(p[..., 0], p[..., 1])

    def row(q, s, w="outage", f="white"):
        return next(r for r in rows if (r["filter"], r["window"], r["quantity"], r["statistic"]) == (f, w, q, s))

    assert math.isclose(float(row("pos_horizontal", "rms")["value"]), np.sqrt((h**2).mean()), rel_tol=1e-5)
    assert math.isclose(float(row("pos_horizontal", "cep95")["value"]),
                        np.percentile(np.sqrt((h**2).mean(1)), 95), rel_tol=1e-5)
    assert math.isclose(float(row("pos_down", "mean")["value"]), p[..., 2].mean(), rel_tol=1e-5, abs_tol=1e-9)
    # roll, pitch, yaw from the rebuilt reference trajectory; attitude in degrees
    yaw = row("att_yaw", "rms")
    assert yaw["unit"] == "deg" and float(yaw["lo"]) <= float(yaw["value"]) <= float(yaw["hi"])
    d = res.orientation_error.numpy()[:, m]
    assert math.isclose(float(row("att_3d", "rms")["value"]), np.degrees(np.sqrt((d**2).sum(-1).mean())),
                        rel_tol=1e-5)
    assert "RMS over runs and window epochs of the horizontal position error" in row("pos_horizontal", "rms")[
        "definition"]


def test_report_starts_with_its_conclusion_and_writes_the_new_figures(study):
    out, text = study
    lines = [x for x in text.splitlines() if x.strip()]
    assert lines[0].startswith("# ") and lines[1].startswith("**Conclusion.** true / white:")
    assert "mean abs. over runs and N, E, D" in lines[1]
    for name in ("sigma_envelope.png", "errors_vs_time.png", "plan_view.png", "navigation.png"):
        assert (out / name).stat().st_size > 20_000, name
        assert f"]({name})" in text
    assert "| filter | window | horizontal RMS [m] | CEP50 [m] | CEP95 [m] |" in text
    assert "mean abs. pos. err. (N, E, D avg.) before / outage [m]" in text


def test_report_of_cells_without_full_results_has_the_navigation_errors(tmp_path):
    """A study that keeps no runs (`outputs.runs: false`) stores each cell's error statistics, so its report
    still has the navigation-error table, figures and CSV."""
    import yaml

    cfg = tmp_path / "lean.yaml"
    cfg.write_text(yaml.safe_dump(dict(SINGLE, outputs={"runs": False}, n_runs=4)))
    out = tmp_path / "out"
    run_study(load_scenario(cfg), out, progress=False)
    text = report(out)
    assert "No navigation-error figures" not in text and (out / "sigma_envelope.png").is_file()
    assert (out / "plan_view.png").is_file() and not list((out / "cells").glob("*.result.npz"))
    with open(out / "summary.csv") as f:
        lines = f.read().strip().splitlines()
    assert lines[0] == ",".join(ne.COLUMNS) and len(lines) > 1


def test_one_filter_concludes_with_its_horizontal_errors(tmp_path):
    import yaml

    cfg = tmp_path / "one.yaml"
    cfg.write_text(yaml.safe_dump(dict(SINGLE, filters={"true": "truth"}, n_runs=8)))
    out = tmp_path / "out"
    run_study(load_scenario(cfg), out, progress=False)
    line = [x for x in report(out).splitlines() if x.strip()][1]
    with open(out / "summary.csv") as f:
        rows = {(r["window"], r["quantity"], r["statistic"]): r for r in csv.DictReader(f)}
    rms, cep = rows[("outage", "pos_horizontal", "rms")], rows[("outage", "pos_horizontal", "cep95")]
    assert line == (f"**Conclusion.** true: horizontal RMS error {float(rms['value']):.3g} m ({float(rms['lo']):.3g} "
                    f"to {float(rms['hi']):.3g}), CEP95 {float(cep['value']):.3g} m (outage window, 95% Monte-Carlo "
                    "intervals).")


def test_stored_error_arrays_give_the_report_of_full_results(study, tmp_path, monkeypatch):
    """A cell storing `navigation_errors.study_arrays` (as the cell runner can) reports as one keeping its full
    result."""
    import yaml

    from torchins.study import pipeline
    from torchins.study.uncertainty import window_masks

    real = pipeline.run_cell

    def with_errors(sc, instance, name, progress=None, draw=None, **kw):
        arrays, meta, res = real(sc, instance, name, progress, draw, **kw)
        masks = window_masks(res.times.numpy(), [(o.start, o.end) for o in sc.gnss.outages], **sc.outputs["windows"])
        diverged = np.isfinite(arrays["diverged_at"])
        arrays.update(ne.study_arrays(res, masks, attitude=ne.reference_attitude(sc.trajectory, res.times),
                                      diverged=diverged))
        return arrays, meta, res

    monkeypatch.setattr(pipeline, "run_cell", with_errors)
    cfg = tmp_path / "errs.yaml"
    cfg.write_text(yaml.safe_dump(dict(SINGLE, outputs=dict(SINGLE["outputs"], runs=False))))
    out = tmp_path / "out"
    run_study(load_scenario(cfg), out, progress=False)
    report(out)
    assert (out / "summary.csv").read_text() == (study[0] / "summary.csv").read_text()


def test_write_figures_of_results_with_a_plan_view(study, tmp_path):
    from torchins import generators, plots

    out, _ = study
    res = {f: MonteCarloResult.load(out / "cells" / f"{f}.result.npz") for f in ("true", "white")}
    traj = generators.figure_eight(duration=12, freq=100)
    paths = plots.write_figures(res, tmp_path / "figs", trajectory=traj, outages=[(5, 8)], title="errs")
    assert [p.name for p in paths] == ["sigma_envelope.png", "errors_vs_time.png", "plan_view.png"]
    assert all(p.stat().st_size > 20_000 for p in paths)
