"""Initial-condition conventions: how the truth's sensor errors start and what the filter believes at t0.

Two conventions are in use, and for a mismatched filter model they give different answers (an AVLR random
walk has no turn-on bias; a stationary Gauss-Markov truth has one), so a study names the one it runs:

- ``realistic`` (default): every Gauss-Markov (AR1) truth state starts in its stationary law (a turn-on bias),
  the filter's sensor states start with their stationary variance (RW: one step, RC: its variance), and the
  replicates start from the truth perturbed by a draw from the initial navigation covariance, which the filter
  is given.
- ``paper``: the authors' software (R packages navigation + simts), which produced the paper's figures: every
  AR1 truth state starts at 0 (simts ``gen_ar1``: x_{-1} = 0, the first sample is one innovation), the filter
  starts at the true navigation state with P0 = 0 for position, velocity and attitude, and P0 = 0 for the
  Gauss-Markov and random-walk sensor states.

Random walks and drifts start at 0 in both; a random constant (RC) and the moving-average state of
quantisation noise (QN) are drawn in the truth whatever the start, so ``zero`` leaves their filter variance
as it is unless a value is given for them explicitly. With ``zero`` the filter ignores the first innovation of
an AR1 or RW truth (variance sigma2 or gamma2, one sample), exactly as the authors' software does.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Mapping

from .errors import TorchinsError
from .processes import PROCESS_TYPES
from .statespace import SENSORS, StateSpace

__all__ = ["PRESETS", "TRUTH_STARTS", "SENSOR_RULES", "check_sensor_rule", "initial_sensor_covariance",
           "describe_sensor_rule"]

TRUTH_STARTS = ("stationary", "zero")
SENSOR_RULES = ("stationary", "zero")


def sensor_kinds() -> tuple:
    """The process names a per-kind rule accepts: those with filter states (AR1, RW, RC, QN, DR, ...)."""
    return tuple(sorted(name for name, cls in PROCESS_TYPES.items() if cls.n_states > 0))


# initial navigation sigmas (m, m/s, rad), truth start and filter sensor rule of each preset
PRESETS = {
    "realistic": dict(position=1.0, velocity=0.1, attitude=0.01, truth="stationary", sensors="stationary"),
    "paper": dict(position=0.0, velocity=0.0, attitude=0.0, truth="zero", sensors="zero"),
}


def check_sensor_rule(rule, where: str):
    """`rule` validated: "stationary", "zero", or {"gyro"|"accel": "stationary" | "zero" | {kind: "stationary" |
    "zero" | variance}} (variance >= 0 in the channel's unit^2: rad^2/s^2 or m^2/s^4). Returns a plain copy."""
    if isinstance(rule, str):
        if rule not in SENSOR_RULES:
            raise TorchinsError(f"{where}: got {rule!r}: expected stationary, zero or a mapping per sensor "
                                "{gyro: ..., accel: ...}")
        return rule
    if not isinstance(rule, Mapping) or not rule or set(rule) - {"gyro", "accel"}:
        raise TorchinsError(f"{where}: got {rule!r}: expected stationary, zero or a mapping with keys gyro and/or "
                            "accel")
    out = {}
    for sensor, r in rule.items():
        at = f"{where}.{sensor}"
        if isinstance(r, str):
            if r not in SENSOR_RULES:
                raise TorchinsError(f"{at}: got {r!r}: expected stationary, zero or {{AR1: ..., RW: ...}}")
            out[sensor] = r
            continue
        if not isinstance(r, Mapping) or not r or set(r) - set(sensor_kinds()):
            raise TorchinsError(f"{at}: got {r!r}: expected stationary, zero or a mapping with keys among "
                                f"{', '.join(sensor_kinds())}")
        kinds = {}
        for kind, v in r.items():
            ok = v in SENSOR_RULES or (isinstance(v, (int, float)) and not isinstance(v, bool)
                                       and math.isfinite(v) and v >= 0)
            if not ok:
                raise TorchinsError(f"{at}.{kind}: got {v!r}: expected stationary, zero or a variance >= 0 "
                                    f"({'rad^2/s^2' if sensor == 'gyro' else 'm^2/s^4'})")
            kinds[kind] = v if isinstance(v, str) else float(v)
        out[sensor] = kinds
    return out


def _rule_for(rule, sensor: str, process):
    r = rule if isinstance(rule, str) else rule.get(sensor, "stationary")
    if isinstance(r, str):
        # under `zero` only the states whose truth starts at 0 (AR1, RW, DR) start with no variance
        if r == "zero" and not process.zero_start:
            return "stationary"
        return r
    return r.get(process.name, "stationary")


def initial_sensor_covariance(ss: StateSpace, rule, where: str = "sensor_p0") -> StateSpace:
    """`ss` with the initial variances `p0` (S,) of its sensor-error states set by `rule` (see
    `check_sensor_rule`); "stationary" keeps the state space's own (AR1 stationary variance, RW one step, RC its
    variance, QN q2, DR 0)."""
    rule = check_sensor_rule(rule, where)
    if rule == "stationary" or ss.n == 0:
        return ss
    if len(ss.processes) != ss.n:
        raise TorchinsError(f"{where}: the state space names no process for its states: expected one built by "
                            "torchins.statespace.build_state_space")
    p0 = ss.p0.clone()
    for j, (process, ch) in enumerate(zip(ss.processes, ss.channel.tolist())):
        r = _rule_for(rule, SENSORS[ch // 3], process)
        if r == "zero":
            p0[j] = 0.0
        elif not isinstance(r, str):
            p0[j] = r
    return dataclasses.replace(ss, p0=p0)


def describe_sensor_rule(rule) -> str:
    """A short text of a sensor rule for reports."""
    if isinstance(rule, str):
        return rule
    return "; ".join(f"{s}: {r if isinstance(r, str) else ', '.join(f'{k} {v}' for k, v in r.items())}"
                     for s, r in rule.items())
