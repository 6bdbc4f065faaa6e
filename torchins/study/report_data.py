"""Study report, its data: the finished cells of a study folder (`load_study` -> `StudyData`) and the window
statistics the tables and figures show (ratios, errors, coverage with Monte-Carlo intervals, spread over draws)."""
from __future__ import annotations

__all__ = ["CHANNELS", "DEG", "FIGURES", "MAX_ROWS", "StudyData", "UNITS", "cell_stats", "coverage_estimates",
           "error_estimates", "fmt_estimates", "load_study", "paired_cells", "ratio", "ratio_estimates", "relative",
           "spread", "windows"]

import dataclasses
import math
import pathlib

import numpy as np

from .. import navigation_errors
from ..errors import TorchinsError
from .integrity import usable_cell
from .store import Store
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

    def param(self, i: int) -> float | str:
        """Instance i's value of the sweep's axis parameter: a number (float), or a name (str) for a parameter
        given as strings (e.g. sensor names); without a sweep, i as a float."""
        if not self.is_sweep:
            return float(i)
        v = self.study["instances"][i][self.study["axis"]]
        return v if isinstance(v, str) else float(v)

    @property
    def is_categorical(self) -> bool:
        """Whether the sweep's axis parameter is given as names (strings), not numbers: its figures show the
        names in instance order on a categorical axis."""
        return self.is_sweep and any(isinstance(self.param(i), str) for i in range(len(self.study["instances"])))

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


def _shown_instances(data: StudyData) -> list[int]:
    inst = data.instances
    if len(inst) <= MAX_ROWS:
        return inst
    return [inst[int(round(k))] for k in np.linspace(0, len(inst) - 1, MAX_ROWS)]


def _instance_label(data: StudyData, i: int) -> str:
    return f"{data.study['axis']} = {_f(data.param(i))}" if data.is_sweep else f"instance {i}"


def _f(x, fmt=".3g") -> str:
    """A number formatted with `fmt` ("-" for None / not finite); a string (a named instance) as it is."""
    if isinstance(x, str):
        return x
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else format(x, fmt)
