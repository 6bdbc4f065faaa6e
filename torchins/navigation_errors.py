"""The errors navigation engineers read: NED, horizontal and vertical position errors, velocity errors,
attitude errors, and their RMS, mean, percentiles and CEP over Monte-Carlo runs with Monte-Carlo intervals.

Quantities (`components`; each (N, E) over N runs and E output epochs, SI units, estimate minus truth):
    pos_north, pos_east, pos_down   m      components of p_hat - p in NED (signed)
    pos_horizontal                  m      sqrt(north^2 + east^2)
    pos_vertical                    m      |down|
    pos_3d                          m      |p_hat - p|
    pos_mean_abs_axes               m      (|north| + |east| + |down|) / 3: the paper's "mean position error"
    vel_north, vel_east, vel_down   m/s    components of v_hat - v in NED (signed)
    vel_horizontal                  m/s    sqrt(north^2 + east^2)
    att_x, att_y, att_z             rad    the body-frame components of d = Log(R_hat^T R) as stored (the axes
                                           of the filter's covariance; minus the Euler-angle errors to first
                                           order when level)
    att_roll, att_pitch, att_yaw    rad    given the reference attitude R: ZYX Euler angles of R_hat minus those
                                           of R, wrapped to (-pi, pi] (R_hat = R Exp(d)^T)
    att_3d                          rad    |d|, the rotation angle between R_hat and R
    att_mean_abs_axes               rad    mean over the 3 components of |d|: the paper's "mean orientation error"

Statistics over runs (`STATISTICS`), each with a two-sided Monte-Carlo interval at `level` (default 95%):
    mean          mean of the signed value (a bias for components); normal interval mean +- z sd / sqrt(N)
    rms           sqrt(mean of the square); delta method on log RMS from the per-run squares:
                  se(log rms) = sd(x^2) / (2 sqrt(N) mean(x^2)), interval rms exp(-+ z se)
    p50, p95      percentiles of |value| (numpy's linear interpolation); distribution-free order-statistic
                  interval [x_(l), x_(u)] with l, u from Binomial(N, p) quantiles (coverage >= level);
                  lo = 0 where l = 0 and hi = inf where u > N (too few runs to bound that side)
    cep50, cep95  of pos_horizontal only (in place of its p50, p95): the radius of the circle about the truth
                  holding 50% / 95% of the runs' horizontal errors
Per epoch, the statistics are over the N runs at that epoch. Per window (a set of epochs), each run gives one
value first, so that the runs stay independent and the intervals valid: mean and rms are over runs and the
window's epochs (from each run's window mean and window mean square), p50 / p95 / cep are percentiles over
runs of each run's RMS over the window ("in 95% of the runs the RMS horizontal error over the outage is below
cep95"). Runs with a non-finite value (diverged replicates) are left out.
"""
from __future__ import annotations

import csv
import io
import math
from typing import TYPE_CHECKING, Mapping, Sequence

import numpy as np
import torch
from scipy.stats import binom, norm

from . import so3
from .errors import TorchinsError, bad_input
from .threads import library_call

if TYPE_CHECKING:
    from .results import MonteCarloResult
    from .trajectory import Trajectory

__all__ = ["QUANTITIES", "STATISTICS", "COLUMNS", "components", "rms_interval", "mean_interval",
           "percentile_interval", "epoch_statistics", "window_statistics", "summary_rows", "write_csv",
           "reference_attitude", "study_arrays", "rows_from_study_arrays"]

_EULER = ("att_roll", "att_pitch", "att_yaw")
_BODY = ("att_x", "att_y", "att_z")
QUANTITIES = {
    "pos_north": "north position error p_hat - p", "pos_east": "east position error p_hat - p",
    "pos_down": "down position error p_hat - p", "pos_horizontal": "horizontal position error |NE|",
    "pos_vertical": "vertical position error |down|", "pos_3d": "3-D position error |p_hat - p|",
    "pos_mean_abs_axes": "mean over N, E, D of |position error|",
    "vel_north": "north velocity error v_hat - v", "vel_east": "east velocity error v_hat - v",
    "vel_down": "down velocity error v_hat - v", "vel_horizontal": "horizontal velocity error |NE|",
    "att_roll": "roll error (ZYX Euler of R_hat minus R, wrapped)",
    "att_pitch": "pitch error (ZYX Euler of R_hat minus R)",
    "att_yaw": "yaw error (ZYX Euler of R_hat minus R, wrapped)",
    "att_x": "body-x attitude error Log(R_hat^T R)_x", "att_y": "body-y attitude error Log(R_hat^T R)_y",
    "att_z": "body-z attitude error Log(R_hat^T R)_z", "att_3d": "attitude error angle |Log(R_hat^T R)|",
    "att_mean_abs_axes": "mean over body x, y, z of |Log(R_hat^T R)|",
}
STATISTICS = {"mean": "mean over runs and window epochs", "rms": "RMS over runs and window epochs",
              "p50": "median over runs of each run's window RMS", "p95": "95th percentile over runs of each run's "
              "window RMS", "cep50": "CEP50 (median over runs of each run's window RMS)",
              "cep95": "CEP95 (95th percentile over runs of each run's window RMS)"}
COLUMNS = ("filter", "instance", "draw", "window", "quantity", "statistic", "value", "lo", "hi", "unit", "definition")


def _stats_of(q: str) -> tuple:
    return ("mean", "rms", "cep50", "cep95") if q == "pos_horizontal" else ("mean", "rms", "p50", "p95")


def _np(x) -> np.ndarray:
    return (x.detach().cpu().numpy() if isinstance(x, torch.Tensor) else np.asarray(x)).astype(np.float64)


@library_call
def components(result: "MonteCarloResult", attitude: torch.Tensor | np.ndarray | None = None) -> dict:
    """The navigation-error components of a `MonteCarloResult`, one array per quantity (module docstring).

    Args:
        result: a `MonteCarloResult` of N runs at E output epochs.
        attitude: the reference body-to-NED attitude at the output epochs (E, 3, 3) (`reference_attitude`) for the
            roll / pitch / yaw errors too, or None.

    Returns:
        {quantity: (N, E) float64 array}: pos_north, pos_east, pos_down, pos_horizontal, ... in m, m/s and rad.

    Example:
        >>> import torch
        >>> from torchins.results import MonteCarloResult
        >>> z = torch.zeros(2, 3, 3)
        >>> r = MonteCarloResult(times=torch.arange(3.0), run_ids=torch.arange(2), position_error=z + 1.0,
        ...                      velocity_error=z, orientation_error=z, covariance=torch.zeros(2, 3, 9, 9),
        ...                      sensor_states=torch.zeros(2, 3, 0), sensor_variances=torch.zeros(2, 3, 0))
        >>> c = components(r)
        >>> c["pos_north"].shape, float(c["pos_horizontal"][0, 0]) == 2 ** 0.5
        ((2, 3), True)
    """
    p, v, d = (_np(getattr(result, k)) for k in ("position_error", "velocity_error", "orientation_error"))
    out = {"pos_north": p[..., 0], "pos_east": p[..., 1], "pos_down": p[..., 2],
           "pos_horizontal": np.hypot(p[..., 0], p[..., 1]), "pos_vertical": np.abs(p[..., 2]),
           "pos_3d": np.linalg.norm(p, axis=-1), "pos_mean_abs_axes": np.abs(p).mean(-1),
           "vel_north": v[..., 0], "vel_east": v[..., 1], "vel_down": v[..., 2],
           "vel_horizontal": np.hypot(v[..., 0], v[..., 1])}
    out.update({k: d[..., j] for j, k in enumerate(_BODY)})
    if attitude is not None:
        R = torch.as_tensor(_np(attitude))
        if R.shape != (d.shape[1], 3, 3):
            raise bad_input("components", "attitude", tuple(R.shape), f"({d.shape[1]}, 3, 3): one per output epoch")
        R_hat = R @ so3.exp(torch.from_numpy(d)).transpose(-1, -2)  # R_hat^T R = Exp(d)
        diff = (so3.matrix_to_euler(R_hat) - so3.matrix_to_euler(R)).numpy()
        diff = -np.remainder(-diff + math.pi, 2 * math.pi) + math.pi  # wrapped to (-pi, pi]
        out.update({k: diff[..., j] for j, k in enumerate(_EULER)})
    out["att_3d"] = np.linalg.norm(d, axis=-1)
    out["att_mean_abs_axes"] = np.abs(d).mean(-1)
    return out


def reference_attitude(trajectory: "Trajectory", times: torch.Tensor | np.ndarray) -> torch.Tensor:
    """Body-to-NED attitude (E, 3, 3) of `trajectory` at output epochs `times` (E,) s (its nearest samples)."""
    t = _np(trajectory.t)
    q = _np(times)
    k = np.clip(np.searchsorted(t, q), 1, t.size - 1)
    k -= (q - t[k - 1]) < (t[k] - q)
    dt = np.median(np.diff(t))
    if np.any(np.abs(t[k] - q) > 0.5 * dt):
        raise bad_input("reference_attitude", "times", f"[{q.min():g}, {q.max():g}] s",
                        f"epochs within the trajectory's samples [{t[0]:g}, {t[-1]:g}] s")
    return trajectory.R[torch.from_numpy(k)]


# ------------------------------------------------------------------------------------------ estimators
def _z(level: float) -> float:
    if not (isinstance(level, (int, float)) and 0 < level < 1):
        raise bad_input("navigation_errors", "level", level, "a number in (0, 1)")
    return float(norm.ppf(0.5 + level / 2))


def _finite_runs(x: np.ndarray) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    return x[np.isfinite(x.reshape(x.shape[0], -1)).all(1)] if x.ndim else x


def mean_interval(x: np.ndarray | torch.Tensor, level: float = 0.95) -> np.ndarray:
    """(3, ...) mean over runs of x (N, ...) with lo, hi = mean -+ z sd / sqrt(N) (NaN for N < 2)."""
    z = _z(level)
    x = _finite_runs(x)
    n = x.shape[0]
    if n == 0:
        return np.full((3,) + x.shape[1:], np.nan)
    m = x.mean(0)
    se = x.std(0, ddof=1) / math.sqrt(n) if n > 1 else np.full(m.shape, np.nan)
    return np.stack([m, m - z * se, m + z * se])


def rms_interval(mean_squares: np.ndarray | torch.Tensor, level: float = 0.95) -> np.ndarray:
    """(3, ...) RMS = sqrt(mean over runs of per-run mean squares (N, ...)) (x^2 per epoch, or a run's mean of
    x^2 over a window) with the delta-method interval on log RMS (module docstring)."""
    z = _z(level)
    ms = _finite_runs(mean_squares)
    n = ms.shape[0]
    if n == 0:
        return np.full((3,) + ms.shape[1:], np.nan)
    m = ms.mean(0)
    rms = np.sqrt(m)
    with np.errstate(invalid="ignore", divide="ignore"):
        se = ms.std(0, ddof=1) / (2 * math.sqrt(n) * m) if n > 1 else np.full(m.shape, np.nan)
        k = np.exp(z * np.where(m > 0, se, 0.0))
    return np.stack([rms, rms / k, rms * k])


def order_statistic_ranks(n: int, q: float, level: float = 0.95) -> tuple[int, int]:
    """1-based ranks (l, u) of the order statistics x_(l) <= x_(u) bounding the q-quantile of n independent
    draws with probability >= level (equal tails): P(B < l) < (1 - level) / 2 and P(B >= u) <= (1 - level) / 2,
    B ~ Binomial(n, q) the count below the quantile. l = 0: no lower bound; u = n + 1: no upper bound."""
    a = (1 - level) / 2
    return int(binom.ppf(a, n, q)), int(binom.ppf(1 - a, n, q)) + 1


def percentile_interval(x: np.ndarray | torch.Tensor, q: float, level: float = 0.95) -> np.ndarray:
    """(3, ...) q-quantile (q in (0, 1)) over runs of |x| (N, ...) with the order-statistic interval (module
    docstring: lo = 0 without a lower bound, hi = inf without an upper one)."""
    _z(level)
    a = np.abs(_finite_runs(x))
    n = a.shape[0]
    if n == 0:
        return np.full((3,) + a.shape[1:], np.nan)
    s = np.sort(a, 0)
    l, u = order_statistic_ranks(n, q, level)
    lo = s[l - 1] if l >= 1 else np.zeros(s.shape[1:])
    hi = s[u - 1] if u <= n else np.full(s.shape[1:], np.inf)
    return np.stack([np.quantile(a, q, axis=0), lo, hi])


def _statistic(name: str, values: np.ndarray, mean_squares: np.ndarray, level: float) -> np.ndarray:
    if name == "mean":
        return mean_interval(values, level)
    if name == "rms":
        return rms_interval(mean_squares, level)
    q = float(name[-2:]) / 100  # p50, p95, cep50, cep95
    return percentile_interval(np.sqrt(mean_squares), q, level)


def epoch_statistics(values: np.ndarray | torch.Tensor, quantity: str = "pos_north", level: float = 0.95) -> dict:
    """Per-epoch statistics of one quantity over the runs, with Monte-Carlo intervals.

    Args:
        values: (N, E) values of the quantity (m, m/s or rad), N runs at E epochs (`components`).
        quantity: its name, which selects its statistics (`STATISTICS`: cep50 / cep95 for pos_horizontal,
            p50 / p95 otherwise, besides rms and mean).
        level: confidence level of the intervals.

    Returns:
        {statistic: (3, E) array of value, lo, hi}.

    Raises:
        TorchinsError: an unknown quantity or a level outside (0, 1).

    Example:
        >>> import numpy as np
        >>> s = epoch_statistics(np.ones((20, 5)), "pos_north")
        >>> s["rms"].shape, float(s["rms"][0, 0])
        ((3, 5), 1.0)
    """
    v = _np(values)
    return {s: _statistic(s, v, v * v, level) for s in _stats_of(quantity)}


def _window_masks(windows, times: np.ndarray) -> dict:
    if windows is None:
        return {"all": np.ones(times.shape, bool)}
    out = {}
    for name, w in windows.items():
        w = np.asarray(w)
        if w.dtype == bool and w.shape == times.shape:
            out[name] = w
        elif w.shape == (2,) and np.issubdtype(w.dtype, np.number):
            out[name] = (times >= w[0]) & (times < w[1])
        else:
            raise bad_input("summary_table", f"windows[{name!r}]", w.shape,
                            f"a boolean mask ({times.size},) or a time span (start, end) s")
        if not out[name].any():
            raise bad_input("summary_table", f"windows[{name!r}]", "no epoch", "a window holding output epochs")
    return out


def window_statistics(values: np.ndarray | torch.Tensor, masks: Mapping[str, np.ndarray], quantity: str = "pos_north",
                      level: float = 0.95) -> dict:
    """Statistics of one quantity over time windows, from the per-run window means and mean squares.

    Args:
        values: (N, E) values of the quantity (m, m/s or rad), N runs at E epochs (`components`).
        masks: {window name: (E,) bool mask of its epochs}.
        quantity: its name (`STATISTICS`).
        level: confidence level of the intervals (module docstring).

    Returns:
        {window: {statistic: (3,) array of value, lo, hi}}.

    Raises:
        TorchinsError: an unknown quantity, a mask of the wrong length, a level outside (0, 1).

    Example:
        >>> import numpy as np
        >>> s = window_statistics(np.ones((20, 4)), {"early": np.array([True, True, False, False])})
        >>> float(s["early"]["rms"][0])
        1.0
    """
    v = _np(values)
    return {w: {s: _statistic(s, v[:, m].mean(1), (v[:, m] ** 2).mean(1), level) for s in _stats_of(quantity)}
            for w, m in masks.items()}


# ------------------------------------------------------------------------------------------ tables
def _unit(q: str, angle_unit: str) -> tuple[str, float]:
    if q.startswith("pos"):
        return "m", 1.0
    if q.startswith("vel"):
        return "m/s", 1.0
    return angle_unit, (180.0 / math.pi if angle_unit == "deg" else 1.0)


def _rows(stats: Mapping[str, Mapping[str, Mapping[str, np.ndarray]]], angle_unit: str, filter: str,
          instance, draw) -> list[dict]:
    """Tidy rows from {quantity: {window: {statistic: (3,)}}}."""
    rows = []
    for q, by_window in stats.items():
        unit, k = _unit(q, angle_unit)
        for w, by_stat in by_window.items():
            for s, (v, lo, hi) in by_stat.items():
                rows.append(dict(filter=filter, instance=instance, draw=draw, window=w, quantity=q, statistic=s,
                                 value=float(v) * k, lo=float(lo) * k, hi=float(hi) * k, unit=unit,
                                 definition=f"{STATISTICS[s]} of the {QUANTITIES[q]}"))
    return rows


def summary_rows(result: "MonteCarloResult", windows: Mapping[str, np.ndarray] | None = None,
                 attitude: torch.Tensor | np.ndarray | None = None, level: float = 0.95, angle_unit: str = "deg",
                 filter: str = "", instance: int | str = "", draw: int | str = "") -> list[dict]:
    """Tidy summary of a `MonteCarloResult`: one dict per (window, quantity, statistic) with the `COLUMNS`.

    Args:
        result: a `MonteCarloResult` of N runs at E output epochs.
        windows: {name: boolean mask (E,) or (start, end) s}, e.g. `torchins.study.uncertainty.window_masks`;
            None: one window "all" of every epoch.
        attitude: see `components`.
        level: confidence level of the Monte-Carlo intervals lo, hi (module docstring).
        angle_unit: "deg" or "rad" for the attitude rows (positions in m, velocities in m/s).
        filter, instance, draw: copied into every row (the study's cell).

    Returns:
        A list of dicts with the keys `COLUMNS` (value, lo, hi per statistic).

    Raises:
        TorchinsError: an unknown angle unit, a window mask of the wrong length.

    Example:
        >>> import torch
        >>> from torchins.results import MonteCarloResult
        >>> e = torch.randn(50, 4, 3, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
        >>> r = MonteCarloResult(times=torch.arange(4.0), run_ids=torch.arange(50), position_error=e,
        ...                      velocity_error=e, orientation_error=e, covariance=torch.zeros(50, 4, 9, 9),
        ...                      sensor_states=torch.zeros(50, 4, 0), sensor_variances=torch.zeros(50, 4, 0))
        >>> rows = summary_rows(r)
        >>> sorted(rows[0]) == sorted(COLUMNS), rows[0]["window"]
        (True, 'all')
    """
    if angle_unit not in ("deg", "rad"):
        raise bad_input("summary_table", "angle_unit", angle_unit, "deg or rad")
    masks = _window_masks(windows, _np(result.times))
    comps = components(result, attitude)
    stats = {q: window_statistics(v, masks, q, level) for q, v in comps.items()}
    return _rows(stats, angle_unit, filter, instance, draw)


def _cell(x) -> str:
    return f"{x:.6g}" if isinstance(x, float) else ("" if x is None else str(x))


def write_csv(rows: Sequence[Mapping], path: str | None = None, columns: Sequence[str] = COLUMNS) -> str:
    """The rows as CSV text with the `columns` header (default `COLUMNS`; numbers to 6 significant digits);
    written atomically to `path` when given. Returns the text."""
    from .files import write_text

    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(columns)
    for r in rows:
        w.writerow([_cell(r.get(c, "")) for c in columns])
    if path is not None:
        write_text(path, buf.getvalue())
    return buf.getvalue()


# ------------------------------------------------------------------------------------------ studies
@library_call
def study_arrays(result: "MonteCarloResult", masks: Mapping[str, np.ndarray],
                 attitude: torch.Tensor | np.ndarray | None = None, diverged: np.ndarray | None = None) -> dict:
    """Arrays for a study cell's store (plain numpy; Q quantities, W windows in the order of `masks`, N runs,
    E epochs), from which `rows_from_study_arrays` and the report's figures come:
        err_quantities (Q,) names; err_window_mean, err_window_ms (Q, W, N): each run's mean and mean square
        over each window (SI units); err_epoch_rms, err_epoch_p95 (Q, E): RMS and 95th percentile of |value|
        over runs per epoch; predicted_var (E, 6): the filter's variances of [position (m^2), orientation
        (rad^2)] averaged over runs (sqrt: the predicted 1-sigma envelope).
    diverged (N,) bool: runs left out (NaN)."""
    comps = components(result, attitude)
    keep = np.ones(result.n_runs, bool) if diverged is None else ~np.asarray(diverged, bool)
    v = np.stack(list(comps.values()))  # (Q, N, E)
    v[:, ~keep] = np.nan
    W = len(masks)
    mean = np.stack([v[:, :, m].mean(-1) for m in masks.values()], 1) if W else np.zeros((len(comps), 0, keep.size))
    ms = np.stack([(v[:, :, m] ** 2).mean(-1) for m in masks.values()], 1) if W else mean.copy()
    var = torch.diagonal(result.covariance.detach(), dim1=-2, dim2=-1).cpu().numpy()
    if not keep.any():  # every run diverged: no statistic over runs exists
        nan = np.full(v.shape[::2], np.nan)
        return dict(err_quantities=np.array(list(comps)), err_window_mean=mean, err_window_ms=ms,
                    err_epoch_rms=nan, err_epoch_p95=nan.copy(), predicted_var=np.full(var.shape[1:], np.nan))
    kept = v[:, keep]
    with np.errstate(invalid="ignore"):
        return dict(err_quantities=np.array(list(comps)), err_window_mean=mean, err_window_ms=ms,
                    err_epoch_rms=np.sqrt((kept**2).mean(1)), err_epoch_p95=np.quantile(np.abs(kept), 0.95, axis=1),
                    predicted_var=var[keep].mean(0))


def rows_from_study_arrays(arrays: Mapping, windows: Sequence[str], level: float = 0.95, angle_unit: str = "deg",
                           filter: str = "", instance: int | str = "", draw: int | str = "") -> list[dict]:
    """Tidy rows (as `summary_rows`) from a cell's `study_arrays`, windows named in their order."""
    names = [str(q) for q in arrays["err_quantities"]]
    mean, ms = np.asarray(arrays["err_window_mean"]), np.asarray(arrays["err_window_ms"])
    if mean.shape[:2] != (len(names), len(windows)):
        raise TorchinsError(f"err_window_mean: shape {mean.shape}: expected ({len(names)}, {len(windows)}, N)")
    stats = {q: {w: {s: _statistic(s, mean[i, j], ms[i, j], level) for s in _stats_of(q)}
                 for j, w in enumerate(windows)} for i, q in enumerate(names)}
    return _rows(stats, angle_unit, filter, instance, draw)
