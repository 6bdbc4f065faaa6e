"""Templating of scenario files: `key.path=value` overrides, `{name}` placeholders of instance parameters, the
continuous form `GM(tau_c=.., variance=..)` of a Gauss-Markov term, and model strings (or `sensor:NAME`) read
into `SensorModel`s / `ImuModel`s at the IMU rate, each error naming the file and key."""
from __future__ import annotations

__all__ = ["apply_overrides", "builtin_sensor", "continuous_gm", "fill_parameters", "parse_imu_model",
           "parse_sensor_model"]

import copy
import difflib
import re
from typing import Sequence

import yaml

from ..config import Section, parse_yaml
from ..errors import TorchinsError, describe
from ..plausibility import model_problem
from ..processes import AR1, SensorModel, parse_model
from ..sensors import sensor_models, sensor_part
from ..statespace import ImuModel


def apply_overrides(data: dict, overrides: Sequence[str], where: str) -> dict:
    """A copy of `data` with `key.path=value` assignments applied (values parsed as YAML, e.g. `[[1, 2]]`)."""
    data = copy.deepcopy(data)
    for item in overrides or ():
        if not isinstance(item, str) or "=" not in item:
            raise TorchinsError(f"{where}: override {item!r}: expected KEY.PATH=VALUE, e.g. n_runs=10")
        key, text = item.split("=", 1)
        parts = [k.strip() for k in key.strip().split(".")]
        if not all(parts):
            raise TorchinsError(f"{where}: override {item!r}: empty key in {key!r}")
        try:
            value = parse_yaml(text)
        except yaml.YAMLError as e:
            raise TorchinsError(f"{where}: override {item!r}: value {text!r} is not valid YAML "
                                f"({getattr(e, 'problem', None) or e})") from None
        node = data
        for i, k in enumerate(parts[:-1]):
            nxt = node.get(k)
            if nxt is None:
                nxt = node[k] = {}
            if not isinstance(nxt, dict):
                raise TorchinsError(f"{where}: override {item!r}: {'.'.join(parts[:i + 1])} is "
                                    f"{describe(nxt)}, not a mapping")
            node = nxt
        node[parts[-1]] = value
    return data



_PLACEHOLDER = re.compile(r"\{([^{}]*)\}")
_CONTINUOUS_GM = re.compile(r"\b(GM|AR1)\s*\(([^()]*\btau_c\b[^()]*)\)", re.IGNORECASE)


def fill_parameters(text: str, params: dict | None, sec: Section, key: str) -> str:
    """`text` with each `{name}` replaced by the instance's value (a string parameter as written, a number as
    its repr); params None: a model that is the same for every instance (a filter's, a GMWM structure), where a
    placeholder is an error."""
    def sub(m):
        name = m.group(1).strip()
        if params is None:
            raise sec.error(key, f"placeholder {{{name}}}: instance parameters are allowed in truth models only: "
                                 "expected fixed values (a filter that follows the instance is `truth` or a "
                                 "calibrated one)")
        if name not in params:
            known = sorted(params)
            close = difflib.get_close_matches(name, known, n=1)
            hint = f"; did you mean {{{close[0]}}}?" if close else ""
            raise sec.error(key, f"placeholder {{{name}}} is not an instance parameter{hint} "
                                 f"(parameters: {', '.join(known) or 'none; add an instances section'})")
        v = params[name]
        # a name (a sensor, a recording) goes in as written; a number as its exact repr
        return v if isinstance(v, str) else repr(float(v))

    return _PLACEHOLDER.sub(sub, text)


def continuous_gm(text: str, freq: float, sec: Section, key: str) -> str:
    """Rewrite `GM(tau_c=.., variance=..)` (or `q=..` PSD) as the discrete `AR1(phi=.., sigma2=..)` at `freq`."""
    def sub(m):
        args = {}
        for a in m.group(2).split(","):
            if "=" not in a:
                raise sec.error(key, f"{m.group(0)!r}: expected keyword arguments tau_c=..., variance=... (or q=...)")
            k, v = (s.strip() for s in a.split("=", 1))
            try:
                args[k] = float(v)
            except ValueError:
                raise sec.error(key, f"{m.group(0)!r}: {k} = {v!r} is not a number") from None
        extra = sorted(set(args) - {"tau_c", "variance", "q"})
        if extra or ("variance" in args) == ("q" in args):
            raise sec.error(key, f"{m.group(0)!r}: expected tau_c (s) and one of variance (unit^2) or q "
                                 f"(unit^2/s){'; unknown ' + ', '.join(extra) if extra else ''}")
        try:
            p = (AR1.from_tau_variance(args["tau_c"], args["variance"], freq) if "variance" in args
                 else AR1.from_tau_psd(args["tau_c"], args["q"], freq))
        except TorchinsError as e:
            raise sec.error(key, f"{m.group(0)!r}: {e}") from None
        return p.to_string()

    return _CONTINUOUS_GM.sub(sub, text)


def parse_sensor_model(sec: Section, key: str, freq: float, params: dict | None = None, structure: bool = False):
    """A `SensorModel` from a model string or 3 of them (one per axis); `structure`: unset parameters allowed."""
    v = sec.get(key)
    if isinstance(v, str) and v.strip().lower().startswith("sensor:") and not structure:
        # `sensor:{name}` names the instance's sensor
        return builtin_sensor(sec, key, fill_parameters(v, params, sec, key).split(":", 1)[1].strip(), freq)
    texts = [v] if isinstance(v, str) else v
    if not (isinstance(texts, list) and len(texts) in (1, 3) and all(isinstance(x, str) for x in texts)):
        raise sec.error(key, f"got {describe(v)}: expected a model string such as 'WN(sigma2=1e-6) + "
                             "AR1(phi=0.999, sigma2=1e-10)' or a list of 3 (one per axis)")
    sums = []
    for axis, t in enumerate(texts):
        at = f"{key}[{axis}]" if len(texts) > 1 else key  # which axis of a per-axis list
        t = continuous_gm(fill_parameters(t, params, sec, at), freq, sec, at)
        try:
            sums.append(parse_model(t))
        except TorchinsError as e:
            raise sec.error(at, str(e)) from None
    model = SensorModel(sums[0] if len(sums) == 1 else sums)
    if not structure and not model.is_set:
        raise sec.error(key, f"{v!r} has unset parameters: expected every parameter given, e.g. "
                             "'WN(sigma2=1e-6)'")
    if not structure and model_problem(model, freq):
        raise sec.error(key, model_problem(model, freq))
    return model


def builtin_sensor(sec: Section, key: str, name: str, freq: float):
    """`sensor:NAME`: that sensor of a built-in model (`torchins.sensors`) at the IMU rate."""
    sensor = key.split(".")[-1]
    if sensor not in ("gyro", "accel"):
        raise sec.error(key, f"sensor:{name}: a built-in sensor model is a gyro or accel model: expected it under "
                             "a gyro or accel key")
    if name.lower() not in sensor_models():
        close = difflib.get_close_matches(name.lower(), sensor_models(), n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise sec.error(key, f"sensor:{name}: no such built-in sensor model{hint}; expected one of "
                             f"{', '.join(sensor_models())}")
    try:
        return sensor_part(name.lower(), sensor, freq)
    except TorchinsError as e:
        raise sec.error(key, str(e)) from None


def parse_imu_model(sec: Section, freq: float, params: dict | None = None):
    sec.check_keys(["gyro", "accel"], required=["gyro", "accel"])
    return ImuModel(gyro=parse_sensor_model(sec, "gyro", freq, params),
                    accel=parse_sensor_model(sec, "accel", freq, params))

