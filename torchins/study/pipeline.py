"""One cell of a study: (instance, filter) -> calibration if the filter is fitted -> Monte-Carlo -> statistics.

For a fitted filter the cell draws the instance's calibration recording (the real one, or a synthetic static
series of `calibration.duration` s sampled from the true model with `calibration.seed` and tag "calibration",
replicate id 0, hence the same underlying normals for every instance), fits its method to the 6 channels, and
runs the Monte-Carlo with that model as the filter model. Every filter of an instance runs on the same noise
(the top-level seed names the IMU noise, GNSS noise and initial errors of each replicate: common random
numbers), so differences between filters are not Monte-Carlo noise.

A `CellRunner` is what an executor runs: a picklable callable of a small picklable `CellTask`, which writes its
cell into the store itself and returns the cell's metadata (`execute(task)` runs one cell alone).
"""
from __future__ import annotations

__all__ = ["CALIBRATION_TAG", "CHANNELS", "CalibrationCache", "CalibrationData", "CellRunner", "CellTask", "FITS",
           "SEEDED_CALIBRATORS", "bound_correlation_times", "calibration_data", "execute", "filter_model", "fit_avlr",
           "fit_gmwm", "fit_plugin", "long_memory_warnings", "run_cell", "run_windows", "summarise"]

import dataclasses
import datetime
import inspect
import math
import platform
import time
import traceback
from typing import Callable

import numpy as np
import torch

from ..divergence import summarise_kept
from ..errors import TorchinsError
from ..navigation_errors import reference_attitude, study_arrays
from ..scenario import ScenarioCache, build_scenario, run_monte_carlo
from ..threads import intra_op
from .store import Store
from .uncertainty import window_masks

CALIBRATION_TAG = "calibration"
CHANNELS = ("gyro x", "gyro y", "gyro z", "accel x", "accel y", "accel z")


# ------------------------------------------------------------------------------------------ calibration data
@dataclasses.dataclass(frozen=True)
class CalibrationData:
    """A static recording of the 6 channels and its variances.

    x: (6, T) float64 (gyro x, y, z in rad/s, accel x, y, z in m/s^2); wv: `WaveletVariance` of batch (6,);
    av: `AllanVariance` of batch (6,); source: description.
    """

    x: np.ndarray
    wv: object
    av: object
    source: str


def calibration_data(sc, instance: int, draw: int = 0) -> CalibrationData:
    """Calibration recording `draw` of `instance`. Synthetic: sampled from the true model with seed
    `calibration.seed_of(draw)`; real: the draw-th window of n_samples."""
    from ..calibration import allan_variance, wavelet_variance

    cal = sc.calibration
    freq = float(sc.trajectory.freq)
    n = cal.n_samples
    if cal.static is not None:
        w = slice(draw * n, (draw + 1) * n)
        x = torch.cat([cal.static.gyro[w].T, cal.static.accel[w].T], 0).numpy()
        source = (f"static recording {cal.static.name} ({n} samples, {n / freq:g} s"
                  + (f" from sample {draw * n})" if draw else ")"))
    else:
        m = sc.truth_models[instance]
        stationary = sc.truth_start == "stationary"
        parts = [getattr(m, s).sample([0], n, seed=cal.seed_of(draw), tag=f"{CALIBRATION_TAG}/{s}",
                                      stationary=stationary)[0].T for s in ("gyro", "accel")]
        x = torch.cat(parts, 0).numpy()
        source = (f"synthetic static series sampled from the true model ({n} samples, {n / freq:g} s, "
                  f"{'zero' if not stationary else 'stationary'} start, draw {draw})")
    x = np.ascontiguousarray(x, dtype=np.float64)
    robust = any(v[1].get("robust", False) for v in cal.variants.values() if v[0] == "gmwm")
    wv = wavelet_variance(x, freq, robust=robust)
    av = allan_variance(x, freq)
    return CalibrationData(x=x, wv=wv, av=av, source=source)


class CalibrationCache:
    """The calibration recording of the last (study, instance, draw) asked for: the calibrated filters of one
    draw fit the same recording, computed once (one at a time: recordings are large)."""

    def __init__(self):
        self._last: dict = {}

    def get(self, sc, instance: int, draw: int = 0) -> CalibrationData:
        key = (sc.digest, instance if sc.calibration.static is None else -1, draw)
        hit = self._last.get(key)
        if hit is None:
            hit = calibration_data(sc, instance, draw)
            self._last = {key: hit}
        return hit


def fit_gmwm(sc, data: CalibrationData, g: dict, seed: int):
    """GMWM fit of the structures of settings `g` to the 6 channels -> (ImuModel, info)."""
    from ..calibration import gmwm
    from ..statespace import ImuModel

    structures = list(g["gyro"].axes) + list(g["accel"].axes)
    res = gmwm(data.wv, structures, n_starts=g["n_starts"], weights=g["weights"], seed=seed)
    model = ImuModel(gyro=list(res.models[:3]), accel=list(res.models[3:]))
    info = dict(method="gmwm", structures=[s.to_string() for s in structures],
                objective=[float(v) for v in res.objective.reshape(-1)],
                n_distinct_optima=[int(v) for v in res.n_distinct_optima.reshape(-1)])
    return model, info


def fit_avlr(sc, data: CalibrationData, a: dict, seed: int):
    """AVLR fit per channel with settings `a` (automatic regions by `a["rule"]`, or the configured ones; a
    turn-on bias term sized from the recording when `a["turn_on_bias"]`)."""
    from ..calibration import avlr, avlr_auto, turn_on_bias
    from ..processes import Sum
    from ..statespace import ImuModel

    fits, models = [], []
    for i in range(6):
        setting = a["gyro" if i < 3 else "accel"]
        try:
            fit = avlr_auto(data.av[i], rule=a["rule"]) if setting == "auto" else avlr(data.av[i], **setting)
        except TorchinsError as e:
            raise TorchinsError(f"AVLR of {CHANNELS[i]}: {e}") from None
        fits.append(fit)
        rc = turn_on_bias(data.x[i], fit.model) if a["turn_on_bias"] else None
        models.append(fit.model if rc is None else Sum(list(fit.model) + [rc]))
    model = ImuModel(gyro=models[:3], accel=models[3:])
    info = dict(method="avlr", rule=a["rule"] if "auto" in (a["gyro"], a["accel"]) else "regions",
                turn_on_bias=a["turn_on_bias"], coefficients=[f.coefficients for f in fits],
                regions=[{k: list(v) for k, v in f.regions.items()} for f in fits], notes=[list(f.notes) for f in fits])
    return model, info


# built-in calibrators whose options forward a `seed` to their multi-start
SEEDED_CALIBRATORS = ("gmwm", "mle")


def _takes_seed(name: str, fn) -> bool:
    """Whether the study gives calibrator `fn` the draw's seed: a built-in multi-start one, or one with a
    `seed` parameter (as GMWM's multi-start gets the draw's seed, so that every draw is reproducible)."""
    if name in SEEDED_CALIBRATORS:
        return True
    try:
        return "seed" in inspect.signature(fn).parameters
    except (TypeError, ValueError):  # no signature to read (some builtins): no seed
        return False


def fit_plugin(sc, data: CalibrationData, p: dict, seed: int):
    """Fit of the calibrator `p["calibrator"]` (a registered name or "package.module:function", run through
    `torchins.calibration.run_calibrator`) with keyword options `p["options"]` (and `seed`, see `_takes_seed`)
    to the 6 channels -> (ImuModel, info). Whatever goes wrong in it (import, exception, what it returns, a
    model the filter cannot take) is one TorchinsError naming the calibrator, which fails this cell only."""
    from ..calibration.plugins import Recording, resolve_calibrator, run_calibrator
    from ..plausibility import model_problem

    name = p["calibrator"]
    options = dict(p["options"])
    fn = resolve_calibrator(name)
    if "seed" not in options and _takes_seed(name, fn):
        options["seed"] = seed
    out = run_calibrator(name, Recording(data.x.T, float(sc.trajectory.freq)), options)
    model = out.imu_model
    for sensor in ("gyro", "accel"):
        problem = model_problem(getattr(model, sensor), float(sc.trajectory.freq))
        if problem:
            raise TorchinsError(f"calibrator {name!r} returned an invalid {sensor} model: {problem}")
    return model, dict(method=name, options=options, diagnostics=out.diagnostics)


FITS = {"gmwm": fit_gmwm, "avlr": fit_avlr, "plugin": fit_plugin}


def bound_correlation_times(model, max_tau_c: float, freq: float):
    """Replace fitted AR1 terms with tau_c > max_tau_c (s) by AR1(phi at max_tau_c, same innovation variance)
    -> (ImuModel, notes). At scales well below both correlation times the two have the same wavelet variance
    (both look like a random walk of that innovation variance); the bound keeps the stationary variance, which
    the filter takes as the state's initial uncertainty, finite and set by the data instead of extrapolated."""
    from ..processes import AR1, SensorModel, Sum
    from ..statespace import ImuModel

    phi_max = math.exp(-1.0 / (max_tau_c * freq))
    notes, axes = [], []
    for i, ax in enumerate(list(model.gyro.axes) + list(model.accel.axes)):
        terms = []
        for t in ax:
            if t.name == "AR1" and float(t.phi) > phi_max:
                notes.append(f"{CHANNELS[i]}: AR1 tau_c {float(t.tau_c(freq)):.3g} s bounded to {max_tau_c:.3g} s")
                t = AR1(phi=phi_max, sigma2=float(t.sigma2))
            terms.append(t)
        axes.append(Sum(terms))
    return ImuModel(gyro=SensorModel(axes[:3]), accel=SensorModel(axes[3:])), notes


def long_memory_warnings(model, n_samples: int, freq: float) -> list[str]:
    """Fitted AR1 terms whose correlation time exceeds the calibration recording: the recording does not
    identify their stationary variance, which is also the filter's initial uncertainty of that state."""
    out = []
    length = n_samples / freq
    for i, ax in enumerate(list(model.gyro.axes) + list(model.accel.axes)):
        for t in ax:
            if t.name == "AR1" and float(t.phi) > 0:
                tau = float(t.tau_c(freq))
                if tau > length * (1 + 1e-9):  # a bound at the length itself is no warning
                    out.append(f"{CHANNELS[i]}: AR1 with tau_c = {tau:.3g} s > recording {length:.3g} s "
                               f"(stationary sd {math.sqrt(float(t.variance)):.3g}); calibration.max_tau_c "
                               "bounds it")
    return out


def filter_model(sc, instance: int, name: str, draw: int | None = None, calibration: CalibrationCache | None = None):
    """(filter ImuModel, calibration info or None, CalibrationData or None) of a cell; `calibration`: where the
    calibration recordings already computed are kept (None: computed here)."""
    spec = sc.filters[name]
    if spec.kind == "model":
        return spec.model, None, None
    if spec.kind == "truth":
        return sc.truth_models[instance], None, None
    draw = draw or 0
    data = calibration.get(sc, instance, draw) if calibration is not None else calibration_data(sc, instance, draw)
    model, info = FITS[spec.kind](sc, data, spec.options, sc.calibration.seed_of(draw))
    info["data"] = data.source
    info["draw"] = draw
    freq = float(sc.trajectory.freq)
    cap = sc.calibration.max_tau_c
    if cap is not None:
        model, info["bounded"] = bound_correlation_times(model, data.x.shape[1] / freq if cap == "recording" else cap,
                                                         freq)
    info["warnings"] = long_memory_warnings(model, data.x.shape[1], freq)
    return model, info, data


# ------------------------------------------------------------------------------------------ statistics
def run_windows(result, level: float, outages, windows: dict, diverged=None) -> tuple[list, dict]:
    """(window names, arrays) of per-run window means (`torchins.study.uncertainty`), each (W, N):
    win_position (m, mean absolute error over the 3 axes), win_orientation (rad, likewise),
    win_orientation_axis (W, N, 3) rad (roll, pitch, yaw axes of the body frame), win_coverage (fraction of
    the window's epochs whose NEES lies inside the `level` ellipsoid). Diverged runs (`diverged` (N,) bool)
    are NaN, so that paired comparisons leave them out of both filters."""
    from scipy.stats import chi2

    from .. import metrics
    from .uncertainty import run_window_means

    masks = window_masks(result.times.numpy(), [(o.start, o.end) for o in outages], windows["converge"],
                         windows["after"])
    if diverged is not None and np.any(diverged):
        keep = ~np.asarray(diverged, bool)
        names, kept = run_windows(result.select(torch.as_tensor(keep)), level, outages, windows) if keep.any() \
            else (list(masks), None)
        full = {}
        for k, shape in (("win_position", ()), ("win_orientation", ()), ("win_orientation_axis", (3,)),
                         ("win_coverage", ())):
            full[k] = np.full((len(masks), keep.size, *shape), np.nan)
            if kept is not None:
                full[k][:, keep] = kept[k]
        return names, full
    pos = result.position_error.detach().abs().cpu().numpy()  # (N, E, 3) m
    att = result.orientation_error.detach().abs().cpu().numpy()  # (N, E, 3) rad
    inside = (metrics.nees(result).detach().cpu().numpy() <= chi2.ppf(level, 6)).astype(np.float64)
    axis = np.stack([run_window_means(att[..., k], masks) for k in range(3)], -1) if masks else np.zeros((0, 0, 3))
    return list(masks), dict(win_position=run_window_means(pos.mean(-1), masks),
                             win_orientation=run_window_means(att.mean(-1), masks),
                             win_orientation_axis=axis, win_coverage=run_window_means(inside, masks))


def summarise(result, level: float, alpha: float, outages) -> dict:
    """Summary arrays of a `MonteCarloResult` (see `torchins.study.store` for names, shapes and units)."""
    from .. import metrics

    err = metrics.mean_error(result)
    ns = metrics.average_nees(result, alpha=alpha)
    cs = metrics.coverage(result, level=level)
    cov = result.covariance.detach()
    sd = torch.sqrt(torch.diagonal(cov, dim1=-2, dim2=-1).clamp_min(0)).mean(0).cpu().numpy()  # (E, 6)
    t = result.times.numpy().astype(np.float64)
    t0 = min((o.start for o in outages), default=0.0)
    return dict(times=t, t_rel=t - t0, position_mean=err.position_mean, orientation_mean=err.orientation_mean,
                position_axis=err.position_axis, orientation_axis=err.orientation_axis,
                position_norm=err.position_norm, position_rms=err.position_rms,
                orientation_norm=err.orientation_norm, orientation_rms=err.orientation_rms, predicted_sd=sd,
                nees_mean=ns.mean, nees_bounds=np.array([ns.lower, ns.upper]), coverage=cs.coverage,
                coverage_band=np.array([cs.lower, cs.upper]), level=np.array(level), alpha=np.array(alpha),
                n_runs=np.array(result.n_runs))


def _variances(sc, instance: int, model, data: CalibrationData | None) -> dict:
    """Theoretical WVs (6, J) of the filter and true models at the calibration scales, and the empirical ones."""
    if data is None:
        return {}
    tau = data.wv.tau.to(torch.float64)
    nan = np.full((6, tau.numel()), np.nan)

    def wv_of(m):
        return nan if m is None else torch.cat([m.gyro.haar_wv(tau), m.accel.haar_wv(tau)]).detach().numpy()

    return dict(wv_tau=data.wv.scales.numpy(), wv_empirical=data.wv.variance.numpy(), wv_ci_low=data.wv.ci_low.numpy(),
                wv_ci_high=data.wv.ci_high.numpy(), wv_filter=wv_of(model), wv_truth=wv_of(sc.truth_models[instance]),
                av_tau=data.av.taus.numpy(), av_empirical=data.av.variance.numpy())


def run_cell(sc, instance: int, name: str, progress: Callable | None = None, draw: int | None = None,
             calibration: CalibrationCache | None = None):
    """Run one cell (calibration `draw` of a calibrated filter) -> (arrays, metadata, MonteCarloResult);
    `calibration`: see `filter_model`."""
    t_start = time.perf_counter()
    model, info, data = filter_model(sc, instance, name, draw, calibration)
    t_cal = time.perf_counter() - t_start
    t1 = time.perf_counter()
    res = run_monte_carlo(sc, instance, model, progress)
    t_mc = time.perf_counter() - t1
    arrays, div = summarise_kept(res, summarise, sc.outputs["level"], sc.outputs["alpha"], sc.gnss.outages)
    arrays.update(_variances(sc, instance, model, data))
    win_names, win = run_windows(res, sc.outputs["level"], sc.gnss.outages, sc.outputs["windows"], div.diverged)
    arrays.update(win)
    # the navigation-error statistics the report tabulates, so that a study without stored runs has them too
    masks = window_masks(res.times.numpy(), [(o.start, o.end) for o in sc.gnss.outages], **sc.outputs["windows"])
    arrays.update(study_arrays(res, masks, attitude=reference_attitude(sc.trajectory, res.times),
                               diverged=div.diverged))
    steps = sc.n_runs * (len(sc.trajectory) - 1)
    meta = dict(
        status="ok", digest=sc.digest, instance=instance, parameters=sc.instances[instance], filter=name,
        draw=draw, kind=sc.filters[name].kind, windows=win_names,
        filter_model={"gyro": model.gyro.to_string(), "accel": model.accel.to_string()},
        truth=sc.truth_text[instance], calibration=info, n_runs=sc.n_runs, seed=sc.seed,
        divergence=div.summary(res.run_ids.tolist()),
        wall_s=dict(calibration=t_cal, monte_carlo=t_mc, total=time.perf_counter() - t_start),
        replicate_steps_per_s=steps / t_mc if t_mc > 0 else math.nan, device=str(sc.device),
        finished=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        versions=_versions(),
    )
    return arrays, meta, res


def _versions() -> dict:
    from .. import __version__

    return dict(torchins=__version__, torch=torch.__version__, numpy=np.__version__,
                python=platform.python_version())


# ------------------------------------------------------------------------------------------ tasks
@dataclasses.dataclass(frozen=True)
class CellTask:
    """What a worker needs to run one cell: the validated file data, where it came from, the cell, the folder."""

    source: str
    config: dict
    digest: str
    instance: int
    filter: str
    cell: str
    out: str
    draw: int | None = None


class CellRunner:
    """Runs cells of studies: `runner(task, progress=None)` is what an executor calls. It keeps what the cells
    it runs in one process share: the studies built from their tasks (by digest; `scenario`, when given, is
    one already built), a `ScenarioCache` of file digests and flights, and a `CalibrationCache`. Pickled to
    another process (a process pool, a Dask worker) it travels empty and builds what it needs there."""

    def __init__(self, scenario=None):
        self._scenarios: dict = {} if scenario is None else {scenario.digest: scenario}
        self._files = ScenarioCache()
        self.calibration = CalibrationCache()

    def __getstate__(self) -> dict:
        return {"empty": True}  # not {}: an empty state would skip __setstate__

    def __setstate__(self, state: dict) -> None:
        self.__init__()

    def scenario(self, task: CellTask):
        """The study of `task`, built from its configuration the first time, and checked to be the same study."""
        sc = self._scenarios.get(task.digest)  # one lookup: safe when a thread pool runs the cells
        if sc is None:
            sc = build_scenario(task.config, task.source, self._files)
            if sc.digest != task.digest:
                raise TorchinsError(f"{task.source}: its data files changed since the study started (digest "
                                    f"{sc.digest}, expected {task.digest})")
            self._scenarios = {sc.digest: sc}
        return sc

    def __call__(self, task: CellTask, progress: Callable | None = None) -> dict:
        """Run a cell and write it into the store; a failure is written as a failed cell, not raised."""
        store = Store(task.out)
        t0 = time.perf_counter()
        try:
            sc = self.scenario(task)
            with intra_op():  # a cell's own work is small tensors: one intra-op thread per cell worker
                arrays, meta, res = run_cell(sc, task.instance, task.filter, progress, task.draw,
                                             calibration=self.calibration)
            store.write_cell(task.cell, arrays, meta, result=res if sc.outputs["runs"] else None)
            return meta
        except (TorchinsError, RuntimeError, ValueError, FloatingPointError, torch.linalg.LinAlgError) as e:
            meta = dict(status="failed", digest=task.digest, instance=task.instance, filter=task.filter,
                        draw=task.draw, error=f"{type(e).__name__}: {e}", traceback=traceback.format_exc(limit=8),
                        wall_s=dict(total=time.perf_counter() - t0))
            store.write_cell(task.cell, None, meta)
            return meta


def execute(task: CellTask, progress: Callable | None = None) -> dict:
    """Run one cell with nothing kept for the next (`CellRunner` keeps the study between cells)."""
    return CellRunner()(task, progress)
