"""Study report, its figures: the sweep's and the single study's figures and the navigation-error figures,
added to a `Doc` and written next to the report."""
from __future__ import annotations

__all__ = ["error_figures", "single_figures", "sweep_figures"]

import pathlib
from types import ModuleType

import numpy as np

from ..scenario.specs import CALIBRATED
from .report_data import CHANNELS, UNITS, StudyData, _f, _instance_label, _shown_instances, cell_stats, ratio, relative
from .report_text import Doc, _axis_label, _axis_model, _conclusion_tables, short_model


def error_figures(doc: Doc, data: StudyData, figdir: pathlib.Path, plots: ModuleType) -> None:
    """Plan view, predicted sigma envelope vs actual RMS, and error versus time per instance."""
    st = data.study
    outages = [tuple(o) for o in st.get("outages") or []]
    traj, why = data.trajectory()
    if traj is not None:
        plots.plan_view_figure(traj.t.numpy(), traj.p.numpy(), outages, path=figdir / "plan_view.png",
                               title=f"{st['name']}: reference trajectory {traj.name} (plan view)")
        doc.fig(figdir / "plan_view.png", "Plan view of the reference trajectory (east against north, equal "
                "scales), the parts flown in GNSS outages in red.")
    else:
        doc.p(f"No plan view: {why}.")
    shown = _shown_instances(data)
    rows, envelope = {}, {}
    envelope_of = shown[-1]  # in a sweep, the last instance: one row per filter stays readable
    for i in shown:
        per = {}
        for f in data.filters:
            c = data.cell(i, f)
            e = None if c is None else data.error_arrays(c)
            if e is None:
                continue
            names = [str(q) for q in e["err_quantities"]]
            per[f] = {q: (e["err_epoch_rms"][names.index(q)], e["err_epoch_p95"][names.index(q)])
                      for q, _, _ in plots.ERROR_PANELS}
            if i == envelope_of:
                k = [names.index(q) for q in ("pos_north", "pos_east", "pos_down", "att_x", "att_y", "att_z")]
                label = f if not data.is_sweep else f"{f}\n{_instance_label(data, i)}"
                envelope[label] = (e["err_epoch_rms"][k].T, np.sqrt(np.clip(e["predicted_var"], 0, None)))
        if per:
            rows[_instance_label(data, i)] = per
    if not rows:
        doc.p("No navigation-error figures: the cells hold neither error arrays nor full results "
              "(outputs.runs: true keeps them).")
        return
    t = data.times()
    plots.sigma_envelope_figure(t, envelope, outages, path=figdir / "sigma_envelope.png", title=st["name"])
    doc.fig(figdir / "sigma_envelope.png", "The filter's predicted 1-sigma and 3-sigma envelope (square root of "
            "its variance averaged over the runs) against the actual RMS error over the runs, per axis: position "
            "north, east, down and orientation about the body x, y, z axes (the components of Log(R_hat^T R)). "
            "An RMS above the 1-sigma line means the filter is over-confident on that axis"
            + (f"; {_instance_label(data, envelope_of)}, the sweep's last instance." if data.is_sweep else "."))
    n = len(data.instances)
    more = f" ({len(shown)} of {n} instances, evenly spread)" if len(shown) < n else ""
    plots.errors_vs_time_figure(t, rows, outages, path=figdir / "errors_vs_time.png",
                                title=f"{st['name']}: navigation error versus time, {st['n_runs']} runs")
    doc.fig(figdir / "errors_vs_time.png", "Horizontal and vertical position error and attitude error angle "
            "versus time per instance" + more + ": RMS over the runs (solid) and 95th percentile (dashed), one "
            "colour per filter (first calibration draw).")


def sweep_figures(doc: Doc, data: StudyData, figdir: pathlib.Path, plots: ModuleType) -> None:
    """A sweep's figures (true and fitted WVs of the instances, relative error and coverage error heatmaps over
    time and the swept parameter, NEES) and its tables, added to `doc`, the PNG files written into `figdir`;
    `plots` is `torchins.plots` (loaded by the caller, with matplotlib)."""
    st, inst = data.study, data.instances
    params = [data.param(i) for i in inst]  # numbers, or names (strings) on a categorical axis
    t, outage = data.t_rel(), data.outage
    level, alpha = st["level"], st["alpha"]
    filters = data.filters
    doc.h(2, "Figures")
    # wavelet variances of the true models (and fitted ones) on the gyro x channel
    fitted_cells = [f for f in filters if st["filters"][f] in CALIBRATED]
    if fitted_cells:
        tau = data.arrays(data.cell(inst[0], fitted_cells[0]) or next(iter(data.cells)))["wv_tau"]
        truth = data.stack(fitted_cells[0], "wv_truth")[:, 0]
        if np.isfinite(truth).all():
            fitted = {f: data.stack(f, "wv_filter")[:, 0] for f in fitted_cells}
            plots.wv_instances_figure(tau, truth, params, st["axis"], fitted=fitted, unit="rad/s",
                                          path=figdir / "wv_instances.png",
                                          title=f"{st['name']}: Haar WV of the gyro x models")
            doc.fig(figdir / "wv_instances.png", "Wavelet variances of the true gyro models of the instances "
                    "(left; highlighted ones in colour) and of the models fitted to their calibration recordings "
                    "(right), as in the paper's Figs. 4 and 9.")
    comp = st.get("compare")
    if comp and all(c in filters for c in comp):
        a, b = comp
        rp = relative(data, a, b, "position_mean") * 100
        ro = relative(data, a, b, "orientation_mean") * 100
        norm = plots.ratio_norm([rp, ro])
        plots.heatmaps(t, params, {plots.POSITION_MEAN: rp, plots.ORIENTATION_MEAN: ro},
                       f"error of {a} relative to {b} [%]", norm, _axis_label(st), outage=outage,
                       path=figdir / "relative_error.png",
                       title=f"{st['name']}: {a} / {b} mean error ({st['n_runs']} runs)")
        doc.fig(figdir / "relative_error.png", f"Mean absolute position error (over the runs and the N, E, D "
                f"axes) and orientation error (over the body axes) of {a} relative to {b} "
                "(100% = equal; above = worse), over time from the outage start (dashed lines: outage) and the "
                "instance parameter, as in the paper's Figs. 5, 6 and 10"
                + (" (first calibration draw; the tables give every draw)." if st.get("repeats", 1) > 1 else "."))
    cov = {f: (data.stack(f, "coverage") - level) * 100 for f in filters}
    band = data.arrays(next(iter(data.cells)))["coverage_band"]
    half = 100 * (band[1] - band[0]) / 2
    plots.heatmaps(t, params, cov, "coverage error [percentage points]",
                   plots.coverage_norm(level), _axis_label(st), outage=outage, path=figdir / "coverage_error.png",
                   title=f"{st['name']}: coverage error of the {level:.0%} ellipsoid (negative: over-confident)",
                   note=f"Monte-Carlo band: +-{half:.1f} points at N = {st['n_runs']}")
    doc.fig(figdir / "coverage_error.png", f"Coverage error (empirical coverage of the filter's {level:.0%} "
            f"confidence ellipsoid of position and orientation minus {level:.0%}; negative = over-confident; "
            f"+-{half:.1f} points is Monte-Carlo noise), as in the paper's Figs. 7, 8 and 11.")
    nees = {f: data.stack(f, "nees_mean") for f in filters}
    a0 = data.arrays(next(iter(data.cells)))
    plots.nees_figure(t, nees, params, tuple(a0["nees_bounds"]), _axis_label(st), outage=outage,
                      path=figdir / "nees.png", title=f"{st['name']}: average NEES", alpha=alpha,
                      n_runs=int(a0["n_runs"]))
    doc.fig(figdir / "nees.png", f"Average NEES over the runs per filter, one line per instance (colour: "
            f"{st['axis']}), with its two-sided {100 * (1 - alpha):.0f}% chi-square bounds.")

    doc.h(2, "Tables")
    _conclusion_tables(doc, data)
    header = [_axis_label(st), "filter", "mean abs. pos. err. (N, E, D avg.) before / outage [m]",
              "mean abs. att. err. (body axes avg.) before / outage [deg]",
              "NEES in bounds", "filter gyro model (x axis)"]
    body = []
    for i in inst:
        for f in filters:
            c = data.cell(i, f)
            if c is None:
                continue
            s = cell_stats(data, c)
            body.append([_f(data.param(i)), f, f"{_f(s.get('pos_before'))} / {_f(s.get('pos_outage'))}",
                         f"{_f(s.get('att_before'))} / {_f(s.get('att_outage'))}", f"{s['nees_inside']:.0%}",
                         _axis_model(data.cells[c]["filter_model"]["gyro"])])
    doc.table(header, body)


def single_figures(doc: Doc, data: StudyData, figdir: pathlib.Path, plots: ModuleType) -> None:
    """A single study's figures (mean errors, relative errors, the calibration WV), its summary table and its
    filter models, as `sweep_figures`."""
    st, filters = data.study, data.filters
    i = data.instances[0]
    level, alpha = st["level"], st["alpha"]
    sums = {f: data.arrays(data.cell(i, f)) for f in filters if data.cell(i, f)}
    doc.h(2, "Figures")
    plots.navigation_figure(sums, outages=[tuple(o) for o in st.get("outages") or []], path=figdir / "navigation.png",
                            level=level, alpha=alpha, title=f"{st['name']}: {st['n_runs']} runs")
    doc.fig(figdir / "navigation.png", "Mean absolute position error (over the runs and the N, E, D axes) and "
            "orientation error (over the body axes), average NEES with its "
            f"{100 * (1 - alpha):.0f}% bounds, and coverage of the {level:.0%} ellipsoid with its Monte-Carlo band.")
    comp = st.get("compare")
    if comp and all(c in sums for c in comp):
        a, b = comp
        sa, sb = sums[a], sums[b]
        ratios = [ratio(sa[k], sb[k]) for k in ("position_mean", "orientation_mean", "orientation_axis")]
        plots.relative_error_figure(sa["t_rel"], *ratios, f"{a} / {b}",
                                    outage=data.outage, path=figdir / "relative_error.png",
                                    title=f"{st['name']}: error of {a} relative to {b}")
        doc.fig(figdir / "relative_error.png", f"Mean absolute position and orientation error of {a} relative to {b} "
                "(100% = equal), orientation also per body axis, as in the paper's Fig. 13.")
    fitted = [f for f in filters if st["filters"][f] in CALIBRATED]
    if fitted:
        a0 = sums[fitted[0]]
        models = {f: sums[f]["wv_filter"] for f in fitted}
        if np.isfinite(a0["wv_truth"]).all():
            models = {"true model": a0["wv_truth"], **models}
        plots.wv_channels_figure(a0["wv_tau"], a0["wv_empirical"], (a0["wv_ci_low"], a0["wv_ci_high"]), models,
                                 CHANNELS, UNITS, path=figdir / "calibration_wv.png",
                                 title=f"{st['name']}: calibration recording and fitted models")
        doc.fig(figdir / "calibration_wv.png", "Haar wavelet variance of the calibration recording (red, "
                "95% interval shaded) and of the fitted models, per channel, as in the paper's Fig. 12.")
    doc.h(2, "Summary")
    header = ["filter", "mean abs. pos. err. (N, E, D avg.) before / outage [m]",
              "mean abs. att. err. (body axes avg.) before / outage [deg]", "NEES in bounds (above)",
              f"{level:.0%} coverage in band"]
    body = []
    for f, s in ((f, cell_stats(data, data.cell(i, f))) for f in sums):
        body.append([f, f"{_f(s.get('pos_before'))} / {_f(s.get('pos_outage'))}",
                     f"{_f(s.get('att_before'))} / {_f(s.get('att_outage'))}",
                     f"{s['nees_inside']:.0%} ({s['nees_over']:.0%})", f"{s['cov_inside']:.0%}"])
    doc.table(header, body)
    _conclusion_tables(doc, data)
    doc.h(2, "Filter models")
    doc.table(["filter", "gyro (x; y; z)", "accel (x; y; z)"],
              [[f] + [short_model(data.cells[data.cell(i, f)]["filter_model"][s]) for s in ("gyro", "accel")]
               for f in sums])
