"""Calibration methods behind one protocol, so that a study compares built-in and user-written ones alike.

A calibrator is a callable

    fn(recording: Recording, **options) -> model  |  (model, diagnostics)

taking a static recording (`Recording`: samples `(N, k)`, rate in Hz, channel names) and its options, and
returning the sensor model of each channel: an `ImuModel` (for the six IMU channels), a `SensorModel` (three
channels), or a list of k `Sum`s (one per channel, in the recording's order), with every parameter set, in
the discrete per-sample parameterisation of `torchins.processes`; optionally with a dict of JSON-serialisable
diagnostics (objective values, notes...).

Calibrators are named in three ways (`resolve_calibrator`): a registered name ("gmwm", "avlr", "mle" are
built in; `register_calibrator` adds one), "package.module:function" (imported on use), or the callable
itself. `run_calibrator` runs one and checks what it returns: an import failure, an exception inside, a
wrong return type or an invalid model all become one `TorchinsError` naming the calibrator and what was
expected, and nothing half-made is returned.

In a study file, `calibration.methods` names a calibrator beside the built-in methods: "mle" (with the
structures of `calibration.gmwm` unless its options give them), another registered name, or
`{method: "package.module:function", name: MyCal, options: {...}}`; it is fitted to every calibration
recording the built-in methods fit, and a failure fails that calibrated filter's cells only, with the
message of `run_calibrator` in their status.

Built-in options (`gmwm`, `mle`): `model` (one structure for every channel, or one per channel), or `gyro` /
`accel` (a structure, a `SensorModel` or three, for the channels named "gyro.*" / "accel.*"), then the
method's own keywords (`gmwm`: n_starts, weights, seed, robust; `fit_mle`: mean, n_starts, n_polish,
n_exact, seed). `avlr`: `gyro` / `accel` (or `model`) = "auto" (default: automatic white noise + random walk
regions) or a dict of tau regions for `avlr`.
"""
from __future__ import annotations

__all__ = ["CalibrationOutput", "Calibrator", "Recording", "calibrate_avlr", "calibrate_gmwm", "calibrate_mle",
           "calibrators", "channel_options", "register_calibrator", "resolve_calibrator", "run_calibrator"]

import importlib
import json
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from ..errors import TorchinsError, bad_input, describe, one_of
from ..processes import Process, SensorModel, Sum, as_sum
from ..statespace import CHANNELS, ImuModel
from .variance import check_freq

_EXPECTED = ("an ImuModel, a SensorModel or a list of one fully set Sum per channel, optionally as a pair "
             "(model, diagnostics dict)")


@dataclass(frozen=True, eq=False)
class Recording:
    """A static recording: `samples (N, k)` float64 (channel unit, e.g. rad/s, m/s^2; gravity and Earth rate
    may be in them), `freq` Hz, `channels` k names (default the IMU's "gyro.x" .. "accel.z" for k = 6).

    From a `torchins.data.StaticRecording`: `Recording.from_static(rec)`; from channel-major series `x (6, N)`
    (as a study's calibration data holds them): `Recording(x.T, freq)`."""

    samples: np.ndarray
    freq: float
    channels: tuple

    def __init__(self, samples: np.ndarray, freq: float, channels: tuple | list | None = None) -> None:
        where = "Recording"
        try:
            x = np.ascontiguousarray(samples, dtype=np.float64)
        except (TypeError, ValueError):
            raise bad_input(where, "samples", type(samples).__name__, "an array (N, k) of floats") from None
        if x.ndim != 2 or x.shape[0] < 2 or x.shape[1] < 1:
            raise bad_input(where, "samples.shape", x.shape, "(N, k) with N >= 2 samples of k >= 1 channels")
        if not np.isfinite(x).all():
            raise bad_input(where, "samples", "non-finite values", "finite samples")
        f = check_freq(freq, where)
        if channels is None:
            if x.shape[1] != len(CHANNELS):
                raise bad_input(where, "channels", None, f"{x.shape[1]} channel names (defaults exist for 6)")
            channels = CHANNELS
        channels = tuple(str(c) for c in channels)
        if len(channels) != x.shape[1] or len(set(channels)) != len(channels):
            raise bad_input(where, "channels", channels, f"{x.shape[1]} distinct names, one per column")
        object.__setattr__(self, "samples", x)
        object.__setattr__(self, "freq", f)
        object.__setattr__(self, "channels", channels)

    @classmethod
    def from_static(cls, rec) -> Recording:
        """From a `torchins.data.StaticRecording` (gyro and accel columns, channels "gyro.x" .. "accel.z")."""
        return cls(np.concatenate([np.asarray(rec.gyro), np.asarray(rec.accel)], 1), rec.freq)

    @property
    def series(self) -> np.ndarray:
        """The channels as series `(k, N)`, the layout of the calibration functions."""
        return np.ascontiguousarray(self.samples.T)

    def sensor_of(self, i: int) -> str:
        """Sensor name of channel i: the part before the first '.' ("gyro" for "gyro.x")."""
        return self.channels[i].split(".")[0]


class Calibrator(Protocol):
    """The calibrator protocol (see the module docstring)."""

    def __call__(self, recording: Recording, **options): ...


@dataclass(frozen=True)
class CalibrationOutput:
    """What `run_calibrator` returns: `models` (one `Sum` per channel, float parameters), `diagnostics` (dict),
    `name` (the calibrator's), `channels`."""

    models: tuple
    diagnostics: dict
    name: str
    channels: tuple

    @property
    def imu_model(self) -> ImuModel:
        """The models as an `ImuModel` (recordings of the six IMU channels in their order)."""
        if self.channels != CHANNELS:
            raise TorchinsError(f"calibrator {self.name!r}: channels {self.channels} are not the IMU's {CHANNELS}")
        return ImuModel(gyro=list(self.models[:3]), accel=list(self.models[3:]))


_REGISTRY: dict[str, Callable] = {}


def register_calibrator(name: str, fn: Callable, replace: bool = False) -> None:
    """Register `fn` under `name` (letters, digits, '_', '-'); `replace=True` overrides an existing one."""
    if not isinstance(name, str) or not name or not all(c.isalnum() or c in "_-" for c in name):
        raise bad_input("register_calibrator", "name", name, "a name of letters, digits, '_' or '-'")
    if not callable(fn):
        raise bad_input("register_calibrator", "fn", fn, "a callable fn(recording, **options)")
    if name in _REGISTRY and not replace:
        raise bad_input("register_calibrator", "name", name, "a new name (or replace=True)")
    _REGISTRY[name] = fn


def calibrators() -> list[str]:
    """Names of the registered calibrators."""
    return sorted(_REGISTRY)


def _spec_name(spec) -> str:
    if isinstance(spec, str):
        return spec
    return getattr(spec, "__qualname__", None) or getattr(spec, "__name__", None) or type(spec).__name__


def resolve_calibrator(spec: str | Callable) -> Callable:
    """The calibrator named by `spec`: a registered name, "package.module:function", or a callable."""
    if callable(spec) and not isinstance(spec, str):
        return spec
    if not isinstance(spec, str) or not spec:
        raise bad_input("calibrator", "method", spec, f"a registered name ({one_of(calibrators())}), "
                        "'package.module:function' or a callable")
    if ":" not in spec:
        if spec not in _REGISTRY:
            raise bad_input("calibrator", "method", spec, f"a registered name ({one_of(calibrators())}) or "
                            "'package.module:function'")
        return _REGISTRY[spec]
    module, _, attr = spec.partition(":")
    if not module or not attr:
        raise bad_input("calibrator", "method", spec, "'package.module:function'")
    try:
        mod = importlib.import_module(module)
    except Exception as e:  # noqa: BLE001 - any failure while importing user code is reported the same way
        raise TorchinsError(f"calibrator {spec!r}: cannot import module {module!r} ({type(e).__name__}: {e})") from None
    obj = mod
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise TorchinsError(f"calibrator {spec!r}: module {module!r} has no attribute {attr!r}")
        obj = getattr(obj, part)
    if not callable(obj):
        raise TorchinsError(f"calibrator {spec!r}: {attr!r} is a {type(obj).__name__}: expected a callable "
                            "fn(recording, **options)")
    return obj


def _check_output(name: str, out, rec: Recording) -> tuple[tuple, dict]:
    """(models, diagnostics) from what calibrator `name` returned, or a TorchinsError saying what is wrong."""
    def fail(what: str) -> TorchinsError:
        return TorchinsError(f"calibrator {name!r} returned {what}: expected {_EXPECTED}")

    diagnostics = {}
    if isinstance(out, tuple) and len(out) == 2 and isinstance(out[1], dict):
        out, diagnostics = out
    elif isinstance(out, tuple) and len(out) == 2 and not isinstance(out[0], (Sum, Process, str)):
        raise fail(f"a pair whose second item is a {type(out[1]).__name__}, not a diagnostics dict")
    if isinstance(out, ImuModel):
        models = out.channels()
    elif isinstance(out, SensorModel):
        models = list(out.axes)
    elif isinstance(out, (list, tuple)) and all(isinstance(m, (Sum, Process)) for m in out) and out:
        models = [as_sum(m) for m in out]
    else:
        raise fail(f"a {type(out).__name__} ({describe(out)})")
    k = len(rec.channels)
    if len(models) != k:
        raise fail(f"{len(models)} channel models for a recording of {k} channels")
    clean = []
    for ch, m in zip(rec.channels, models):
        if len(m) == 0:
            raise TorchinsError(f"calibrator {name!r}: channel {ch}: empty model: expected at least one process")
        if not m.is_set:
            raise TorchinsError(f"calibrator {name!r}: channel {ch}: {m!r} has unset parameters: expected every "
                                "parameter set")
        try:
            clean.append(Sum.from_dict(m.to_dict()))  # plain floats, re-validated
        except TorchinsError as e:
            raise TorchinsError(f"calibrator {name!r}: channel {ch}: invalid model: {e}") from None
    try:
        json.dumps(diagnostics)
    except (TypeError, ValueError) as e:
        raise TorchinsError(f"calibrator {name!r}: diagnostics are not JSON-serialisable ({e}): expected a dict of "
                            "numbers, strings, lists and dicts") from None
    return tuple(clean), diagnostics


def run_calibrator(spec: str | Callable, recording: Recording, options: dict | None = None) -> CalibrationOutput:
    """Resolve `spec`, run it on `recording` with `options` (keyword arguments) and validate its output."""
    name = _spec_name(spec)
    if not isinstance(recording, Recording):
        raise bad_input(f"calibrator {name!r}", "recording", type(recording).__name__, "a Recording")
    if options is None:
        options = {}
    if not isinstance(options, dict) or not all(isinstance(k, str) for k in options):
        raise bad_input(f"calibrator {name!r}", "options", options, "a dict of keyword arguments")
    fn = resolve_calibrator(spec)
    try:
        out = fn(recording, **options)
    except TorchinsError as e:
        raise TorchinsError(f"calibrator {name!r}: {e}") from None
    except Exception as e:  # noqa: BLE001 - a plug-in's own bug must fail its cell with its name on it
        raise TorchinsError(f"calibrator {name!r} raised {type(e).__name__}: {e}") from None
    models, diagnostics = _check_output(name, out, recording)
    return CalibrationOutput(models=models, diagnostics=diagnostics, name=name, channels=recording.channels)


# ------------------------------------------------------------------------------------------------ built-ins

def channel_options(rec: Recording, options: dict, where: str) -> list:
    """Per-channel values of the `model` option (one for all channels, or a list of k) or of the per-sensor
    options (`gyro`, `accel`, ...: a value, a `SensorModel` or three values for that sensor's channels);
    the per-sensor keys found are removed from `options`."""
    k = len(rec.channels)
    sensors = sorted({rec.sensor_of(i) for i in range(k)})
    per_sensor = {s: options.pop(s) for s in sensors if s in options}
    if "model" in options:
        if per_sensor:
            raise bad_input(where, "options", sorted(per_sensor), "either model or per-sensor options, not both")
        m = options.pop("model")
        if isinstance(m, SensorModel):
            m = list(m.axes)
        if isinstance(m, (list, tuple)):
            if len(m) != k:
                raise bad_input(where, "model", f"{len(m)} models", f"one model, or one per channel ({k})")
            return list(m)
        return [m] * k
    out = []
    for i in range(k):
        s = rec.sensor_of(i)
        if s not in per_sensor:
            raise bad_input(where, "options", sorted(options) or "{}", f"model, or {one_of(sensors)} (the "
                            f"structure to fit to channel {rec.channels[i]})")
        v = per_sensor[s]
        if isinstance(v, SensorModel):
            v = list(v.axes)
        if isinstance(v, (list, tuple)):
            j = [c for c in range(k) if rec.sensor_of(c) == s].index(i)
            if len(v) != sum(rec.sensor_of(c) == s for c in range(k)):
                raise bad_input(where, s, f"{len(v)} models", f"one model, or one per {s} channel")
            v = v[j]
        out.append(v)
    return out


def calibrate_gmwm(recording: Recording, **options):
    """GMWM of each channel's Haar wavelet variance (`torchins.calibration.gmwm`)."""
    from .gmwm import gmwm
    from .variance import wavelet_variance

    structures = [as_sum(m) for m in channel_options(recording, options, "gmwm")]
    robust = bool(options.pop("robust", False))
    wv = wavelet_variance(recording.series, recording.freq, robust=robust)
    res = gmwm(wv, structures, **options)
    return list(res.models), {"method": "gmwm", "structures": [s.to_string() for s in structures],
                              "objective": [float(v) for v in res.objective.reshape(-1)],
                              "n_distinct_optima": [int(v) for v in res.n_distinct_optima.reshape(-1)]}


def calibrate_avlr(recording: Recording, **options):
    """Allan-variance linear regression per channel: "auto" regions or a dict of them (`avlr`)."""
    from .avlr import avlr, avlr_auto
    from .variance import allan_variance

    k = len(recording.channels)
    if "model" not in options and not any(recording.sensor_of(i) in options for i in range(k)):
        options["model"] = "auto"
    settings = channel_options(recording, options, "avlr")
    if options:
        raise bad_input("avlr", "options", sorted(options), "model, or per-sensor settings ('auto' or regions)")
    av = allan_variance(recording.series, recording.freq)
    fits = []
    for i, s in enumerate(settings):
        try:
            fits.append(avlr_auto(av[i]) if s == "auto" else avlr(av[i], **s))
        except TorchinsError as e:
            raise TorchinsError(f"AVLR of {recording.channels[i]}: {e}") from None
        except TypeError:
            raise bad_input("avlr", recording.channels[i], s, "'auto' or a dict of tau regions") from None
    return [f.model for f in fits], {"method": "avlr", "coefficients": [f.coefficients for f in fits],
                                     "regions": [{k: list(v) for k, v in f.regions.items()} for f in fits],
                                     "notes": [list(f.notes) for f in fits]}


def calibrate_mle(recording: Recording, **options):
    """Maximum likelihood on each channel's series (`torchins.calibration.fit_mle`)."""
    from .mle import fit_mle

    structures = [as_sum(m) for m in channel_options(recording, options, "mle")]
    res = fit_mle(recording.series, structures, freq=recording.freq, **options)
    return list(res.models), {"method": "mle", "structures": [s.to_string() for s in structures],
                              "loglik": [float(v) for v in res.loglik.reshape(-1)],
                              "stderr": [dict(s) for s in res.stderr],
                              "converged": [bool(v) for v in res.converged.reshape(-1)],
                              "mean": [float(v) for v in res.mean.reshape(-1)]}


for _name, _fn in (("gmwm", calibrate_gmwm), ("avlr", calibrate_avlr), ("mle", calibrate_mle)):
    register_calibrator(_name, _fn)
