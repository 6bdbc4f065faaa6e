"""Study report: figures and summary tables from a study folder, as Markdown and a self-contained HTML page.

`report(out)` reads only the store (`torchins.study.store`), so it can be rerun at any time, also while or
after a study runs elsewhere; it writes the figures `out/*.png` and the tidy table `out/summary.csv` (names in
`FIGURES`), `out/report.md` and `out/report.html` (the same content, figures embedded as PNG data) and returns
the Markdown text. The plan view and the roll / pitch / yaw errors need the reference trajectory, rebuilt from
the study's validated configuration; where that fails (its data moved) the report says so and goes on.

Navigation errors (`torchins.navigation_errors`: NED, horizontal, vertical, velocity, attitude; RMS, mean,
percentiles, CEP with Monte-Carlo intervals) come from a cell's stored `err_*` arrays, or, for cells written
without them, from its full result (`outputs.runs: true`); cells with neither get no such rows or figures.

Windows used by the tables (`torchins.study.uncertainty`): "before" from `outputs.windows.converge` s after the
start to the first outage, "outage", and "after" (`outputs.windows.after` s after each outage). Every ratio and
coverage error in the tables is a window mean with its 95% Monte-Carlo interval (from the per-run window means
stored with each cell); with repeated calibration draws, the median and range over the draws, and how many draws
are significant each way.
"""
from __future__ import annotations

__all__ = ["CHANNELS", "DEG", "Doc", "ERROR_COLUMNS", "FIGURES", "MAX_ROWS", "StudyData", "UNITS", "cell_stats",
           "conclusion", "coverage_estimates", "error_estimates", "fmt_estimates", "headline", "load_study",
           "paired_cells", "ratio", "ratio_estimates", "relative", "report", "short_model", "spread", "summary_rows",
           "windows"]

import base64
import dataclasses
import html
import math
import pathlib
import re

import numpy as np

from .. import divergence, navigation_errors
from ..errors import TorchinsError
from ..files import write_text
from ..scenario.specs import CALIBRATED
from .integrity import usable_cell
from .store import Store
from .uncertainty import WINDOWS as WINDOW_ORDER
from .uncertainty import mean_interval, ratio_interval, window_masks

DEG = 180.0 / math.pi
CHANNELS = ("gyro x", "gyro y", "gyro z", "accel x", "accel y", "accel z")
UNITS = ("rad/s",) * 3 + ("m/s^2",) * 3
FIGURES = ("navigation.png", "relative_error.png", "calibration_wv.png", "wv_instances.png", "coverage_error.png",
           "nees.png", "sigma_envelope.png", "errors_vs_time.png", "plan_view.png", "summary.csv")
MAX_ROWS = 12  # instances shown in the per-instance figures (evenly spread over a larger sweep)


# ------------------------------------------------------------------------------------------------ loading
@dataclasses.dataclass
class StudyData:
    """A study folder loaded: `study` (study.json), `cells` {cell: metadata} of finished cells, `failed`
    {cell: error}; `arrays(cell)` reads a cell's summary arrays."""

    root: pathlib.Path
    study: dict
    cells: dict
    failed: dict
    _cache: dict = dataclasses.field(default_factory=dict)

    def arrays(self, cell: str) -> dict:
        if cell not in self._cache:
            self._cache[cell] = Store(self.root).arrays(cell)
        return self._cache[cell]

    @property
    def filters(self) -> list[str]:
        present = {m["filter"] for m in self.cells.values()}
        return [f for f in self.study["filters"] if f in present]

    @property
    def instances(self) -> list[int]:
        return sorted({m["instance"] for m in self.cells.values()})

    @property
    def is_sweep(self) -> bool:
        return self.study.get("axis") is not None

    def param(self, i: int) -> float:
        return float(self.study["instances"][i][self.study["axis"]]) if self.is_sweep else float(i)

    def cell(self, i: int, f: str, draw: int | None = None) -> str | None:
        """The cell of instance i and filter f: of calibration `draw` (None: the first draw, or the only cell
        of a fixed filter)."""
        best = None
        for c, m in self.cells.items():
            if m["instance"] == i and m["filter"] == f:
                d = m.get("draw")
                if d == draw or (draw is None and (d or 0) == 0):
                    return c
                if draw is None and (best is None or (d or 0) < best[0]):
                    best = (d or 0, c)
        return None if best is None else best[1]

    def draws(self, i: int, f: str) -> list:
        """The calibration draws present for instance i and filter f ([None] for a fixed filter)."""
        return sorted({m.get("draw") for m in self.cells.values() if m["instance"] == i and m["filter"] == f},
                      key=lambda d: -1 if d is None else d)

    @property
    def pairs(self) -> list:
        """The [A, B] pairs compared (relative error A / B) whose filters both have cells."""
        pairs = self.study.get("pairs") or ([self.study["compare"]] if self.study.get("compare") else [])
        return [list(p) for p in pairs if all(x in self.filters for x in p)]

    def stack(self, f: str, key: str, instances=None) -> np.ndarray:
        """(n, ...) array of `key` of filter `f` over instances (NaN where a cell is missing)."""
        instances = self.instances if instances is None else instances
        rows, shape = [], None
        for i in instances:
            c = self.cell(i, f)
            rows.append(None if c is None else np.asarray(self.arrays(c)[key], dtype=float))
            shape = shape or (None if rows[-1] is None else rows[-1].shape)
        return np.stack([r if r is not None else np.full(shape, np.nan) for r in rows])

    @property
    def outage(self) -> tuple[float, float] | None:
        """(0, L): the first outage on the relative time axis, None without outages."""
        o = sorted(self.study.get("outages") or [])  # the earliest, also in a folder written unsorted
        return (0.0, float(o[0][1] - o[0][0])) if o else None

    def t_rel(self) -> np.ndarray:
        return self.arrays(next(iter(self.cells)))["t_rel"]

    def times(self) -> np.ndarray:
        return self.arrays(next(iter(self.cells)))["times"]

    def trajectory(self):
        """(Trajectory or None, why not): the reference trajectory, rebuilt from the validated configuration."""
        if "trajectory" not in self._cache:
            self._cache["trajectory"] = _rebuild_trajectory(self.study)
        return self._cache["trajectory"]

    def error_arrays(self, cell: str) -> dict | None:
        """The cell's `torchins.navigation_errors.study_arrays` (stored, or from its full result; None
        without either), windows as in the cell's metadata."""
        key = ("errors", cell)
        if key not in self._cache:
            a = self.arrays(cell)
            if "err_quantities" in a:
                self._cache[key] = a
            else:
                self._cache[key] = self._errors_from_result(cell, a)
        return self._cache[key]

    def error_windows(self, cell: str) -> list[str]:
        """The window names of the cell's error arrays, in their order."""
        return list(self.cells[cell].get("windows") or [])

    def _errors_from_result(self, cell: str, a: dict) -> dict | None:
        from ..results import MonteCarloResult

        path = self.root / "cells" / f"{cell}.result.npz"
        if f"{cell}.result.npz" not in (self.cells[cell].get("files") or {}) or not path.is_file():
            return None
        res = MonteCarloResult.load(path)
        every = windows(self)
        masks = {w: every[w] for w in self.error_windows(cell) if w in every}
        traj, _ = self.trajectory()
        attitude = None if traj is None else navigation_errors.reference_attitude(traj, res.times)
        diverged = np.isfinite(a["diverged_at"]) if "diverged_at" in a else None
        return navigation_errors.study_arrays(res, masks, attitude=attitude, diverged=diverged)


def _rebuild_trajectory(study: dict):
    from ..scenario import build_scenario

    try:
        sc = build_scenario(study["config"], study["source"])
    except (TorchinsError, OSError, KeyError) as e:
        return None, f"the reference trajectory could not be rebuilt ({e})"
    if sc.digest != study.get("digest"):
        return None, "the study's data files changed since it ran, so its reference trajectory is not rebuilt"
    return sc.trajectory, ""


def load_study(out: str | pathlib.Path) -> StudyData:
    """The finished cells of the study in folder `out` (`torchins.study.Store`) as one `StudyData`; a
    `TorchinsError` when the folder is missing, empty or damaged."""
    store = Store(out)
    if not store.root.is_dir():
        raise TorchinsError(f"{store.root}: no such folder: expected a study output folder (torchins run --out)")
    study = store.study()
    if study is None:
        raise TorchinsError(f"{store.root}: holds no study.json: expected a folder written by torchins run")
    cells, failed = {}, {}
    for m in store.cells():
        if m.get("digest") != study.get("digest"):
            continue
        if m.get("status") == "ok":
            problem = usable_cell(store, m, study)
            if problem is None:
                cells[m["cell"]] = m
            else:
                failed[m["cell"]] = problem
        else:
            failed[m["cell"]] = m.get("error", "unfinished")
    return StudyData(store.root, study, cells, failed)


# ------------------------------------------------------------------------------------------------ statistics
def windows(data: StudyData) -> dict:
    """Boolean masks (E,) of the before, outage and after windows (module docstring)."""
    w = data.study.get("windows") or {"converge": 60.0, "after": 60.0}
    return window_masks(data.times(), data.study.get("outages") or [], w["converge"], w["after"])


def _mean(x: np.ndarray, mask: np.ndarray) -> float:
    return float(np.nanmean(x[..., mask])) if mask.any() else math.nan


def cell_stats(data: StudyData, cell: str) -> dict:
    """Window means of one cell: position error (m), orientation error (deg), coverage error (coverage -
    level, percentage points; negative = over-confident) and the share of epochs whose NEES is in bounds."""
    a, w = data.arrays(cell), windows(data)
    out = {}
    for name, mask in w.items():
        out[f"pos_{name}"] = _mean(a["position_mean"], mask)
        out[f"att_{name}"] = _mean(a["orientation_mean"] * DEG, mask)
        out[f"cov_{name}"] = _mean((a["coverage"] - a["level"]) * 100, mask)
    lo, hi = a["nees_bounds"]
    inside = (a["nees_mean"] >= lo) & (a["nees_mean"] <= hi)
    out["nees_inside"] = float(inside.mean())
    out["nees_over"] = float((a["nees_mean"] > hi).mean())
    clo, chi = a["coverage_band"]
    out["cov_inside"] = float(((a["coverage"] >= clo) & (a["coverage"] <= chi)).mean())
    return out


def ratio(x, y) -> np.ndarray:
    """x / y elementwise, NaN (without a warning) where both are 0: errors of filters that start exactly
    (P0 = 0)."""
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.asarray(x) / np.asarray(y)


def relative(data: StudyData, a: str, b: str, key: str = "position_mean") -> np.ndarray:
    """Ratio (n_instances, E, ...) of filter a's `key` to filter b's (1.1 = a's error is 10% larger)."""
    return ratio(data.stack(a, key), data.stack(b, key))


# ------------------------------------------------------------------------------------------------ intervals
def _window_arrays(data: StudyData, cell: str, key: str) -> dict:
    """{window: per-run values (N,)} of stored array `key` ("win_position", "win_orientation",
    "win_coverage", or "win_orientation_axis:k" for body axis k) of a cell; {} for cells without them."""
    names = data.cells[cell].get("windows") or []
    base, _, axis = key.partition(":")
    arrays = data.arrays(cell)
    if base not in arrays or len(names) != len(arrays[base]):
        return {}
    v = arrays[base]
    return {w: (v[j] if not axis else v[j][:, int(axis)]) for j, w in enumerate(names)}


def paired_cells(data: StudyData, i: int, a: str, b: str) -> list:
    """[(draw, cell of a, cell of b)] of instance i: a calibrated filter's draw against the same draw of the
    other, or against the other's only cell when that one is fixed."""
    da, db = data.draws(i, a), data.draws(i, b)
    draws = sorted({d for d in da + db if d is not None}) or [None]
    out = []
    for d in draws:
        ca, cb = data.cell(i, a, d if d in da else None), data.cell(i, b, d if d in db else None)
        if ca is not None and cb is not None:
            out.append((d, ca, cb))
    return out


def ratio_estimates(data: StudyData, a: str, b: str, key: str = "win_position") -> list[dict]:
    """Per instance: {"instance", "param", window: [Estimate of 100 mean(a) / mean(b) per draw]} (%), with the
    paired delta-method interval (`torchins.study.uncertainty.ratio_interval`)."""
    rows = []
    for i in data.instances:
        r = {"instance": i, "param": data.param(i)}
        for _, ca, cb in paired_cells(data, i, a, b):
            wa, wb = _window_arrays(data, ca, key), _window_arrays(data, cb, key)
            for w in wa:
                if w in wb:
                    r.setdefault(w, []).append(ratio_interval(wa[w], wb[w]).scaled(100))
        rows.append(r)
    return rows


def error_estimates(data: StudyData, f: str, key: str = "win_position", scale: float = 1.0,
                    shift: float = 0.0) -> list[dict]:
    """Per instance: {"instance", "param", window: [Estimate of the window mean of `key` per draw]}, each
    value scaled and shifted (x scale + shift) with its interval (`torchins.study.uncertainty.mean_interval`)."""
    rows = []
    for i in data.instances:
        r = {"instance": i, "param": data.param(i)}
        for d in data.draws(i, f):
            for w, v in _window_arrays(data, data.cell(i, f, d), key).items():
                r.setdefault(w, []).append(mean_interval(v).scaled(scale, shift))
        rows.append(r)
    return rows


def coverage_estimates(data: StudyData, f: str) -> list[dict]:
    """`error_estimates` of the coverage error, in percentage points (window-mean coverage minus the level;
    negative = over-confident)."""
    return error_estimates(data, f, "win_coverage", 100.0, -100.0 * float(data.study["level"]))


def spread(es: list, ref: float) -> dict:
    """Median, range and significance over the draws' estimates: n_above / n_below = draws whose interval lies
    entirely above / below `ref`."""
    v = np.array([e.value for e in es], dtype=float)
    return dict(median=float(np.median(v)), lo=float(v.min()), hi=float(v.max()), k=len(es),
                above=sum(e.low > ref for e in es), below=sum(e.high < ref for e in es))


def fmt_estimates(es: list | None, ref: float | None, fmt: str = ".0f") -> str:
    """One draw: "value (low to high)"; several: "median [lowest to highest] n_above+/n_below-" (see `spread`;
    ref None: without the counts)."""
    if not es:
        return "-"
    if len(es) == 1:
        e = es[0]
        return f"{_f(e.value, fmt)} ({_f(e.low, fmt)} to {_f(e.high, fmt)})"
    sp = spread(es, 0.0 if ref is None else ref)
    counts = "" if ref is None else f" {sp['above']}+/{sp['below']}-"
    return f"{_f(sp['median'], fmt)} [{_f(sp['lo'], fmt)} to {_f(sp['hi'], fmt)}]{counts}"


def _interval_note(data: StudyData) -> str:
    k = max((len(data.draws(i, f)) for i in data.instances for f in data.filters), default=1)
    base = ("Window means with their 95% Monte-Carlo intervals (delta method over the runs; ratios paired on the "
            "same noise realisations)")
    if k <= 1:
        return base + ": value (low to high)."
    return (base + f"; {k} calibration draws per instance: median [lowest to highest draw] and n+/m-: the number "
            "of draws whose interval lies entirely above / below 100% (coverage: above / below 0), so a conclusion "
            "that holds in every draw reads k+/0- or 0+/k-.")


def _conventions_text(st: dict) -> str:
    c = st.get("conventions")
    if not c:
        return ""
    ini = c.get("initial") or {}
    from ..conventions import describe_sensor_rule

    return (f"Initial conditions: {c.get('preset')} conventions (truth Gauss-Markov states start "
            f"{'at zero' if c.get('truth') == 'zero' else 'in their stationary law'}; filter sensor variances "
            f"{describe_sensor_rule(c.get('sensors'))}; initial navigation sigmas {ini.get('position', 0):g} m, "
            f"{ini.get('velocity', 0):g} m/s, {ini.get('attitude', 0):g} rad).")


def _calibration_text(st: dict, cells: dict) -> str:
    """The calibrated filters and their methods; a calibrator of the plug-in protocol is named as its cells
    recorded it (`cells`: cell -> metadata)."""
    cal = st.get("calibration") or {}
    parts = []
    for name, v in (cal.get("variants") or {}).items():
        if v.get("method") == "avlr":
            parts.append(f"{name}: AVLR, {v.get('rule')} white-noise rule"
                         + (", with a turn-on bias term" if v.get("turn_on_bias") else ""))
        elif v.get("method") == "plugin":
            used = next(((m.get("calibration") or {}).get("method") for m in cells.values()
                         if m.get("filter") == name), None)
            parts.append(f"{name}: calibrator {used or 'plug-in'}" + ("" if used else " (no finished cell)"))
        else:
            parts.append(f"{name}: {str(v.get('method')).upper()}")
    k = st.get("repeats", 1)
    return (("Calibrated filters: " + "; ".join(parts) + ". ") if parts else "") + (
        f"{k} independent calibration recordings per instance (draws)." if k > 1 else "")


def _verdict(es: list, a: str, b: str) -> str:
    sp = spread(es, 100.0)
    if sp["above"] == sp["k"]:
        return f"{a} worse" + (" in every draw" if sp["k"] > 1 else "")
    if sp["below"] == sp["k"]:
        return f"{a} better" + (" in every draw" if sp["k"] > 1 else "")
    return "no significant difference" if sp["above"] == sp["below"] == 0 else "depends on the draw"


def _pct_text(es: list) -> str:
    if len(es) == 1:
        return f"{es[0].value:.0f}% (95% interval {es[0].low:.0f} to {es[0].high:.0f}%)"
    sp = spread(es, 100.0)
    return (f"{sp['median']:.0f}% (median of {sp['k']} calibration draws, {sp['lo']:.0f} to {sp['hi']:.0f}%; "
            f"interval above 100% in {sp['above']}, below in {sp['below']})")


def headline(data: StudyData) -> list[str]:
    """One-line conclusions: per compared pair, the position and orientation error ratios in the outage (or
    the first window) with their intervals, over the instances of a sweep at its worst instance."""
    wins = list(windows(data))
    if not wins:
        return []
    w = "outage" if "outage" in wins else wins[0]
    lines = []
    for a, b in data.pairs:
        parts = []
        for q, key in (("position error (mean abs. over runs and N, E, D)", "win_position"),
                       ("orientation error (mean abs. over runs and body axes)", "win_orientation")):
            rows = [r for r in ratio_estimates(data, a, b, key) if r.get(w)]
            if not rows:
                continue
            r = max(rows, key=lambda r: spread(r[w], 100.0)["median"])
            at = f" (worst at {data.study['axis']} = {_f(r['param'])})" if data.is_sweep and len(rows) > 1 else ""
            parts.append(f"{q} {_pct_text(r[w])}{at}: {_verdict(r[w], a, b)}")
        if parts:
            lines.append(f"{a} / {b}: " + "; ".join(parts) + f" ({w} window).")
    return lines


def _conclusion_tables(doc: "Doc", data: StudyData):
    """Interval tables of every compared pair and every filter's coverage error, by window."""
    st = data.study
    label = _axis_label(st) if data.is_sweep else "instance"
    wins = [w for w in ("before", "outage", "after") if w in windows(data)]
    for a, b in data.pairs:
        pos, att = ratio_estimates(data, a, b), ratio_estimates(data, a, b, "win_orientation")
        header = [label] + [f"mean abs. pos. err. ratio, {w} [%]" for w in wins] + [
            f"mean abs. att. err. ratio, {w} [%]" for w in wins]
        body = [[_f(rp["param"])] + [fmt_estimates(rp.get(w), 100) for w in wins]
                + [fmt_estimates(ra.get(w), 100) for w in wins] for rp, ra in zip(pos, att)]
        doc.p(f"Mean error of {a} relative to {b} in % (100 = equal, above = {a} worse; position and orientation "
              "errors are mean absolute errors over the runs and the 3 axes, averaged over the window):")
        doc.table(header, body)
    header = [label, "filter"] + [f"coverage err. {w} [pts]" for w in wins] + [
        f"mean abs. pos. err. (N, E, D avg.) {w} [m]" for w in wins]
    body = []
    for f in data.filters:
        cov, err = coverage_estimates(data, f), error_estimates(data, f)
        for rc, re_ in zip(cov, err):
            if any(w in rc for w in wins):
                body.append([_f(rc["param"]), f] + [fmt_estimates(rc.get(w), 0, "+.1f") for w in wins]
                            + [fmt_estimates(re_.get(w), None, ".3g") for w in wins])
    body.sort(key=lambda r: (float(r[0]) if r[0] not in ("-", "") else 0.0))
    doc.p(f"Coverage error of the {st['level']:.0%} ellipsoid (window-mean coverage minus {st['level']:.0%}; "
          "negative = over-confident) and mean absolute position error (over runs, the N, E, D axes and the "
          "window) per filter:")
    doc.table(header, body)
    doc.p(_interval_note(data))


# ------------------------------------------------------------------------------------------------ navigation errors
def summary_rows(data: StudyData) -> list[dict]:
    """Tidy rows (`torchins.navigation_errors.COLUMNS`) of every finished cell with error arrays: one per
    filter, instance, draw, window, quantity and statistic (angles in deg)."""
    order = {f: k for k, f in enumerate(data.filters)}
    rows = []
    for c, m in sorted(data.cells.items(), key=lambda kv: (kv[1]["instance"], order.get(kv[1]["filter"], 0),
                                                           kv[1].get("draw") or 0)):
        e = data.error_arrays(c)
        if e is not None:
            rows += navigation_errors.rows_from_study_arrays(e, data.error_windows(c), filter=m["filter"],
                                                             instance=m["instance"], draw=m.get("draw"))
    return rows


ERROR_COLUMNS = (("pos_horizontal", "rms", "horizontal RMS [m]"), ("pos_horizontal", "cep50", "CEP50 [m]"),
                 ("pos_horizontal", "cep95", "CEP95 [m]"), ("pos_vertical", "rms", "vertical RMS [m]"),
                 ("pos_vertical", "p95", "vertical 95% [m]"), ("vel_horizontal", "rms", "horiz. velocity RMS [m/s]"),
                 ("att_roll", "rms", "roll RMS [deg]"), ("att_pitch", "rms", "pitch RMS [deg]"),
                 ("att_yaw", "rms", "yaw RMS [deg]"), ("att_3d", "rms", "attitude angle RMS [deg]"))


def _headline_window(data: StudyData) -> str | None:
    wins = list(windows(data))
    return None if not wins else ("outage" if "outage" in wins else wins[0])


def _error_table(doc: Doc, data: StudyData, rows: list[dict]):
    """The errors engineers read, first calibration draw: per filter (and instance) and window (the headline
    window only in a sweep), with 95% Monte-Carlo intervals."""
    first = [r for r in rows if (r["draw"] or 0) == 0]
    if not first:
        return
    wins = [w for w in WINDOW_ORDER if any(r["window"] == w for r in first)]
    if data.is_sweep:
        wins = [w for w in wins if w == _headline_window(data)] or wins[:1]
    index = {(r["instance"], r["filter"], r["window"], r["quantity"], r["statistic"]): r for r in first}
    cols = [c for c in ERROR_COLUMNS if any(k[3:] == c[:2] for k in index)]
    label = [_axis_label(data.study)] if data.is_sweep else []
    header = label + ["filter", "window"] + [c[2] for c in cols]
    body = []
    for i in data.instances:
        for f in data.filters:
            for w in wins:
                got = [index.get((i, f, w, q, s)) for q, s, _ in cols]
                if any(got):
                    body.append(([_f(data.param(i))] if data.is_sweep else []) + [f, w] + [
                        "-" if r is None else f"{r['value']:.3g} ({r['lo']:.3g} to {r['hi']:.3g})" for r in got])
    doc.p("Navigation errors (estimate minus truth; positions in NED): RMS over the runs and the window's epochs; "
          "CEP50 / CEP95 and the vertical 95% are percentiles over the runs of each run's RMS over the window; "
          "roll, pitch, yaw: ZYX Euler angles of the estimated attitude minus the reference's; attitude angle: "
          "|Log(R_hat^T R)|. 95% Monte-Carlo intervals in brackets (delta method for RMS, order statistics for "
          "percentiles; 'inf': too few runs to bound a percentile). summary.csv holds every window, draw, "
          "quantity (N, E, D, velocity, body axes) and statistic (mean, RMS, p50, p95).")
    doc.table(header, body)


def _shown_instances(data: StudyData) -> list[int]:
    inst = data.instances
    if len(inst) <= MAX_ROWS:
        return inst
    return [inst[int(round(k))] for k in np.linspace(0, len(inst) - 1, MAX_ROWS)]


def _instance_label(data: StudyData, i: int) -> str:
    return f"{data.study['axis']} = {_f(data.param(i))}" if data.is_sweep else f"instance {i}"


def _error_figures(doc: Doc, data: StudyData, figdir: pathlib.Path, plots):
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


def conclusion(data: StudyData, rows: list[dict]) -> str | None:
    """The report's one-line conclusion: the compared pairs' error ratios (`headline`), else each filter's
    horizontal RMS error and CEP95 in the headline window, else its mean position error there."""
    lines = headline(data)
    if lines:
        return " ".join(lines)
    w = _headline_window(data)
    if w is None:
        return None
    i = data.instances[0]
    parts = []
    for f in data.filters:
        got = {r["statistic"]: r for r in rows if (r["instance"], r["filter"], r["window"], r["quantity"]) ==
               (i, f, w, "pos_horizontal") and (r["draw"] or 0) == 0}
        if "rms" in got:
            rms, cep = got["rms"], got["cep95"]
            parts.append(f"{f}: horizontal RMS error {rms['value']:.3g} m ({rms['lo']:.3g} to {rms['hi']:.3g}), "
                         f"CEP95 {cep['value']:.3g} m")
        elif data.cell(i, f):
            parts.append(f"{f}: mean |position error| over N, E, D "
                         f"{_f(cell_stats(data, data.cell(i, f)).get(f'pos_{w}'))} m")
    where = f" of {_instance_label(data, i)}" if len(data.instances) > 1 else ""
    return "; ".join(parts) + f" ({w} window{where}, 95% Monte-Carlo intervals)." if parts else None


# ------------------------------------------------------------------------------------------------ document
class Doc:
    """Blocks of a report, rendered as Markdown or as one HTML page with embedded figures."""

    def __init__(self):
        self.blocks = []

    def h(self, level: int, text: str):
        self.blocks.append(("h", level, text))

    def p(self, text: str):
        self.blocks.append(("p", text))

    def table(self, header: list, rows: list):
        self.blocks.append(("table", header, rows))

    def fig(self, path: pathlib.Path, caption: str):
        self.blocks.append(("fig", path, caption))

    def markdown(self, root: pathlib.Path) -> str:
        out = []
        for b in self.blocks:
            if b[0] == "h":
                out.append("#" * b[1] + " " + b[2])
            elif b[0] == "p":
                out.append(b[1])
            elif b[0] == "table":
                out.append("| " + " | ".join(b[1]) + " |\n|" + "---|" * len(b[1]))
                out[-1] += "".join("\n| " + " | ".join(str(c) for c in r) + " |" for r in b[2])
            else:
                out.append(f"![{b[2]}]({b[1].relative_to(root).as_posix()})\n\n*{b[2]}*")
        return "\n\n".join(out) + "\n"

    def html(self, title: str) -> str:
        body = []
        for b in self.blocks:
            if b[0] == "h":
                body.append(f"<h{b[1]}>{html.escape(b[2])}</h{b[1]}>")
            elif b[0] == "p":
                body.append(f"<p>{html.escape(b[1])}</p>")
            elif b[0] == "table":
                head = "".join(f"<th>{html.escape(str(c))}</th>" for c in b[1])
                rows = "".join("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in r) + "</tr>" for r in b[2])
                body.append(f"<table><thead><tr>{head}</tr></thead><tbody>{rows}</tbody></table>")
            else:
                data = base64.b64encode(pathlib.Path(b[1]).read_bytes()).decode()
                body.append(f'<figure><img alt="{html.escape(b[2])}" src="data:image/png;base64,{data}">'
                            f"<figcaption>{html.escape(b[2])}</figcaption></figure>")
        style = ("body{font-family:sans-serif;max-width:1200px;margin:2em auto;padding:0 1em;color:#222}"
                 "table{border-collapse:collapse;margin:1em 0;font-size:0.9em}td,th{border:1px solid #bbb;"
                 "padding:3px 8px;text-align:right}th{background:#eee}img{max-width:100%}"
                 "figcaption{font-size:0.9em;color:#555}")
        return (f"<!DOCTYPE html>\n<html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
                f"<style>{style}</style></head><body>\n" + "\n".join(body) + "\n</body></html>\n")


def _f(x, fmt=".3g") -> str:
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else format(x, fmt)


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
        return _write(doc, root, st["name"], rows)
    walls = [m["wall_s"]["total"] for m in data.cells.values()]
    rates = [m.get("replicate_steps_per_s", math.nan) for m in data.cells.values()]
    doc.p(f"Cell wall time: {sum(walls):.1f} s in total ({np.mean(walls):.1f} s per cell), Monte-Carlo throughput "
          f"{np.nanmean(rates) / 1e3:.1f} k replicate-steps/s on {next(iter(data.cells.values())).get('device')}.")
    if data.is_sweep:
        _sweep(doc, data, figdir, plots)
    else:
        _single(doc, data, figdir, plots)
    doc.h(2, "Navigation errors")
    _error_table(doc, data, rows)
    _error_figures(doc, data, figdir, plots)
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
    return _write(doc, root, st["name"], rows)


def _write(doc: Doc, root: pathlib.Path, name: str, rows: list[dict]) -> str:
    navigation_errors.write_csv(rows, root / "summary.csv")
    text = doc.markdown(root)
    write_text(root / "report.md", text)
    write_text(root / "report.html", doc.html(f"{name}: study report"))
    return text


def _axis_label(st: dict) -> str:
    return f"{st['axis']} [{st['unit']}]" if st.get("unit") else st["axis"]


def _sweep(doc: Doc, data: StudyData, figdir: pathlib.Path, plots):
    st, inst = data.study, data.instances
    params = np.array([data.param(i) for i in inst])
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


def short_model(text: str) -> str:
    """A model string with its parameter values to 4 significant digits (the store keeps them exact)."""
    def fmt(m):
        v = float(m.group(2))
        if m.group(1) == "phi" and v > 0.999:
            return f"phi=1-{1 - v:.3g}"  # keeps correlation times apart that 4 digits of phi would merge
        return f"{m.group(1)}={v:.4g}"

    return re.sub(r"(\w+)=([-+]?\d[\d.]*(?:e[-+]?\d+)?)", fmt, text)


def _axis_model(text: str) -> str:
    return short_model(text.split(";")[0].strip())


def _single(doc: Doc, data: StudyData, figdir: pathlib.Path, plots):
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
