"""Aiding sources from a configuration section (a scenario file's `aiding:`), as plain dicts in, objects out.

The section maps a kind to its fields, or to a list of such dicts for several sources of one kind (each with
its own `name`)::

    aiding:
      nhc: {sigma: 0.1, rate: 10}                 # or sigma_lateral / sigma_vertical (m/s); min_speed (m/s)
      odometer: {sigma: 0.05, rate: 10}           # m/s
      heading: {sigma_deg: 1, rate: 1}            # or sigma (rad)
      zupt: {sigma: 0.01, rate: 10, speed_threshold: 0.05}   # m/s, Hz, m/s

Every kind also takes `rate` (Hz), `outages` (a list of [t_start, t_end] s) and `name`. Unset fields take the
class defaults (`NonHolonomic`, `Odometer`, `Heading`, `ZeroVelocity`).
"""
from __future__ import annotations

__all__ = ["KINDS", "aiding_from_config"]

import math

from ..errors import TorchinsError, bad_input, one_of
from .base import Measurement, check_distinct_names
from .heading import Heading
from .vehicle import NonHolonomic, Odometer, ZeroVelocity

_COMMON = ("rate", "outages", "name")
# kind -> (class, the keys it accepts)
KINDS = {
    "nhc": (NonHolonomic, ("sigma", "sigma_lateral", "sigma_vertical", "min_speed") + _COMMON),
    "odometer": (Odometer, ("sigma",) + _COMMON),
    "heading": (Heading, ("sigma", "sigma_deg") + _COMMON),
    "zupt": (ZeroVelocity, ("sigma", "speed_threshold") + _COMMON),
}


def _fields(kind: str, entry: dict, where: str) -> dict:
    """The constructor fields of one entry of kind `kind` (keys checked, aliases resolved)."""
    allowed = KINDS[kind][1]
    for k in entry:
        if k not in allowed:
            raise bad_input(where, "key", k, f"one of {one_of(allowed)}")
    f = dict(entry)
    if kind == "nhc" and "sigma" in f:
        for k in ("sigma_lateral", "sigma_vertical"):
            if k in f:
                raise bad_input(where, k, f[k], "no sigma_lateral / sigma_vertical beside sigma (sigma sets both)")
        s = f.pop("sigma")
        f.update(sigma_lateral=s, sigma_vertical=s)
    if kind == "heading" and "sigma_deg" in f:
        if "sigma" in f:
            raise bad_input(where, "sigma", f["sigma"], "either sigma (rad) or sigma_deg, not both")
        s = f.pop("sigma_deg")
        if isinstance(s, bool) or not isinstance(s, (int, float)) or not math.isfinite(s) or s <= 0:
            raise bad_input(where, "sigma_deg", s, "a finite number of degrees > 0")
        f["sigma"] = math.radians(s)
    if "outages" in f and not isinstance(f["outages"], (list, tuple)):
        raise bad_input(where, "outages", f["outages"], "a list of [t_start, t_end] pairs in s")
    return f


def aiding_from_config(section: dict | None, where: str) -> list[Measurement]:
    """The aiding sources of a configuration section (see the module docstring), in the section's order.

    `where` names the section in error messages (e.g. ``"car.yaml: aiding"``). An empty or None section gives [].

    Example: ``aiding_from_config({"nhc": {"sigma": 0.1, "rate": 10}}, "aiding")`` is
    ``[NonHolonomic(sigma_lateral=0.1, sigma_vertical=0.1, rate=10)]``.
    """
    if section is None:
        return []
    if not isinstance(section, dict):
        raise bad_input("", where, section, f"a mapping of aiding kinds ({one_of(KINDS)}) to their fields")
    out = []
    for kind, value in section.items():
        if kind not in KINDS:
            raise bad_input(where, "key", kind, f"one of {one_of(KINDS)}")
        entries = value if isinstance(value, list) else [value]
        for i, entry in enumerate(entries):
            here = f"{where}.{kind}" + (f"[{i}]" if isinstance(value, list) else "")
            if entry is None:
                entry = {}
            if not isinstance(entry, dict):
                raise bad_input("", here, entry, "a mapping of field names to values" + (
                    "" if isinstance(value, list) else " (or a list of them)"))
            try:
                out.append(KINDS[kind][0](**_fields(kind, entry, here)))
            except TorchinsError as e:
                if str(e).startswith(here):
                    raise
                raise TorchinsError(f"{here}: {e}") from None
    check_distinct_names(out, where)
    return out
