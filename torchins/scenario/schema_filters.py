"""The schema of the filter sections of scenario files: `calibration` (how fitted filters get their data and
fits), `filters` (named filter models) and `outputs` (what the report compares), one frozen dataclass each.
Model strings (GMWM structures, filter models) are read at the IMU rate by the build."""
from __future__ import annotations

__all__ = ["AVLR_RULES", "CALIBRATION_KEYS", "CalibrationSection", "FiltersSection", "OutputsSection", "Variant"]

import dataclasses
import difflib
import re

from ..config import Section
from ..errors import describe
from ..paths import component_problem, file_clash
from ..rng import check_seed
from .specs import CALIBRATED, METHOD_LABELS, METHODS, PLUGIN, PLUGIN_LABELS, slug_of

CALIBRATION_KEYS = ("methods", "duration", "static", "gmwm", "avlr", "seed", "max_tau_c", "repeats")


def _frozen(cls):
    return dataclasses.dataclass(frozen=True)(cls)


# ------------------------------------------------------------------------------------------------ calibration
_AVLR_REGIONS = ("wn", "rw", "qn", "dr", "bi")


def _avlr_setting(sec: Section, key: str):
    v = sec.get(key, "auto")
    if v == "auto":
        return "auto"
    if isinstance(v, dict):
        s = sec.section(key)
        s.check_keys(_AVLR_REGIONS)
        out = {}
        for k in s.data:
            r = s.get(k)
            if not (isinstance(r, list) and len(r) == 2 and all(isinstance(x, (int, float)) and
                                                                 not isinstance(x, bool) and x > 0 for x in r)
                    and r[0] <= r[1]):
                raise s.error(k, f"got {describe(r)}: expected a region [tau_min, tau_max] in s, 0 < min <= max")
            out[k] = (float(r[0]), float(r[1]))
        if not out:
            raise s.error(None, f"expected at least one region among {', '.join(_AVLR_REGIONS)}")
        return out
    raise sec.error(key, f"got {describe(v)}: expected 'auto' or regions {{wn: [tau_lo, tau_hi], rw: [...]}} in s")


AVLR_RULES = ("short", "long")
_IDENT = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")



@_frozen
class Variant:
    """One calibrated filter: its `method` and `settings` (GMWM: n_starts, weights, robust; the structures of
    `at["gyro"]`, `at["accel"]` are read by the build; AVLR: gyro, accel ("auto" or regions), rule,
    turn_on_bias)."""

    method: str
    settings: dict
    at: Section = dataclasses.field(repr=False, compare=False)


def _gmwm_settings(g: Section) -> dict:
    g.check_keys(["gyro", "accel", "n_starts", "weights", "robust"])
    for sensor in ("gyro", "accel"):
        if sensor not in g:
            raise g.error(sensor, "missing: expected the model structure to fit, e.g. 'WN + AR1'")
    return dict(n_starts=g.number("n_starts", 200, lo=1, integer=True),
                weights=g.string("weights", "ci", choices=["ci", "diag"]), robust=g.boolean("robust", False))


def _avlr_settings(a: Section) -> dict:
    a.check_keys(["gyro", "accel", "rule", "turn_on_bias"])
    out = {s: _avlr_setting(a, s) for s in ("gyro", "accel")}
    out["rule"] = a.string("rule", "short", choices=list(AVLR_RULES))
    out["turn_on_bias"] = a.boolean("turn_on_bias", False)
    return out


def _plugin_variant(sec: Section, where: str, method: str, own: dict) -> tuple[str, "Variant"]:
    """(default label, `Variant`) of a calibrator named by a registered name or "package.module:function"; its
    keyword options come from the entry's `options` (for "mle" without structures, those of `calibration.gmwm`).
    The calibrator is imported only when a cell runs it, so a plug-in that fails fails its own cells."""
    from ..calibration.plugins import calibrators

    extra = sorted(set(own) - {"options"})
    if extra:
        raise sec.error(where, f"unknown key(s) {', '.join(map(str, extra))} for calibrator {method!r}: expected "
                               "method, name and options")
    options = own.get("options", {})
    if not isinstance(options, dict) or not all(isinstance(k, str) for k in options):
        raise sec.error(f"{where}.options", f"got {describe(options)}: expected a mapping of the calibrator's "
                                            "keyword arguments")
    options = dict(options)
    if ":" in method:
        module, _, attr = method.partition(":")
        if not (all(_IDENT.fullmatch(p) for p in module.split(".")) and all(_IDENT.fullmatch(p)
                                                                             for p in attr.split("."))):
            raise sec.error(where, f"got method {method!r}: expected 'package.module:function'")
        label = attr.split(".")[-1]
    else:
        if method not in calibrators():
            names = sorted(set(METHODS) | set(calibrators()))
            close = difflib.get_close_matches(method, names, n=1)
            raise sec.error(where, f"got method {method!r}{f' (did you mean {close[0]!r}?)' if close else ''}: "
                                   f"expected {', '.join(names)} or 'package.module:function'")
        label = PLUGIN_LABELS.get(method, method)
    if method == "mle" and not {"model", "gyro", "accel"} & set(options):
        g = sec.get("gmwm") or {}
        if not (isinstance(g, dict) and "gyro" in g and "accel" in g):
            raise sec.error(f"{where}.options", "mle needs the structures to fit: expected options {gyro: 'WN + "
                                                "AR1', accel: 'WN'} (or those of calibration.gmwm)")
        options.update(gyro=g["gyro"], accel=g["accel"])
    return label, Variant(PLUGIN, {"calibrator": method, "options": options}, sec)


def _variants(sec: Section) -> dict:
    """label -> `Variant` of `calibration.methods`: names of methods (the sections' settings) or mappings
    {method: gmwm | avlr, name: label, ...settings replacing the section's}, or calibrators run through the
    plug-in protocol (`torchins.calibration.plugins`): a registered name such as "mle", or
    {method: "package.module:function", name: label, options: {...}}."""
    m = sec.get("methods")
    entries = list(METHODS) if m == "both" else ([m] if isinstance(m, (str, dict)) else m)
    if not (isinstance(entries, list) and entries and all(isinstance(x, (str, dict)) for x in entries)):
        raise sec.error("methods", f"got {describe(m)}: expected gmwm, avlr, both or a list of them (or of "
                                   "{method: avlr, name: AVLR-long, rule: long} variants, or of calibrators "
                                   "{method: 'package.module:function', name: label, options: {...}})")
    base = {k: dict(sec.get(k) or {}) for k in METHODS}
    for k in METHODS:
        if not isinstance(sec.get(k) or {}, dict):
            raise sec.error(k, f"got {describe(sec.get(k))}: expected a mapping of the method's settings")
    out = {}
    for j, x in enumerate(entries):
        where = f"methods[{j}]"
        if isinstance(x, str):
            method, label, own = x, None, {}
        else:
            own = dict(x)
            method, label = own.pop("method", None), own.pop("name", None)
            if label is not None and (not isinstance(label, str) or not label.strip()):
                raise sec.error(where, f"name {label!r}: expected a non-empty filter name")
        if not isinstance(method, str) or not method:
            raise sec.error(where, f"got method {describe(method)}: expected gmwm, avlr, a registered calibrator "
                                   "or 'package.module:function'")
        if method in METHODS:
            s = Section({**base[method], **own}, sec.where, f"{sec.path}.{where}" if own else f"{sec.path}.{method}")
            variant = Variant(method, _gmwm_settings(s) if method == "gmwm" else _avlr_settings(s), s)
            default = METHOD_LABELS[method]
        else:
            default, variant = _plugin_variant(sec, where, method, own)
        label = label or default
        if label in out:
            raise sec.error(where, f"filter name {label!r} is given twice: expected distinct names (name: ...)")
        out[label] = variant
    return out


@_frozen
class CalibrationSection:
    """variants: filter label -> `Variant`; methods: those used, in `METHODS` order; repeats: calibration
    recordings per instance; duration: s of each (None: a real recording's whole length / repeats); static:
    whether a real recording (`at["static"]`) is given; seed; max_tau_c: s, "recording" or None."""

    variants: dict
    methods: tuple
    repeats: int
    duration: float | None
    static: bool
    seed: int
    max_tau_c: float | str | None
    at: Section = dataclasses.field(repr=False, compare=False)

    @classmethod
    def read(cls, sec: Section, seed: int, truth_has_model: bool) -> "CalibrationSection | None":
        """The section, or None when the file has none; `seed`: the top-level seed (the default);
        `truth_has_model`: whether a synthetic recording can be sampled from the truth."""
        if not sec.data:
            return None
        sec.check_keys(CALIBRATION_KEYS, required=["methods"])
        variants = _variants(sec)
        methods = tuple(m for m in METHODS if any(v.method == m for v in variants.values()))
        repeats = sec.number("repeats", 1, lo=1, integer=True)
        duration = sec.number("duration", None, lo=0, lo_open=True) if "duration" in sec else None
        if "static" not in sec:
            if not truth_has_model:
                raise sec.error("static", "the truth is static recordings, so there is no model to sample a "
                                          "synthetic calibration recording from: expected a static calibration "
                                          "recording")
            if duration is None:
                raise sec.error("duration", "missing: expected the length in s of the synthetic static recording "
                                            "sampled from the true model (or a `static` recording)")
        for k in METHODS:
            if sec.get(k) and k not in methods:
                raise sec.error(k, f"given but {k} is not among the methods")
        cal_seed = check_seed(sec.number("seed", seed, lo=0, integer=True), f"{sec.where}: calibration.seed")
        cap = sec.get("max_tau_c")
        if cap is not None and cap != "recording":
            cap = sec.number("max_tau_c", lo=0, lo_open=True) if not isinstance(cap, str) else None
            if cap is None:
                raise sec.error("max_tau_c", f"got {describe(sec.get('max_tau_c'))}: expected a time in s, "
                                             "'recording' or null")
        return cls(variants=variants, methods=methods, repeats=repeats, duration=duration, static="static" in sec,
                   seed=cal_seed, max_tau_c=cap, at=sec)


# ------------------------------------------------------------------------------------------------ filters
@_frozen
class FiltersSection:
    """Filter name -> kind: "truth", "model" (its {gyro, accel} models in `at[name]`, read by the build) or a
    calibration method, the calibrated filters (variants) first."""

    kinds: dict
    at: Section = dataclasses.field(repr=False, compare=False)

    @classmethod
    def read(cls, sec: Section, calibration: CalibrationSection | None, truth_has_model: bool) -> "FiltersSection":
        kinds = {label: v.method for label, v in (calibration.variants.items() if calibration else ())}
        for name in sec.data:
            if not isinstance(name, str):
                raise sec.error(str(name), f"filter name {name!r} is read as {type(name).__name__}: expected a "
                                           f"string (quote it: '{name}')")
            if name in kinds:
                raise sec.error(name, f"the name {name!r} is taken by a calibrated filter of calibration.methods")
            v = sec.get(name)
            if v == "truth":
                if not truth_has_model:
                    raise sec.error(name, "'truth' needs a true noise model, but the truth is static recordings")
                kinds[name] = "truth"
            elif isinstance(v, dict):
                sec.section(name).check_keys(["gyro", "accel"], required=["gyro", "accel"])
                kinds[name] = "model"
            else:
                raise sec.error(name, f"got {describe(v)}: expected {{gyro: model, accel: model}} or truth")
        if not kinds:
            raise sec.error(None, "expected at least one filter: named models {name: {gyro: ..., accel: ...}} and/or "
                                  "calibration.methods")
        # each filter's results are stored under its slug: two names with one file name would share a cell (and
        # names differing only in case do on case-insensitive file systems)
        # (and a name whose slug is another's + ".result" would take its full result's file)
        clash = file_clash({name: slug_of(name) for name in kinds})
        if clash:
            raise sec.error(clash[0], f"its results file name {slug_of(clash[0])!r} is that of{clash[2]} filter "
                                      f"{clash[1]!r}: expected names that differ in letters, digits or _ . - (not "
                                      "only in case; none another's name + '.result')")
        for name in kinds:
            if component_problem(slug_of(name)):
                raise sec.error(name, f"its results file name {slug_of(name)!r}: expected "
                                      f"{component_problem(slug_of(name))}")
        return cls(kinds=kinds, at=sec)

    @property
    def calibrated(self) -> list:
        return [n for n, k in self.kinds.items() if k in CALIBRATED]


# ------------------------------------------------------------------------------------------------ outputs
def _pair(sec: Section, c, names: list) -> list:
    if not (isinstance(c, list) and len(c) == 2 and all(isinstance(x, str) for x in c)):
        raise sec.error("compare", f"got {describe(c)}: expected two filter names [A, B] (relative error A / B) or "
                                   "a list of such pairs")
    for x in c:
        if x not in names:
            close = difflib.get_close_matches(x, names, n=1)
            raise sec.error("compare", f"{x!r} is not a filter{f' (did you mean {close[0]!r}?)' if close else ''}"
                                       f": expected one of {', '.join(names)}")
    if c[0] == c[1]:
        raise sec.error("compare", f"got {c}: expected two different filters (relative error A / B)")
    return list(c)



@_frozen
class OutputsSection:
    """compare: the first pair [A, B] (relative error A / B) or None; pairs: all of them (`outputs.compare`, or
    every filter against `outputs.reference`, or by default the calibrated filters against GMWM); level: coverage level;
    alpha: NEES bounds level 1 - alpha; runs: keep every cell's full result; windows: {converge, after} s."""

    compare: list | None
    pairs: list
    level: float
    alpha: float
    runs: bool
    windows: dict

    @classmethod
    def read(cls, sec: Section, filters: FiltersSection) -> "OutputsSection":
        sec.check_keys(["compare", "reference", "level", "alpha", "runs", "windows"])
        names = list(filters.kinds)
        c = sec.get("compare")
        ref = sec.get("reference")
        if ref is not None:
            if c is not None:
                raise sec.error("reference", "given with compare: expected one of them (reference R compares "
                                             "every other filter with R)")
            if not isinstance(ref, str) or ref not in names:
                close = difflib.get_close_matches(str(ref), names, n=1)
                raise sec.error("reference", f"{ref!r} is not a filter{f' (did you mean {close[0]!r}?)' if close else ''}"
                                             f": expected one of {', '.join(names)}")
            pairs = [[f, ref] for f in names if f != ref]
        elif c is None:
            calibrated = filters.calibrated
            pairs = [[f, "GMWM"] for f in names if f != "GMWM" and f in calibrated] if "GMWM" in names else []
            pairs.sort(key=lambda p: p != ["AVLR", "GMWM"])  # the paper's pair first
            pairs = pairs or ([names[:2]] if len(names) >= 2 else [])
        elif isinstance(c, list) and c and all(isinstance(x, list) for x in c):
            pairs = [_pair(sec, x, names) for x in c]
        else:
            pairs = [_pair(sec, c, names)]
        w = sec.section("windows")
        w.check_keys(["converge", "after"])
        windows = dict(converge=w.number("converge", 60.0, lo=0), after=w.number("after", 60.0, lo=0, lo_open=True))
        return cls(compare=pairs[0] if pairs else None, pairs=pairs,
                   level=sec.number("level", 0.7, lo=0, hi=1, lo_open=True, hi_open=True),
                   alpha=sec.number("alpha", 0.05, lo=0, hi=1, lo_open=True, hi_open=True),
                   runs=sec.boolean("runs", False), windows=windows)

    def as_dict(self) -> dict:
        """The `Scenario.outputs` mapping (the keys of this dataclass)."""
        return dataclasses.asdict(self)
