"""Study report: figures and summary tables from a study folder, as Markdown and a self-contained HTML page.

`report(out)` reads only the store (`torchins.study.store`), so it can be rerun at any time, also while or
after a study runs elsewhere; it writes the figures `out/*.png` and the tidy table `out/summary.csv` (names in
`FIGURES`; a sweep's has a column after `instance`, named after the axis parameter, holding its value),
`out/report.md` and `out/report.html` (the same content, figures embedded as PNG data) and returns the Markdown
text. The plan view and the roll / pitch / yaw errors need the reference trajectory, rebuilt from
the study's validated configuration; where that fails (its data moved) the report says so and goes on.

Navigation errors (`torchins.navigation_errors`: NED, horizontal, vertical, velocity, attitude; RMS, mean,
percentiles, CEP with Monte-Carlo intervals) come from a cell's stored `err_*` arrays, or, for cells written
without them, from its full result (`outputs.runs: true`); cells with neither get no such rows or figures.

Windows used by the tables (`torchins.study.uncertainty`): "before" from `outputs.windows.converge` s after the
start to the first outage, "outage", and "after" (`outputs.windows.after` s after each outage). Every ratio and
coverage error in the tables is a window mean with its 95% Monte-Carlo interval (from the per-run window means
stored with each cell); with repeated calibration draws, the median and range over the draws, and how many draws
are significant each way.

Modules: `report_data` (loading and statistics), `report_text` (text, tables and the `Doc` renderer),
`report_figures` (figures); this one puts them together and keeps their public names.
"""
from __future__ import annotations

__all__ = ["CHANNELS", "DEG", "Doc", "ERROR_COLUMNS", "FIGURES", "MAX_ROWS", "StudyData", "UNITS", "cell_stats",
           "conclusion", "coverage_estimates", "error_estimates", "fmt_estimates", "headline", "load_study",
           "paired_cells", "ratio", "ratio_estimates", "relative", "report", "short_model", "spread", "summary_rows",
           "windows"]

import math
import pathlib

import numpy as np

from .. import divergence, navigation_errors
from ..files import write_text
from .report_data import (
    CHANNELS,
    DEG,
    FIGURES,
    MAX_ROWS,
    UNITS,
    StudyData,
    cell_stats,
    coverage_estimates,
    error_estimates,
    fmt_estimates,
    load_study,
    paired_cells,
    ratio,
    ratio_estimates,
    relative,
    spread,
    windows,
)
from .report_figures import error_figures, single_figures, sweep_figures
from .report_text import (
    ERROR_COLUMNS,
    Doc,
    _calibration_text,
    _conventions_text,
    _error_table,
    conclusion,
    headline,
    short_model,
    summary_rows,
)


# ------------------------------------------------------------------------------------------------ report
def report(out: str | pathlib.Path) -> str:
    """Write the report of the study in `out` (module docstring); return its Markdown text."""
    from .. import plots

    data = load_study(out)
    root = data.root
    figdir = root
    st = data.study
    doc = Doc()
    doc.h(1, f"{st['name']}: study report")
    rows = summary_rows(data) if data.cells else []
    line = conclusion(data, rows) if data.cells else None
    if line:
        doc.p(f"**Conclusion.** {line}")
    traj = st["trajectory"]
    n_cells = len(st.get("cells", {}))
    outs = ", ".join(f"[{a:g}, {b:g})" for a, b in st.get("outages") or []) or "none"
    size = (f"{len(data.instances)} instance(s) x {len(data.filters)} filter(s) ({', '.join(data.filters)}), "
            f"{st['n_runs']} Monte-Carlo runs each, seed {st['seed']}")
    doc.p(f"{size}. Trajectory {traj['name']}: {traj['t1'] - traj['t0']:g} s at {traj['freq']:g} Hz; GNSS outages "
          f"{outs} s. Cells finished: {len(data.cells)} of {n_cells} planned"
          + (f", {len(data.failed)} failed" if data.failed else "") + f". Study digest {st['digest']}, "
          f"from {st['source']}.")
    setup = " ".join(x for x in (_conventions_text(st), _calibration_text(st, data.cells)) if x)
    if setup:
        doc.p(setup)
    if not data.cells:
        doc.p("No finished cell yet.")
        if data.failed:
            doc.table(["cell", "error"], [[c, e] for c, e in data.failed.items()])
        return _write(doc, root, st["name"], rows, data)
    walls = [m["wall_s"]["total"] for m in data.cells.values()]
    rates = [m.get("replicate_steps_per_s", math.nan) for m in data.cells.values()]
    doc.p(f"Cell wall time: {sum(walls):.1f} s in total ({np.mean(walls):.1f} s per cell), Monte-Carlo throughput "
          f"{np.nanmean(rates) / 1e3:.1f} k replicate-steps/s on {next(iter(data.cells.values())).get('device')}.")
    if data.is_sweep:
        sweep_figures(doc, data, figdir, plots)
    else:
        single_figures(doc, data, figdir, plots)
    doc.h(2, "Navigation errors")
    _error_table(doc, data, rows)
    error_figures(doc, data, figdir, plots)
    warn = [[c, w] for c, m in data.cells.items() for w in ((m.get("calibration") or {}).get("warnings") or [])]
    if warn:
        doc.h(2, "Calibration warnings")
        doc.p("Fitted Gauss-Markov terms whose correlation time exceeds the calibration recording: their "
              "stationary variance, which the filter also takes as that state's initial uncertainty, is "
              "extrapolated beyond the data.")
        doc.table(["cell", "warning"], warn)
    divergence.report_section(doc, data.cells)
    if data.failed:
        doc.h(2, "Failed cells")
        doc.table(["cell", "error"], [[c, e] for c, e in data.failed.items()])
    return _write(doc, root, st["name"], rows, data)


def _write(doc: Doc, root: pathlib.Path, name: str, rows: list[dict], data: StudyData | None = None) -> str:
    columns = navigation_errors.COLUMNS
    if data is not None and data.is_sweep:
        # a sweep's rows also name the instance by its axis parameter's value (a number, or a name)
        axis = data.study["axis"]
        col = axis if axis not in columns else f"parameter {axis}"
        k = columns.index("instance") + 1
        columns = columns[:k] + (col,) + columns[k:]
        rows = [dict(r, **{col: data.param(r["instance"])}) for r in rows]
    navigation_errors.write_csv(rows, root / "summary.csv", columns)
    text = doc.markdown(root)
    write_text(root / "report.md", text)
    write_text(root / "report.html", doc.html(f"{name}: study report"))
    return text
