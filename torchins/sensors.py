"""Built-in error models of real IMUs, selectable by name: `sensor_model("kvh1750", freq=100.0)`.

The models ship with the package (`sensor_models.json`, written by `experiments/builtin_sensor_models.py`
with each fit's provenance) and need no data folder: GMWM fits to the published Haar wavelet variances of
the KVH 1750, NavChip, LN200 and iMAR (gyroscopes only), and to a static recording of an ADIS16405, one model
per channel in the discrete per-sample parameterisation at the sensor's own rate.

`sensor_model(name, freq)` converts them to the rate of a simulation (`resample`): the continuous
characteristics are kept, i.e. the IEEE-952 coefficients N (WN), K (RW), Q (QN), R (DR), and for an AR1 its
correlation time and low-frequency power spectral density. For white noise, quantisation and drift this keeps
the wavelet variance in seconds exactly; for an AR1 slower than the new sample period it keeps the stationary
variance, and a faster one becomes the white noise it averages into (the output of a sensor sampled at a
lower rate is the average of its internal samples).
"""
from __future__ import annotations

__all__ = ["resample", "sensor_info", "sensor_model", "sensor_models", "sensor_part"]

import json
import math
from functools import lru_cache
from importlib import resources

from .errors import TorchinsError, bad_input, one_of
from .processes import Process, SensorModel, Sum
from .statespace import ImuModel

_FILE = "sensor_models.json"


@lru_cache(maxsize=1)
def _catalogue() -> dict:
    text = resources.files("torchins").joinpath(_FILE).read_text()
    return json.loads(text)["sensors"]


def sensor_models() -> list[str]:
    """Names of the built-in sensor models."""
    return sorted(_catalogue())


def sensor_info(name: str) -> dict:
    """Description, native rate `freq` (Hz), source, fit details and whether accelerometers are included."""
    entry = _entry(name)
    return {k: v for k, v in entry.items() if k not in ("gyro", "accel")} | {"has_accel": entry["accel"] is not None}


def _entry(name: str) -> dict:
    cat = _catalogue()
    key = str(name).lower() if isinstance(name, str) else name
    if key not in cat:
        raise bad_input("sensor_model", "name", name, one_of(sensor_models()))
    return cat[key]


def _axes(entry: dict, sensor: str) -> list[Sum]:
    return [Sum.from_dict(d) for d in entry[sensor]]


def resample(model, freq_from: float, freq_to: float) -> Sum:
    """The `Sum` (or process, or model string) at rate `freq_from` (Hz) expressed at `freq_to` (Hz), keeping its
    continuous characteristics (see the module docstring)."""
    from .processes import as_sum

    for field, f in (("freq_from", freq_from), ("freq_to", freq_to)):
        if isinstance(f, bool) or not isinstance(f, (int, float)) or not (math.isfinite(f) and f > 0):
            raise bad_input("resample", field, f, "a sampling rate > 0 Hz")
    r = freq_to / freq_from
    terms: list[Process] = []
    for t in as_sum(model):
        if not t.is_set:
            raise bad_input("resample", "model", t, "every parameter set")
        terms.append(t.resampled(r))
    return Sum(terms)


def sensor_part(name: str, sensor: str, freq: float | None = None) -> SensorModel:
    """One sensor ("gyro" or "accel") of the built-in model `name` at `freq` Hz (default: its own rate): what a
    study file's model string `sensor:NAME` means for that sensor."""
    if sensor not in ("gyro", "accel"):
        raise bad_input("sensor_part", "sensor", sensor, "'gyro' or 'accel'")
    entry = _entry(name)
    if entry[sensor] is None:
        raise TorchinsError(f"sensor model {name!r} has no {sensor} model (gyroscopes only): expected another "
                            f"built-in for the {sensor}, e.g. 'sensor:ln200', or a model string")
    native = float(entry["freq"])
    return SensorModel([resample(m, native, native if freq is None else freq) for m in _axes(entry, sensor)])


def sensor_model(name: str, freq: float | None = None, accel=None) -> ImuModel:
    """The built-in `ImuModel` named `name` (see `sensor_models()`), at `freq` Hz (default: its own rate).

    `accel` replaces the accelerometer model: another built-in name (its accelerometers, converted from their
    own rate) or a model at `freq` (anything `SensorModel` accepts). A gyroscope-only entry (iMAR) needs it;
    `sensor_model("imar", 100.0, accel="ln200")` pairs the iMAR gyroscopes with the LN200 accelerometers
    (the two are tactical/navigation-grade fibre-optic IMUs).
    """
    entry = _entry(name)
    native = float(entry["freq"])
    target = native if freq is None else freq
    gyro = [resample(m, native, target) for m in _axes(entry, "gyro")]
    if accel is None:
        if entry["accel"] is None:
            raise TorchinsError(f"sensor_model: {name!r} has gyroscopes only: pass accel= (a built-in name such as "
                                f"'ln200', or an accelerometer model at {target:g} Hz)")
        acc = [resample(m, native, target) for m in _axes(entry, "accel")]
    elif isinstance(accel, str) and accel.lower() in _catalogue():
        other = _entry(accel)
        if other["accel"] is None:
            raise bad_input("sensor_model", "accel", accel, "a built-in with accelerometers, or a model")
        acc = [resample(m, float(other["freq"]), target) for m in _axes(other, "accel")]
    else:
        try:
            acc = list(SensorModel(accel).axes)
        except TorchinsError as e:
            raise TorchinsError(f"sensor_model: accel: {e}") from None
    return ImuModel(gyro=gyro, accel=acc)
