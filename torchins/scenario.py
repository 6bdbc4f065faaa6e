"""Scenario and study files: one YAML file describes a whole evaluation, validated before any work starts.

A file describes a trajectory, GNSS, the true IMU noise and the candidate filter models. Filter models are
given directly, or produced by stochastic calibration (GMWM, AVLR) of a static recording: a synthetic one
sampled from the true model, or a real one. With an `instances` section the true model is a template swept
over parameter values (the paper's sections V-VI); every (instance, filter) pair is one independent cell of
the study (`torchins.study`). Every key but `truth` has a default (in a calibration section: but `methods`, the
`duration` of a synthetic recording and, for GMWM, the structures); units are SI; model strings are discrete,
per sample at the IMU rate (`torchins.processes`), and may write a Gauss-Markov process in continuous form
`GM(tau_c=100, variance=1e-8)` (correlation time s, stationary variance unit^2).

    name: quickstart                      # default: the file's name; output folder torchins-out/<name>
    trajectory:                           # a built-in generator ...
      generator: figure_eight             #   figure_eight | fixed_wing_survey | car_drive | static
      duration: 120                       #   s
      freq: 100                           #   IMU rate, Hz
    # trajectory: {data: uav_flight_600s, smooth: true, start: 0, duration: 600}
    #   ... or a recorded flight: `data` names a file of the data folder, `file` is a CSV path (relative to
    #   this file); smooth: true | false | {cutoff: [5, 5, 2], attitude_cutoff: 10} (Hz); freq resamples;
    #   columns t,north,east,down or t,lat,lon,height (WGS-84, to NED at `origin: [lat, lon, height]`,
    #   default the first sample), attitudes roll,pitch,yaw or qw..qz; angles: rad | deg (undeclared: rad,
    #   refused if evidently degrees); resample: true | Hz for irregular time stamps (torchins.trajectory_csv)
    gnss: {rate: 1, sigma_h: 1.0, sigma_v: 2.0, velocity: false, sigma_vel: 0.1, baro: null,
           outages: [[60, 90]]}           # outage windows [t_start, t_end) in s
    instances:                            # optional sweep: one true model per instance
      parameters:                         #   each a list, or {logspace: [lo, hi], count: n} (decades),
        tau_c: {logspace: [-2, 4], count: 12}   # or {linspace: [lo, hi], count: n}; lists zip together
      axis: tau_c                         #   parameter labelling the figures (default: the first)
      unit: s
      select: null                        #   run only these instance indices (or a count, spread evenly)
    truth:                                # true IMU errors: model strings ({name} = instance parameter) ...
      gyro: "WN(sigma2=1e-12) + GM(tau_c={tau_c}, variance=5e-8)"
      accel: "WN(sigma2=2.5e-9)"
    # truth: {gyro: "sensor:navchip", accel: "sensor:navchip"}   # ... or built-in sensor models (torchins.sensors)
    # truth: {static: [adis16405_imu2, adis16405_imu3], remove_mean: true}   # ... or real recordings
    # truth: {gyro: {static: rec.npz}, accel: "WN(sigma2=1e-4)"}             # ... or one sensor of one
    # a recording: a data-set name, a path (.npz, .csv, .mat) or {file: rec.csv, units: {gyro: deg/s,
    #   accel: g}, columns: {gyro: [wx, wy, wz], ...}, time_unit: ms, freq: 100} (torchins.recordings)
    calibration:                          # filters fitted to a static recording
      methods: [gmwm, avlr]               #   gmwm | avlr | both; filters named GMWM and AVLR; or variants
                                          #   {method: avlr, name: AVLR-long, rule: long} (own settings)
      repeats: 1                          #   independent calibration recordings per instance (K draws)
      duration: 10800                     #   s of synthetic recording sampled from the truth, or
      # static: adis16405_imu1            #   a real recording (then duration, if given, keeps its start)
      gmwm: {gyro: "WN + AR1", accel: "WN", n_starts: 200, weights: ci, robust: false}
                                          #   weights: ci | diag; robust: robust wavelet variance
      avlr: {gyro: auto, accel: auto}     #   auto (white noise + random walk regions found automatically)
                                          #   or regions {wn: [tau_lo, tau_hi], rw: [...], ...} in s;
                                          #   rule: short | long (auto's white-noise line: shortest or longest
                                          #   -1/2 region); turn_on_bias: true adds RC(recording variance - WN)
      seed: 0                             #   default: the top-level seed
      max_tau_c: recording                #   bound fitted AR1 correlation times (s, or the recording's
                                          #   length); default null: the fits as they are
    filters:                              # more named filter models: {gyro: ..., accel: ...} or `truth`
      true model: truth
    conventions: realistic                # initial-condition preset: realistic | paper (torchins.conventions)
    initial:                              # each key defaults to the preset's value
      position: 1.0                       #   sigmas of the initial navigation error (m, m/s, rad); 0 allowed:
      velocity: 0.1                       #   the filter then starts at the true state with P0 = 0
      attitude: 0.01
      sensors: stationary                 #   filter's initial sensor-state variances: stationary | zero |
                                          #   {gyro: {AR1: zero, RW: 1e-12}, accel: stationary} (unit^2)
      truth: stationary                   #   truth Gauss-Markov states: stationary law | zero (x_{-1} = 0)
    n_runs: 200
    seed: 0
    output_rate: 1                        # Hz
    outputs:
      compare: [AVLR, GMWM]               # relative error A / B in the report, or a list of pairs (default:
                                          #   every calibrated filter vs GMWM, else the first two filters)
      windows: {converge: 60, after: 60}  # s: summary windows are "before" (from converge s after the start to
                                          #   the first outage), "outage" and "after" (that long after each)
      level: 0.7                          # coverage level, in (0, 1)
      alpha: 0.05                         # NEES bounds level 1 - alpha, alpha in (0, 1)
      runs: false                         # also keep every cell's full Monte-Carlo result (large)
    device: cpu
    dtype: float64
    chunk_size: 512                       # replicates per batch (memory only; results do not depend on it)
    threads: 1                            # intra-op torch threads per batch (null: torch's choice)
    shared_gain: false                    # covariance-analysis mode (see torchins.monte_carlo): one reference
                                          #   covariance and gain per step for all runs; much faster

`load_scenario` returns a validated `Scenario`; `run_scenario` runs it as a study (`torchins.study.run_study`),
writes the report, and returns the summary text.
"""
from __future__ import annotations

import copy
import dataclasses
import difflib
import hashlib
import json
import math
import pathlib
import re
from importlib import resources
from typing import Any, Sequence

import numpy as np
import torch
import yaml

from .config import Section, file_problem, load_yaml, output_problem, parse_yaml
from .conventions import PRESETS, TRUTH_STARTS, check_sensor_rule
from .errors import TorchinsError, describe
from .paths import component_problem, file_clash
from .plausibility import model_problem
from .rng import check_seed
from .sizing import check_trajectory

GENERATORS = ("figure_eight", "fixed_wing_survey", "car_drive", "static")
METHODS = ("gmwm", "avlr")
METHOD_LABELS = {"gmwm": "GMWM", "avlr": "AVLR"}
TOP_KEYS = ("name", "conventions", "trajectory", "gnss", "instances", "truth", "calibration", "filters", "initial", "n_runs",
            "seed", "output_rate", "outputs", "device", "dtype", "chunk_size", "threads", "shared_gain")
# keys that change neither the numbers nor which cells exist: left out of the study's digest
UNHASHED = (("device",), ("chunk_size",), ("threads",), ("name",), ("outputs", "compare"), ("instances", "select"))


def builtin_scenarios() -> list[str]:
    return sorted(p.name[:-5] for p in resources.files("torchins.scenarios").iterdir() if p.name.endswith(".yaml"))


def _resolve(config: str | pathlib.Path) -> pathlib.Path:
    p = pathlib.Path(config)
    if p.suffix in (".yaml", ".yml") or p.exists():
        return p
    if str(config) in builtin_scenarios():
        return pathlib.Path(str(resources.files("torchins.scenarios") / f"{config}.yaml"))
    raise TorchinsError(f"{config}: no such scenario file or built-in scenario; built-ins: "
                        f"{', '.join(builtin_scenarios())}")


# ------------------------------------------------------------------------------------------------ overrides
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


# ------------------------------------------------------------------------------------------------ specs
@dataclasses.dataclass(frozen=True)
class CalibrationSpec:
    """How calibrated filters get their data and fits.

    methods: the methods used, among ("gmwm", "avlr"). n_samples: samples of the synthetic recording (or of
    each window of the `static` one). static: a `torchins.data.StaticRecording` (real calibration data) or None.
    gmwm: {"gyro": structure, "accel": structure, "n_starts", "weights", "robust"}; avlr: {"gyro": "auto" or
    regions, "accel": ..., "rule": "short" | "long", "turn_on_bias": bool} (the sections' settings).
    variants: filter label -> (method, settings): one calibrated filter each (the sections' settings with the
    entry's own). max_tau_c: bound (s, or "recording" for the recording's length) on fitted AR1 correlation
    times, or None. repeats: independent calibration recordings per instance (synthetic: seeds `seed_of(d)`;
    real: consecutive windows of n_samples); every method of a draw fits the same recording.
    """

    methods: tuple
    n_samples: int | None
    static: Any
    gmwm: dict
    avlr: dict
    seed: int
    max_tau_c: float | str | None = None
    variants: dict = dataclasses.field(default_factory=dict)
    repeats: int = 1

    def seed_of(self, draw: int) -> int:
        """Seed of calibration draw `draw` (0: `seed` itself, so one draw is the study of a single recording)."""
        from .rng import derive_seed

        return self.seed if draw == 0 else derive_seed(self.seed, "calibration-draw", draw)


@dataclasses.dataclass(frozen=True)
class FilterSpec:
    """A filter of the study: `kind` "model" (fixed `model`), "truth" (the instance's true model),
    "gmwm" or "avlr" (fitted per instance and calibration draw, with the method's settings `options`)."""

    name: str
    kind: str
    model: Any = None
    options: Any = None

    @property
    def calibrated(self) -> bool:
        return self.kind in METHODS


@dataclasses.dataclass
class Scenario:
    """A validated scenario or study: every object the cells need, built from the file.

    truth_models: per instance, the true `ImuModel` (None when the truth is static recordings).
    noise: per instance, the Monte-Carlo noise source. instances: per instance, its parameter values;
    [{}] without a sweep. selected: indices of the instances to run. config: the file's data after overrides;
    digest: hash of what determines the results (config with file contents in place of paths).
    """

    name: str
    trajectory: Any
    gnss: Any
    truth_models: list
    noise: list
    truth_text: list
    instances: list
    selected: list
    axis: str | None
    unit: str
    calibration: CalibrationSpec | None
    filters: dict
    initial: Any
    sensor_p0: Any
    truth_start: str
    conventions: str
    n_runs: int
    seed: int
    output_rate: float
    device: str
    dtype: torch.dtype
    chunk_size: int
    threads: int | None
    shared_gain: bool
    outputs: dict
    source: str
    config: dict
    digest: str
    earlier_digests: tuple = ()  # this study's digests under the random generators of earlier versions

    @property
    def is_sweep(self) -> bool:
        return self.axis is not None

    @property
    def repeats(self) -> int:
        return self.calibration.repeats if self.calibration is not None else 1

    def cells(self) -> list[tuple[int, str, int | None]]:
        """(instance index, filter name, calibration draw or None) of every cell to run: instance-major, then
        draw by draw (the calibrated filters of one draw share its recording), the fixed filters last."""
        fitted = [f for f in self.filters if self.filters[f].calibrated]
        fixed = [f for f in self.filters if not self.filters[f].calibrated]
        out = []
        for i in self.selected:
            out += [(i, f, d) for d in range(self.repeats) for f in fitted]
            out += [(i, f, None) for f in fixed]
        return out

    def cell_id(self, instance: int, filter_name: str, draw: int | None = None) -> str:
        slug = _slug(filter_name)
        if draw is not None and self.repeats > 1:
            slug = f"d{draw:02d}-{slug}"
        return f"i{instance:03d}-{slug}" if self.is_sweep else slug


def _slug(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("_") or "model"


# ------------------------------------------------------------------------------------------------ files
def _is_path(v: str) -> bool:
    return "/" in v or "\\" in v or pathlib.Path(v).suffix != ""


def _data_file(sec: Section, key: str, base: pathlib.Path, folder: str, suffix: str,
               hashes: dict) -> pathlib.Path:
    """A file named by `sec[key]`: a path (relative to the config file) or the name of a data-folder file."""
    from . import data

    v = sec.get(key)
    if not isinstance(v, str) or not v:
        raise sec.error(key, f"got {describe(v)}: expected a file path or the name of a data-set file")
    if _is_path(v):
        p = pathlib.Path(v).expanduser()
        p = p if p.is_absolute() else (base / p).resolve()
        problem = file_problem(p)
        if problem:
            raise sec.error(key, f"file {v!r} {problem}")
    else:
        try:
            root = data.data_dir(near=base)
        except TorchinsError as e:
            raise sec.error(key, f"{v!r} names a data-set file, but {e}") from None
        p = root / folder / f"{v}{suffix}"
        if not p.is_file():
            known = sorted(q.stem for q in (root / folder).glob(f"*{suffix}"))
            close = difflib.get_close_matches(v, known, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            names = f"one of {', '.join(known)}" if known else f"a path (the folder holds no {suffix} files)"
            raise sec.error(key, f"no data-set file {v!r} in {root / folder}{hint}; expected {names}"
                                 f"{' or a path' if known else ''}")
    hashes[str(p)] = _file_digest(p)
    return p


_DIGESTS: dict = {}


def _file_digest(p: pathlib.Path) -> str:
    st = p.stat()
    key = (str(p), st.st_size, st.st_mtime_ns)
    if key not in _DIGESTS:
        h = hashlib.sha256()
        with open(p, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                h.update(block)
        _DIGESTS[key] = h.hexdigest()
    return _DIGESTS[key]


# ------------------------------------------------------------------------------------------------ trajectory
_TRAJ_CACHE: dict = {}


def _trajectory(sec: Section, base: pathlib.Path, hashes: dict):
    from . import generators, trajectory_csv

    if "file" in sec or "data" in sec:
        sec.check_keys(["file", "data", "smooth", "start", "duration", "freq", "angles", "origin", "resample"])
        if "file" in sec and "data" in sec:
            raise sec.error("data", "give either `file` (a CSV path) or `data` (a data-set name), not both")
        key = "file" if "file" in sec else "data"
        path = _data_file(sec, key, base, "trajectories", ".csv", hashes)
        smooth = sec.get("smooth", True)
        if isinstance(smooth, dict):
            s = sec.section("smooth")
            s.check_keys(["cutoff", "attitude_cutoff"])
            smooth = {k: s.get(k) for k in ("cutoff", "attitude_cutoff") if k in s}
        elif not isinstance(smooth, bool):
            raise sec.error("smooth", f"got {describe(smooth)}: expected true, false or "
                                      "{cutoff: [north, east, down], attitude_cutoff: f} in Hz")
        start = sec.number("start", 0.0, lo=0.0)
        duration = sec.number("duration", math.inf, lo=0.0, lo_open=True) if "duration" in sec else None
        freq = sec.number("freq", None, lo=0.0, lo_open=True) if "freq" in sec else None
        csv_options = trajectory_csv.options(sec)
        key_ = (hashes[str(path)], json.dumps(smooth, sort_keys=True), start, duration, freq,
                json.dumps(csv_options, sort_keys=True))
        traj = _TRAJ_CACHE.get(key_)
        if traj is None:
            try:
                traj = trajectory_csv.read_trajectory_csv(path, **csv_options)
            except TorchinsError as e:
                raise sec.error(key, str(e)) from None
            t0, span = float(traj.t[0]), float(traj.duration)
            if start + (duration or 0.0) > span + 1e-9 or start >= span:
                raise sec.error("duration" if duration else "start",
                                f"start + duration = {start + (duration or 0):g} s exceeds the trajectory's "
                                f"{span:g} s ({path})")
            if start > 0 or (duration is not None and duration < span - 1e-9):
                end = t0 + span if duration is None else t0 + start + duration
                traj = traj.segment(t0 + start, end)
            try:
                if smooth is True:
                    traj = traj.smooth()
                elif isinstance(smooth, dict):
                    traj = traj.smooth(**smooth)
                if freq is not None and abs(freq - traj.freq) > 1e-9 * freq:
                    check_trajectory(float(traj.duration) * freq, "resampled")
                    traj = traj.resample(freq)
            except TorchinsError as e:
                raise sec.error("smooth" if freq is None else "freq", str(e)) from None
            _TRAJ_CACHE.clear()  # one flight at a time is plenty; they are large
            _TRAJ_CACHE[key_] = traj
        return traj
    sec.check_keys(["generator", "duration", "freq"])
    name = sec.string("generator", "figure_eight", choices=GENERATORS)
    duration = sec.number("duration", 120.0, lo=1.0)
    freq = sec.number("freq", 100.0, lo=1.0)
    check_trajectory(duration * freq, sec.where + ": trajectory")
    try:
        return getattr(generators, name)(duration=duration, freq=freq)
    except TorchinsError as e:
        raise sec.error(None, str(e)) from None


def _dividing_rate(sec: Section, key: str, default: float, freq: float) -> float:
    """`sec[key]`, a rate (Hz) at which every (freq / rate)-th IMU sample is an epoch: at most `freq`, and
    `freq / rate` an integer."""
    rate = sec.number(key, default, lo=0, lo_open=True)
    ratio = freq / rate
    if rate > freq:
        raise sec.error(key, f"got {rate:g}: expected at most the IMU rate {freq:g} Hz")
    if abs(ratio - round(ratio)) > 1e-9 * ratio:
        raise sec.error(key, f"got {rate:g}: expected a rate dividing the IMU rate {freq:g} Hz (IMU rate / rate "
                             f"= {ratio:.6g} is not an integer)")
    return rate


def _gnss(g: Section, traj):
    from .aiding import GNSS

    g.check_keys(["rate", "sigma_h", "sigma_v", "velocity", "sigma_vel", "baro", "outages"])
    outages = g.get("outages", []) or []
    if not isinstance(outages, list) or not all(
            isinstance(o, list) and len(o) == 2 and all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                                        for x in o) for o in outages):
        raise g.error("outages", f"got {describe(outages)}: expected a list of [t_start, t_end] pairs in s")
    t0, t1 = float(traj.t[0]), float(traj.t[-1])
    for o in outages:
        if not o[0] < o[1]:
            raise g.error("outages", f"window {o} is empty: expected [t_start, t_end] with t_start < t_end (s)")
        if not (t0 <= o[0] and o[1] <= t1):
            raise g.error("outages", f"window {o} lies outside the trajectory [{t0:g}, {t1:g}] s: expected a "
                                     "window inside it")
    rate = _dividing_rate(g, "rate", 1.0, traj.freq)
    fields = dict(rate=rate, sigma_h=g.number("sigma_h", 1.0, lo=0, lo_open=True),
                  sigma_v=g.number("sigma_v", 2.0, lo=0, lo_open=True), velocity=g.boolean("velocity", False),
                  sigma_vel=g.number("sigma_vel", 0.1, lo=0, lo_open=True),
                  baro=g.number("baro", None, lo=0, lo_open=True) if g.get("baro") is not None else None,
                  outages=[tuple(map(float, o)) for o in outages])
    try:
        return GNSS(**fields)
    except TorchinsError as e:
        raise g.error(None, str(e)) from None


# ------------------------------------------------------------------------------------------------ instances
def _values(sec: Section, key: str) -> list[float]:
    v = sec.get(key)
    if isinstance(v, list):
        if not v or not all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in v):
            raise sec.error(key, f"got {describe(v)}: expected a non-empty list of numbers")
        return [float(x) for x in v]
    if isinstance(v, dict):
        s = sec.section(key)
        s.check_keys(["logspace", "linspace", "count"], required=["count"])
        kinds = [k for k in ("logspace", "linspace") if k in s]
        if len(kinds) != 1:
            raise s.error(None, "expected exactly one of logspace: [lo, hi] (decades) or linspace: [lo, hi]")
        rng = s.get(kinds[0])
        if not (isinstance(rng, list) and len(rng) == 2 and all(isinstance(x, (int, float)) and
                                                                 not isinstance(x, bool) for x in rng)):
            raise s.error(kinds[0], f"got {describe(rng)}: expected [lo, hi]")
        n = s.number("count", lo=1, integer=True)
        return [float(x) for x in (np.logspace if kinds[0] == "logspace" else np.linspace)(rng[0], rng[1], n)]
    raise sec.error(key, f"got {describe(v)}: expected a list of numbers or {{logspace: [lo, hi], count: n}}")


def _instances(sec: Section) -> tuple[list[dict], list[int], str | None, str]:
    if not sec.data:
        return [{}], [0], None, ""
    sec.check_keys(["parameters", "axis", "unit", "select"], required=["parameters"])
    p = sec.section("parameters")
    if not p.data:
        raise p.error(None, "expected at least one parameter, e.g. tau_c: {logspace: [-2, 4], count: 12}")
    cols = {}
    for k in p.data:
        if not isinstance(k, str) or not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", k):
            raise p.error(str(k), "expected a parameter name made of letters, digits and _")
        cols[str(k)] = _values(p, k)
    lengths = {k: len(v) for k, v in cols.items()}
    if len(set(lengths.values())) != 1:
        raise p.error(None, f"parameters have different numbers of values {lengths}: expected equal lengths")
    n = next(iter(lengths.values()))
    instances = [{k: v[i] for k, v in cols.items()} for i in range(n)]
    axis = sec.string("axis", next(iter(cols)), choices=list(cols))
    unit = sec.string("unit", "")
    sel = sec.get("select")
    if sel is None:
        selected = list(range(n))
    elif isinstance(sel, int) and not isinstance(sel, bool):
        if not 1 <= sel <= n:
            raise sec.error("select", f"got {sel}: expected a count in [1, {n}] or a list of indices")
        selected = sorted({int(round(x)) for x in np.linspace(0, n - 1, sel)})
    elif isinstance(sel, list) and sel and all(isinstance(i, int) and not isinstance(i, bool) for i in sel):
        bad = [i for i in sel if not 0 <= i < n]
        if bad:
            raise sec.error("select", f"indices {bad} out of range: expected indices in [0, {n - 1}]")
        selected = sorted(set(sel))
    else:
        raise sec.error("select", f"got {describe(sel)}: expected a count or a list of instance indices")
    return instances, selected, axis, unit


# ------------------------------------------------------------------------------------------------ models
_PLACEHOLDER = re.compile(r"\{([^{}]*)\}")
_CONTINUOUS_GM = re.compile(r"\b(GM|AR1)\s*\(([^()]*\btau_c\b[^()]*)\)", re.IGNORECASE)


def _fill(text: str, params: dict | None, sec: Section, key: str) -> str:
    """`text` with each `{name}` replaced by the instance's value; params None: a model that is the same for
    every instance (a filter's, a GMWM structure), where a placeholder is an error."""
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
        return repr(float(params[name]))

    return _PLACEHOLDER.sub(sub, text)


def _continuous(text: str, freq: float, sec: Section, key: str) -> str:
    """Rewrite `GM(tau_c=.., variance=..)` (or `q=..` PSD) as the discrete `AR1(phi=.., sigma2=..)` at `freq`."""
    from .processes import AR1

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


def _model(sec: Section, key: str, freq: float, params: dict | None = None, structure: bool = False):
    """A `SensorModel` from a model string or 3 of them (one per axis); `structure`: unset parameters allowed."""
    from .processes import SensorModel, parse_model

    v = sec.get(key)
    if isinstance(v, str) and v.strip().lower().startswith("sensor:") and not structure:
        return _builtin_sensor(sec, key, v.split(":", 1)[1].strip(), freq)
    texts = [v] if isinstance(v, str) else v
    if not (isinstance(texts, list) and len(texts) in (1, 3) and all(isinstance(x, str) for x in texts)):
        raise sec.error(key, f"got {describe(v)}: expected a model string such as 'WN(sigma2=1e-6) + "
                             "AR1(phi=0.999, sigma2=1e-10)' or a list of 3 (one per axis)")
    sums = []
    for axis, t in enumerate(texts):
        at = f"{key}[{axis}]" if len(texts) > 1 else key  # which axis of a per-axis list
        t = _continuous(_fill(t, params, sec, at), freq, sec, at)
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


def _builtin_sensor(sec: Section, key: str, name: str, freq: float):
    """`sensor:NAME`: that sensor of a built-in model (`torchins.sensors`) at the IMU rate."""
    from .sensors import sensor_models, sensor_part

    sensor = key.split(".")[-1]
    if sensor not in ("gyro", "accel"):
        raise sec.error(key, f"sensor:{name}: a built-in sensor model is a gyro or accel model: expected it under "
                             "a gyro or accel key")
    if name.lower() not in sensor_models():
        close = difflib.get_close_matches(name.lower(), sensor_models(), n=1)
        raise sec.error(key, f"sensor:{name}: no such built-in sensor model{f' (did you mean {close[0]!r}?)' if close else ''}"
                             f"; expected one of {', '.join(sensor_models())}")
    try:
        return sensor_part(name.lower(), sensor, freq)
    except TorchinsError as e:
        raise sec.error(key, str(e)) from None


def _imu_model(sec: Section, freq: float, params: dict | None = None):
    from .statespace import ImuModel

    sec.check_keys(["gyro", "accel"], required=["gyro", "accel"])
    return ImuModel(gyro=_model(sec, "gyro", freq, params), accel=_model(sec, "accel", freq, params))


# ------------------------------------------------------------------------------------------------ truth
class RecordingPool:
    """Noise cut from several static recordings of the same sensor: replicate i draws its window from
    recording `derive_seed(seed, "static-pool", tag, i) % K`, then as `torchins.noise.StaticNoise` does.

    recordings: `StaticNoise` sources at one rate. `open` has the noise-source signature (see `torchins.noise`).
    """

    def __init__(self, recordings: Sequence):
        self.recordings = list(recordings)
        rates = {r.freq for r in self.recordings}
        if len(rates) != 1:
            raise TorchinsError(f"static recordings at different rates {sorted(rates)}: expected one rate")
        self.freq = rates.pop()

    def __repr__(self):
        return f"RecordingPool({', '.join(r.gyro.name for r in self.recordings)})"

    @property
    def n_samples(self) -> int:
        return min(r.n_samples for r in self.recordings)

    def assignment(self, ids, seed: int, tag: str = "imu") -> list[int]:
        from .rng import derive_seeds

        keys = np.array([int(i) for i in ids], dtype=np.uint64)
        return (derive_seeds(seed, "static-pool", tag, keys) % np.uint64(len(self.recordings))).tolist()

    def open(self, ids, seed, n_samples, dtype=torch.float64, device="cpu", freq=None, tag="imu"):
        ids = list(ids)
        which = self.assignment(ids, seed, tag)
        parts = []
        for k, rec in enumerate(self.recordings):
            pos = [j for j, w in enumerate(which) if w == k]
            if pos:
                parts.append((pos, rec.open([ids[j] for j in pos], seed, n_samples, dtype, device, freq=freq,
                                            tag=tag)))
        order = torch.tensor([j for pos, _ in parts for j in pos], dtype=torch.long)
        return _PoolStream(parts, torch.argsort(order))


class _PoolStream:
    def __init__(self, parts, inverse):
        self.parts, self.inverse = parts, inverse

    def next(self, T: int):
        outs = [s.next(T) for _, s in self.parts]
        g = torch.cat([o[0] for o in outs], 0)
        a = torch.cat([o[1] for o in outs], 0)
        inv = self.inverse.to(g.device)
        return g[inv], a[inv]


def _static_list(sec: Section, key: str, base, hashes) -> list:
    """The recordings (`torchins.recordings.Recording`) named by `sec[key]`: one or a list."""
    from . import recordings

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


def _truth(sec: Section, base, traj, instances: list[dict], hashes: dict, start: str = "stationary"):
    """(true ImuModel or None, noise source, description) per instance; `start`: how sampled AR1 truth states
    start (`torchins.conventions`)."""
    from .noise import ImuNoise, ModelNoise, StaticNoise

    freq, need = float(traj.freq), len(traj) - 1
    if "static" in sec:
        sec.check_keys(["static", "remove_mean"])
        remove_mean = sec.boolean("remove_mean", True)
        recs = []
        for r in _static_list(sec, "static", base, hashes):
            rec = StaticNoise(*_static_arrays(sec, "static", r), remove_mean=remove_mean, name=r.name)
            _check_rate(sec, "static", rec.freq, freq, r.path)
            _check_length(sec, "static", rec.n_samples, need, freq, f"recording {r.path.name}")
            recs.append(rec)
        src = recs[0] if len(recs) == 1 else RecordingPool(recs)
        text = {"static": [p.gyro.name for p in recs]}
        return [(None, src, text) for _ in instances]
    sec.check_keys(["gyro", "accel"], required=["gyro", "accel"])
    parts, static_text = {}, {}
    for sensor in ("gyro", "accel"):
        if isinstance(sec.get(sensor), dict):
            s = sec.section(sensor)
            s.check_keys(["static", "remove_mean"], required=["static"])
            (r,) = _static_list(s, "static", base, hashes)
            rec = StaticNoise(*_static_arrays(s, "static", r), remove_mean=s.boolean("remove_mean", True), name=r.name)
            _check_rate(s, "static", rec.freq, freq, r.path)
            _check_length(s, "static", rec.n_samples, need, freq, f"recording {r.path.name}")
            parts[sensor] = getattr(rec, sensor)
            static_text[sensor] = f"static {r.name}"
    out = []
    for params in instances:
        models = {s: _model(sec, s, freq, params) for s in ("gyro", "accel") if s not in parts}
        if not parts:
            from .statespace import ImuModel

            m = ImuModel(gyro=models["gyro"], accel=models["accel"])
            out.append((m, ModelNoise(gyro=m.gyro, accel=m.accel, start=start),
                        {"gyro": m.gyro.to_string(), "accel": m.accel.to_string()}))
        else:
            src = ImuNoise(gyro=parts.get("gyro", models.get("gyro")), accel=parts.get("accel", models.get("accel")),
                           start=start)
            text = {s: static_text.get(s) or models[s].to_string() for s in ("gyro", "accel")}
            out.append((None, src, text))
    return out


def _static_arrays(sec: Section, key: str, rec) -> tuple:
    """(gyro (N, 3) rad/s, accel (N, 3) m/s^2, freq Hz) of a `torchins.recordings.Recording`."""
    try:
        static = rec.to_static()
    except TorchinsError as e:
        raise sec.error(key, str(e)) from None
    return static.gyro, static.accel, static.freq


def _check_rate(sec: Section, key: str, rec_freq: float, freq: float, path):
    if abs(rec_freq - freq) > 1e-9 * freq:
        raise sec.error(key, f"recording {pathlib.Path(path).name} is sampled at {rec_freq:g} Hz: expected the "
                             f"IMU rate {freq:g} Hz of the trajectory")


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


def _gmwm_settings(g: Section, freq: float) -> dict:
    g.check_keys(["gyro", "accel", "n_starts", "weights", "robust"])
    out = {}
    for sensor in ("gyro", "accel"):
        if sensor not in g:
            raise g.error(sensor, "missing: expected the model structure to fit, e.g. 'WN + AR1'")
        out[sensor] = _model(g, sensor, freq, structure=True)
    out["n_starts"] = g.number("n_starts", 200, lo=1, integer=True)
    out["weights"] = g.string("weights", "ci", choices=["ci", "diag"])
    out["robust"] = g.boolean("robust", False)
    return out


def _avlr_settings(a: Section) -> dict:
    a.check_keys(["gyro", "accel", "rule", "turn_on_bias"])
    out = {s: _avlr_setting(a, s) for s in ("gyro", "accel")}
    out["rule"] = a.string("rule", "short", choices=list(AVLR_RULES))
    out["turn_on_bias"] = a.boolean("turn_on_bias", False)
    return out


def _variants(sec: Section, freq: float) -> dict:
    """label -> (method, settings) of `calibration.methods`: names of methods (the sections' settings) or
    mappings {method: gmwm | avlr, name: label, ...settings replacing the section's}."""
    m = sec.get("methods")
    entries = list(METHODS) if m == "both" else ([m] if isinstance(m, (str, dict)) else m)
    if not (isinstance(entries, list) and entries and all(isinstance(x, (str, dict)) for x in entries)):
        raise sec.error("methods", f"got {describe(m)}: expected gmwm, avlr, both or a list of them (or of "
                                   "{method: avlr, name: AVLR-long, rule: long} variants)")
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
        if method not in METHODS:
            close = difflib.get_close_matches(str(method), METHODS, n=1)
            raise sec.error(where, f"got method {method!r}{f' (did you mean {close[0]!r}?)' if close else ''}: "
                                   "expected gmwm or avlr")
        label = label or METHOD_LABELS[method]
        if label in out:
            raise sec.error(where, f"filter name {label!r} is given twice: expected distinct names (name: ...)")
        data = {**base[method], **own}
        s = Section(data, sec.where, f"{sec.path}.{where}" if own else f"{sec.path}.{method}")
        out[label] = (method, _gmwm_settings(s, freq) if method == "gmwm" else _avlr_settings(s))
    return out


def _calibration(sec: Section, base, traj, truth, seed: int, hashes: dict) -> CalibrationSpec | None:
    from . import recordings

    if not sec.data:
        return None
    sec.check_keys(["methods", "duration", "static", "gmwm", "avlr", "seed", "max_tau_c", "repeats"],
                   required=["methods"])
    freq = float(traj.freq)
    variants = _variants(sec, freq)
    methods = tuple(m for m in METHODS if any(v[0] == m for v in variants.values()))
    repeats = sec.number("repeats", 1, lo=1, integer=True)
    static = None
    duration = sec.number("duration", None, lo=0, lo_open=True) if "duration" in sec else None
    if "static" in sec:
        rec = recordings.from_config(sec, "static", base, hashes)
        p = rec.path
        try:
            static = rec.to_static()
        except TorchinsError as e:
            raise sec.error("static", str(e)) from None
        _check_rate(sec, "static", static.freq, freq, p)
        n = len(static) // repeats if duration is None else int(round(duration * freq))
        if n * repeats > len(static):
            raise sec.error("duration", f"{repeats} draw(s) of {n / freq:g} s: expected at most the recording's "
                                        f"{static.duration:g} s in all (draws are consecutive windows)")
        n_samples = n
    else:
        if truth[0][0] is None:
            raise sec.error("static", "the truth is static recordings, so there is no model to sample a synthetic "
                                      "calibration recording from: expected a static calibration recording")
        if duration is None:
            raise sec.error("duration", "missing: expected the length in s of the synthetic static recording "
                                        "sampled from the true model (or a `static` recording)")
        n_samples = int(round(duration * freq))
    if n_samples < 64:
        raise sec.error("duration", f"{n_samples} samples: expected at least 64 samples for a wavelet variance")
    for k in METHODS:
        if sec.get(k) and k not in methods:
            raise sec.error(k, f"given but {k} is not among the methods")
    gm = next((v[1] for v in variants.values() if v[0] == "gmwm"), {})
    av = next((v[1] for v in variants.values() if v[0] == "avlr"), {})
    cal_seed = check_seed(sec.number("seed", seed, lo=0, integer=True), f"{sec.where}: calibration.seed")
    cap = sec.get("max_tau_c")
    if cap is not None and cap != "recording":
        cap = sec.number("max_tau_c", lo=0, lo_open=True) if not isinstance(cap, str) else None
        if cap is None:
            raise sec.error("max_tau_c", f"got {describe(sec.get('max_tau_c'))}: expected a time in s, 'recording' "
                                         "or null")
    return CalibrationSpec(methods=methods, n_samples=n_samples, static=static, gmwm=gm, avlr=av,
                           seed=cal_seed, max_tau_c=cap, variants=variants, repeats=repeats)


def _filters(sec: Section, calib: CalibrationSpec | None, truth, freq: float) -> dict:
    filters = {}
    for label, (method, settings) in (calib.variants.items() if calib else ()):
        filters[label] = FilterSpec(label, method, options=settings)
    for fname in sec.data:
        if not isinstance(fname, str):
            raise sec.error(str(fname), f"filter name {fname!r} is read as {type(fname).__name__}: expected a string "
                                        f"(quote it: '{fname}')")
        name = fname
        if name in filters:
            raise sec.error(name, f"the name {name!r} is taken by a calibrated filter of calibration.methods")
        v = sec.get(fname)
        if v == "truth":
            if truth[0][0] is None:
                raise sec.error(name, "'truth' needs a true noise model, but the truth is static recordings")
            filters[name] = FilterSpec(name, "truth")
        elif isinstance(v, dict):
            filters[name] = FilterSpec(name, "model", _imu_model(sec.section(fname), freq))
        else:
            raise sec.error(name, f"got {describe(v)}: expected {{gyro: model, accel: model}} or truth")
    if not filters:
        raise sec.error(None, "expected at least one filter: named models {name: {gyro: ..., accel: ...}} and/or "
                              "calibration.methods")
    # each filter's results are stored under its slug: two names with one file name would share a cell (and
    # names differing only in case do on case-insensitive file systems)
    # (and a name whose slug is another's + ".result" would take its full result's file)
    clash = file_clash({name: _slug(name) for name in filters})
    if clash:
        raise sec.error(clash[0], f"its results file name {_slug(clash[0])!r} is that of{clash[2]} filter "
                                  f"{clash[1]!r}: expected names that differ in letters, digits or _ . - (not only "
                                  "in case; none another's name + '.result')")
    for name in filters:
        if component_problem(_slug(name)):
            raise sec.error(name, f"its results file name {_slug(name)!r}: expected {component_problem(_slug(name))}")
    return filters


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


def _outputs(sec: Section, filters: dict) -> dict:
    sec.check_keys(["compare", "level", "alpha", "runs", "windows"])
    names = list(filters)
    c = sec.get("compare")
    if c is None:
        pairs = [[f, "GMWM"] for f in names if f != "GMWM" and filters[f].calibrated] if "GMWM" in names else []
        pairs.sort(key=lambda p: p != ["AVLR", "GMWM"])  # the paper's pair first
        pairs = pairs or ([names[:2]] if len(names) >= 2 else [])
    elif isinstance(c, list) and c and all(isinstance(x, list) for x in c):
        pairs = [_pair(sec, x, names) for x in c]
    else:
        pairs = [_pair(sec, c, names)]
    w = sec.section("windows")
    w.check_keys(["converge", "after"])
    windows = dict(converge=w.number("converge", 60.0, lo=0), after=w.number("after", 60.0, lo=0, lo_open=True))
    return dict(compare=pairs[0] if pairs else None, pairs=pairs,
                level=sec.number("level", 0.7, lo=0, hi=1, lo_open=True, hi_open=True),
                alpha=sec.number("alpha", 0.05, lo=0, hi=1, lo_open=True, hi_open=True),
                runs=sec.boolean("runs", False), windows=windows)


def random_generator(device: str) -> str:
    """Which generator draws the random numbers on `device`: one definition everywhere (`torchins.rng`), with or
    without the compiled kernels; results depend on it, so it is part of a study's digest."""
    from .rng import GENERATOR

    return GENERATOR


# the CPU generators of earlier versions (compiled xoshiro/ziggurat, numpy SFC64): a folder they wrote is refused
# with that reason, not as another configuration
EARLIER_GENERATORS = ("native", "numpy")


def _digest(config: dict, hashes: dict, generator: str) -> str:
    d = copy.deepcopy(config)
    for path in UNHASHED:
        node = d
        for k in path[:-1]:
            node = node.get(k) if isinstance(node, dict) else None
        if isinstance(node, dict):
            node.pop(path[-1], None)
    payload = json.dumps({"config": d, "files": sorted(hashes.values()), "generator": generator}, sort_keys=True,
                         default=str)
    return hashlib.sha256(payload.encode()).hexdigest()[:16]


def _device(root: Section) -> str:
    """The `device` key: a torch device that exists on this machine (checked here, not in every cell)."""
    device = root.string("device", "cpu")
    problem = _device_problem(device)
    if problem is not None:
        raise root.error("device", problem)
    return device


def _device_problem(device: str) -> str | None:
    """Why `device` cannot run a study here ("got ...: expected ..."), or None."""
    if not re.fullmatch(r"cpu|cuda(:\d+)?|mps", device):
        return f"got {device!r}: expected cpu, cuda, cuda:N or mps"
    if device.startswith("cuda"):
        count = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if count == 0:
            return f"got {device!r}, but no CUDA device is available here: expected cpu"
        if device != "cuda" and int(device[5:]) >= count:
            return f"got {device!r}, but this machine has {count} CUDA device(s): expected cuda:0 .. cuda:{count - 1}"
    mps = getattr(torch.backends, "mps", None)
    if device == "mps" and not (mps is not None and mps.is_available()):
        return "got 'mps', but no MPS (Apple GPU) device is available here: expected cpu"
    return None


def load_scenario(config: str | pathlib.Path, n_runs: int | None = None, seed: int | None = None,
                  device: str | None = None, overrides: Sequence[str] = (), instances=None) -> Scenario:
    """Read and validate a scenario or study file (or a built-in name) before any work starts.

    n_runs, seed, device: replace the file's values. overrides: `key.path=value` strings applied to the file's
    data first (values parsed as YAML). instances: run only that many instances of a sweep, spread evenly over
    it (or a list of indices); same as `instances.select`. Raises `TorchinsError` naming the key and what was
    expected.
    """
    path = _resolve(config)
    raw = load_yaml(path)
    data = apply_overrides(raw.data, overrides, str(path))
    if n_runs is not None:
        data["n_runs"] = n_runs
    if seed is not None:
        data["seed"] = seed
    if device is not None:
        problem = _device_problem(str(device))
        if problem is not None:  # named as what the caller gave, not as the file's key
            raise TorchinsError(f"device (the --device option, device= in Python): {problem}")
        data["device"] = str(device)
    if instances is not None:
        if not isinstance(data.get("instances"), dict):
            raise TorchinsError(f"{path}: instances = {describe(instances)} given, but the file has no instances "
                                "section to select from")
        data["instances"] = dict(data["instances"], select=instances)
    return build_scenario(data, path)


def build_scenario(data: dict, path: str | pathlib.Path) -> Scenario:
    """Validate the data of a scenario file read from `path` (relative paths resolve against its folder)."""
    path = pathlib.Path(path)
    root = Section(data, str(path))
    base = path.resolve().parent
    root.check_keys(TOP_KEYS, required=["truth"])
    hashes: dict = {}
    name = root.string("name", path.stem)
    if not name.strip():
        raise root.error("name", f"got {name!r}: expected a non-empty name (it names the output folder)")
    if component_problem(_slug(name)):  # `..` would name the folder above torchins-out
        raise root.error("name", f"got {name!r}: expected {component_problem(_slug(name))}")
    n_runs_ = root.number("n_runs", 200, lo=1, integer=True)
    seed_ = check_seed(root.number("seed", 0, lo=0, integer=True), f"{path}: seed")
    dtype = {"float64": torch.float64, "float32": torch.float32}[
        root.string("dtype", "float64", choices=["float64", "float32"])]
    device_ = _device(root)
    chunk = root.number("chunk_size", 512, lo=1, integer=True)
    threads = root.number("threads", 1, lo=1, integer=True)  # an explicit null keeps torch's choice
    shared_gain = root.boolean("shared_gain", False)

    conventions = root.string("conventions", "realistic", choices=list(PRESETS))
    preset = PRESETS[conventions]
    truth_start = _truth_start(root.section("initial"), preset)
    traj = _trajectory(root.section("trajectory"), base, hashes)
    output_rate = _dividing_rate(root, "output_rate", 1.0, traj.freq)
    gnss = _gnss(root.section("gnss"), traj)
    inst, selected, axis, unit = _instances(root.section("instances"))
    truth = _truth(root.section("truth"), base, traj, inst, hashes, truth_start)
    calib = _calibration(root.section("calibration"), base, traj, truth, seed_, hashes)
    filters = _filters(root.section("filters"), calib, truth, float(traj.freq))
    outputs = _outputs(root.section("outputs"), filters)
    initial, sensor_p0 = _initial(root.section("initial"), preset)
    return Scenario(
        name=name, trajectory=traj, gnss=gnss, truth_models=[t[0] for t in truth], noise=[t[1] for t in truth],
        truth_text=[t[2] for t in truth], instances=inst, selected=selected, axis=axis, unit=unit,
        calibration=calib, filters=filters, initial=initial, sensor_p0=sensor_p0, truth_start=truth_start,
        conventions=conventions, n_runs=n_runs_, seed=seed_, output_rate=output_rate,
        device=device_, dtype=dtype, chunk_size=chunk, threads=threads, shared_gain=shared_gain, outputs=outputs,
        source=str(path), config=data,
        digest=_digest(data, hashes, random_generator(device_)),
        earlier_digests=tuple(_digest(data, hashes, g) for g in EARLIER_GENERATORS),
    )


def _truth_start(ini: Section, preset: dict) -> str:
    """`initial.truth`: how the truth's Gauss-Markov states start (stationary | zero), default the preset's."""
    return ini.string("truth", preset["truth"], choices=list(TRUTH_STARTS))


def _initial(ini: Section, preset: dict):
    """(InitialError, filter sensor rule) of the `initial` section, defaults from the conventions preset."""
    from .ekf import InitialError

    ini.check_keys(["position", "velocity", "attitude", "sensors", "truth"])
    initial = InitialError(**{k: ini.number(k, preset[k], lo=0) for k in ("position", "velocity", "attitude")})
    return initial, check_sensor_rule(ini.get("sensors", preset["sensors"]), ini._loc("sensors"))


def default_out(sc: Scenario) -> pathlib.Path:
    return pathlib.Path("torchins-out") / _slug(sc.name)


def run_scenario(config, out=None, n_runs=None, seed=None, device=None, progress=True, overrides=(),
                 instances=None, executor=None, overwrite=False, force=False) -> str:
    """Validate, run every cell not yet in `out` (default torchins-out/<name>), write the report; return its
    summary text. See `torchins.study.run_study` for the output folder, `executor` and `force`."""
    from .sizing import allow_large
    from .study import raise_failures, report, run_study

    with allow_large(force):
        sc = load_scenario(config, n_runs=n_runs, seed=seed, device=device, overrides=overrides, instances=instances)
    out = pathlib.Path(out) if out is not None else default_out(sc)
    problem = output_problem(out)
    if problem:
        raise TorchinsError(f"{out}: expected {problem}")
    summary = run_study(sc, out, executor=executor, progress=progress, overwrite=overwrite, force=force)
    text = report(out)
    if progress:
        import sys

        sys.stderr.write(f"wrote {out}/: report.md, report.html, figures (*.png), cells/ ({summary.ran} cells run now, "
                         f"{summary.skipped} found finished)\n")
    raise_failures(summary)
    return text
