"""The objects a scenario file points at: the trajectory (a generator's, or a recorded flight read, cut,
smoothed and resampled), the true IMU noise sources (models or static recordings) and the calibration
recording. A `ScenarioCache` lets repeated builds reuse file digests and the last recorded flight."""
from __future__ import annotations

__all__ = ["ScenarioCache", "calibration_recording", "trajectory", "truth_sources"]

import json
import pathlib

from .. import generators, recordings, trajectory_csv
from ..config import Section
from ..errors import TorchinsError, describe
from ..noise import ImuNoise, ModelNoise, StaticNoise
from ..recording_pool import RecordingPool
from ..sizing import check_trajectory
from ..statespace import ImuModel
from .schema import TrajectorySection, TruthSection
from .templates import parse_sensor_model


class ScenarioCache:
    """What repeated builds of scenarios can share: file digests (`digests`, by path, size and modification
    time) and the last `trajectories` recorded flights (by file digest and the trajectory section's settings;
    they are large). Hold one where the same files are built again and again (a study's cells in one process,
    a loop over overrides); without one a build reads everything afresh."""

    def __init__(self, trajectories: int = 1):
        self.digests: dict = {}
        self.size = trajectories
        self._flights: dict = {}

    def flight(self, key, load):
        """The flight of `key`, loaded by `load()` the first time."""
        traj = self._flights.get(key)
        if traj is None:
            traj = load()
            while len(self._flights) >= self.size:
                self._flights.pop(next(iter(self._flights)))
            self._flights[key] = traj
        return traj


# ------------------------------------------------------------------------------------------------ trajectory
def trajectory(ts: TrajectorySection, hashes: dict, cache: ScenarioCache | None = None):
    """The `Trajectory` of the trajectory section (a recorded flight from `cache` when it holds it)."""
    sec = ts.at
    if ts.generator is not None:
        try:
            return getattr(generators, ts.generator)(duration=ts.duration, freq=ts.freq)
        except TorchinsError as e:
            raise sec.error(None, str(e)) from None
    key = (hashes[str(ts.path)], json.dumps(ts.smooth, sort_keys=True), ts.start, ts.duration, ts.freq,
           json.dumps(ts.csv_options, sort_keys=True))
    if cache is None:
        return _flight(ts)
    return cache.flight(key, lambda: _flight(ts))


def _flight(ts: TrajectorySection):
    """A recorded flight read from its CSV file, cut to [start, start + duration), smoothed, resampled."""
    sec, path, start, duration, freq = ts.at, ts.path, ts.start, ts.duration, ts.freq
    try:
        traj = trajectory_csv.read_trajectory_csv(path, **ts.csv_options)
    except TorchinsError as e:
        raise sec.error(ts.key, str(e)) from None
    t0, span = float(traj.t[0]), float(traj.duration)
    if start + (duration or 0.0) > span + 1e-9 or start >= span:
        raise sec.error("duration" if duration else "start",
                        f"start + duration = {start + (duration or 0):g} s exceeds the trajectory's "
                        f"{span:g} s ({path})")
    if start > 0 or (duration is not None and duration < span - 1e-9):
        end = t0 + span if duration is None else t0 + start + duration
        traj = traj.segment(t0 + start, end)
    try:
        if ts.smooth is True:
            traj = traj.smooth()
        elif isinstance(ts.smooth, dict):
            traj = traj.smooth(**ts.smooth)
        if freq is not None and abs(freq - traj.freq) > 1e-9 * freq:
            check_trajectory(float(traj.duration) * freq, "resampled")
            traj = traj.resample(freq)
    except TorchinsError as e:
        raise sec.error("smooth" if freq is None else "freq", str(e)) from None
    return traj


# ------------------------------------------------------------------------------------------------ truth
def _static_list(sec: Section, key: str, base, hashes) -> list:
    """The recordings (`torchins.recordings.Recording`) named by `sec[key]`: one or a list."""
    v = sec.get(key)
    names = [v] if isinstance(v, (str, dict)) else v
    if not (isinstance(names, list) and names and all(isinstance(x, (str, dict)) for x in names)):
        raise sec.error(key, f"got {describe(v)}: expected a recording (data-set name, path or {{file: ..., "
                             "units: ...}}) or a list")
    return [recordings.from_config(Section({key: n}, sec.where, sec.path), key, base, hashes) for n in names]


def _check_length(sec: Section, key: str, n_have: int, n_need: int, freq: float, what: str):
    if n_have < n_need:
        raise sec.error(key, f"{what} holds {n_have} samples ({n_have / freq:g} s): expected at least the flight's "
                             f"{n_need} IMU samples ({n_need / freq:g} s)")


def truth_sources(truth: TruthSection, base: pathlib.Path, traj, instances: list[dict], hashes: dict,
                  start: str = "stationary") -> list[tuple]:
    """(true ImuModel or None, noise source, description) per instance; `start`: how sampled AR1 truth states
    start (`torchins.conventions`)."""
    sec = truth.at
    freq, need = float(traj.freq), len(traj) - 1
    if truth.static:
        remove_mean = truth.remove_mean
        recs = []
        for r in _static_list(sec, "static", base, hashes):
            rec = StaticNoise(*_static_arrays(sec, "static", r), remove_mean=remove_mean, name=r.name)
            _check_rate(sec, "static", rec.freq, freq, r.path)
            _check_length(sec, "static", rec.n_samples, need, freq, f"recording {r.path.name}")
            recs.append(rec)
        src = recs[0] if len(recs) == 1 else RecordingPool(recs)
        text = {"static": [p.gyro.name for p in recs]}
        return [(None, src, text) for _ in instances]
    parts, static_text = {}, {}
    for sensor in truth.recorded:
        s = sec.section(sensor)
        (r,) = _static_list(s, "static", base, hashes)
        rec = StaticNoise(*_static_arrays(s, "static", r), remove_mean=s.boolean("remove_mean", True), name=r.name)
        _check_rate(s, "static", rec.freq, freq, r.path)
        _check_length(s, "static", rec.n_samples, need, freq, f"recording {r.path.name}")
        parts[sensor] = getattr(rec, sensor)
        static_text[sensor] = f"static {r.name}"
    out = []
    for k, params in enumerate(instances):
        try:
            models = {s: parse_sensor_model(sec, s, freq, params) for s in ("gyro", "accel") if s not in parts}
        except TorchinsError as e:
            if not params:
                raise
            # the same key fails for one instance only: say which, with its values
            values = ", ".join(f"{n} = {v!r}" if isinstance(v, str) else f"{n} = {v:g}" for n, v in params.items())
            raise TorchinsError(f"{e} (instance {k}: {values})") from None
        if not parts:
            m = ImuModel(gyro=models["gyro"], accel=models["accel"])
            out.append((m, ModelNoise(gyro=m.gyro, accel=m.accel, start=start),
                        {"gyro": m.gyro.to_string(), "accel": m.accel.to_string()}))
        else:
            src = ImuNoise(gyro=parts.get("gyro", models.get("gyro")), accel=parts.get("accel", models.get("accel")),
                           start=start)
            text = {s: static_text.get(s) or models[s].to_string() for s in ("gyro", "accel")}
            out.append((None, src, text))
    return out


def _to_static(sec: Section, key: str, rec):
    """The `torchins.data.StaticRecording` of a `torchins.recordings.Recording` named by `sec[key]`."""
    try:
        return rec.to_static()
    except TorchinsError as e:
        raise sec.error(key, str(e)) from None


def _static_arrays(sec: Section, key: str, rec) -> tuple:
    """(gyro (N, 3) rad/s, accel (N, 3) m/s^2, freq Hz) of a `torchins.recordings.Recording`."""
    static = _to_static(sec, key, rec)
    return static.gyro, static.accel, static.freq


def _check_rate(sec: Section, key: str, rec_freq: float, freq: float, path):
    if abs(rec_freq - freq) > 1e-9 * freq:
        raise sec.error(key, f"recording {pathlib.Path(path).name} is sampled at {rec_freq:g} Hz: expected the "
                             f"IMU rate {freq:g} Hz of the trajectory")


def calibration_recording(sec: Section, base: pathlib.Path, hashes: dict, freq: float):
    """The real calibration recording `sec["static"]` (a `torchins.data.StaticRecording`) at the IMU rate."""
    rec = recordings.from_config(sec, "static", base, hashes)
    static = _to_static(sec, "static", rec)
    _check_rate(sec, "static", static.freq, freq, rec.path)
    return static
