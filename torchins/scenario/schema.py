"""The schema of scenario files: one frozen dataclass per YAML section, read from the file's data and checked
with messages naming the file, the key and what was expected (every key is documented in
`torchins.scenario.reference`, rendered as docs/scenario_reference.md).

What needs the objects the file points at (the trajectory's IMU rate and time span, a recording's length and
rate, model strings, which are read at the IMU rate) is checked where those objects are built
(`torchins.scenario.build`); each section that leaves such checks keeps `at`, the `Section` it was read from,
so that those errors name the key as well.
"""
from __future__ import annotations

__all__ = ["AIDING_EXAMPLE", "DTYPES", "GENERATORS", "GNSS_KEYS", "GnssSection", "InitialSection", "InstancesSection",
           "Settings", "TOP_KEYS", "TrajectorySection", "TruthSection", "device_problem", "dividing_rate"]

import dataclasses
import math
import pathlib
import re

import numpy as np
import torch

from .. import trajectory_csv
from ..config import Section
from ..conventions import PRESETS, TRUTH_STARTS, check_sensor_rule
from ..datafiles import data_file
from ..errors import describe
from ..paths import component_problem
from ..rng import check_seed
from ..sizing import check_trajectory
from .specs import slug_of

GENERATORS = ("figure_eight", "fixed_wing_survey", "car_drive", "static")
TOP_KEYS = ("name", "conventions", "trajectory", "gnss", "instances", "truth", "calibration", "filters", "initial",
            "n_runs", "seed", "output_rate", "outputs", "device", "dtype", "chunk_size", "threads", "shared_gain",
            "aiding")
GNSS_KEYS = ("rate", "sigma_h", "sigma_v", "velocity", "sigma_vel", "baro", "outages")
DTYPES = {"float64": torch.float64, "float32": torch.float32}
AIDING_EXAMPLE = "{nhc: {...}, odometer: {...}, heading: {...}, zupt: {...}}"


def _frozen(cls):
    return dataclasses.dataclass(frozen=True)(cls)


# ------------------------------------------------------------------------------------------------ top level
@_frozen
class Settings:
    """The top-level keys: name (of the output folder), n_runs, seed, dtype, device (one that exists here),
    chunk_size (replicates per batch), threads (None: torch's choice), shared_gain, conventions (a preset of
    `torchins.conventions`), output_rate (Hz; checked against the IMU rate by the build), aiding (the
    attitude-dependent aiding section, passed on as given, or None)."""

    name: str
    n_runs: int
    seed: int
    dtype: torch.dtype
    device: str
    chunk_size: int
    threads: int | None
    shared_gain: bool
    conventions: str
    output_rate: float
    aiding: dict | None
    at: Section = dataclasses.field(repr=False, compare=False)

    @classmethod
    def read(cls, root: Section, path: pathlib.Path) -> "Settings":
        root.check_keys(TOP_KEYS, required=["truth"])
        name = root.string("name", path.stem)
        if not name.strip():
            raise root.error("name", f"got {name!r}: expected a non-empty name (it names the output folder)")
        if component_problem(slug_of(name)):  # `..` would name the folder above torchins-out
            raise root.error("name", f"got {name!r}: expected {component_problem(slug_of(name))}")
        n_runs = root.number("n_runs", 200, lo=1, integer=True)
        seed = check_seed(root.number("seed", 0, lo=0, integer=True), f"{path}: seed")
        dtype = DTYPES[root.string("dtype", "float64", choices=list(DTYPES))]
        device = root.string("device", "cpu")
        problem = device_problem(device)
        if problem is not None:
            raise root.error("device", problem)
        chunk = root.number("chunk_size", 512, lo=1, integer=True)
        threads = root.number("threads", 1, lo=1, integer=True)  # an explicit null keeps torch's choice
        shared_gain = root.boolean("shared_gain", False)
        conventions = root.string("conventions", "realistic", choices=list(PRESETS))
        aiding = root.get("aiding")
        if aiding is not None and not isinstance(aiding, dict):
            raise root.error("aiding", f"got {describe(aiding)}: expected a mapping {AIDING_EXAMPLE}")
        return cls(name=name, n_runs=n_runs, seed=seed, dtype=dtype, device=device, chunk_size=chunk,
                   threads=threads, shared_gain=shared_gain, conventions=conventions,
                   output_rate=root.number("output_rate", 1.0, lo=0, lo_open=True), aiding=aiding, at=root)


def device_problem(device: str) -> str | None:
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


def dividing_rate(sec: Section, key: str, rate: float, freq: float) -> float:
    """`rate` (Hz, read from `sec[key]`), checked to be a rate at which every (freq / rate)-th IMU sample is an
    epoch: at most `freq`, and `freq / rate` an integer."""
    ratio = freq / rate
    if rate > freq:
        raise sec.error(key, f"got {rate:g}: expected at most the IMU rate {freq:g} Hz")
    if abs(ratio - round(ratio)) > 1e-9 * ratio:
        raise sec.error(key, f"got {rate:g}: expected a rate dividing the IMU rate {freq:g} Hz (IMU rate / rate "
                             f"= {ratio:.6g} is not an integer)")
    return rate


# ------------------------------------------------------------------------------------------------ trajectory
@_frozen
class TrajectorySection:
    """A built-in generator (`generator`, duration s, freq Hz) or a recorded flight: `path` (the CSV file,
    named by `key` "file" or "data"), smooth (bool or {cutoff, attitude_cutoff} Hz), start and duration (s, None:
    to the end), freq (Hz to resample to, or None), csv_options (`torchins.trajectory_csv.read_trajectory_csv`
    keyword arguments)."""

    generator: str | None
    duration: float | None
    freq: float | None
    key: str | None = None
    path: pathlib.Path | None = None
    smooth: bool | dict = True
    start: float = 0.0
    csv_options: dict = dataclasses.field(default_factory=dict)
    at: Section = dataclasses.field(default=None, repr=False, compare=False)

    @classmethod
    def read(cls, sec: Section, base: pathlib.Path, hashes: dict) -> "TrajectorySection":
        if "file" not in sec and "data" not in sec:
            sec.check_keys(["generator", "duration", "freq"])
            name = sec.string("generator", "figure_eight", choices=GENERATORS)
            duration = sec.number("duration", 120.0, lo=1.0)
            freq = sec.number("freq", 100.0, lo=1.0)
            check_trajectory(duration * freq, sec.where + ": trajectory")
            return cls(generator=name, duration=duration, freq=freq, at=sec)
        sec.check_keys(["file", "data", "smooth", "start", "duration", "freq", "angles", "origin", "resample"])
        if "file" in sec and "data" in sec:
            raise sec.error("data", "give either `file` (a CSV path) or `data` (a data-set name), not both")
        key = "file" if "file" in sec else "data"
        path = data_file(sec, key, base, "trajectories", ".csv", hashes)
        smooth = sec.get("smooth", True)
        if isinstance(smooth, dict):
            s = sec.section("smooth")
            s.check_keys(["cutoff", "attitude_cutoff"])
            smooth = {k: s.get(k) for k in ("cutoff", "attitude_cutoff") if k in s}
        elif not isinstance(smooth, bool):
            raise sec.error("smooth", f"got {describe(smooth)}: expected true, false or "
                                      "{cutoff: [north, east, down], attitude_cutoff: f} in Hz")
        return cls(generator=None, key=key, path=path, smooth=smooth, start=sec.number("start", 0.0, lo=0.0),
                   duration=sec.number("duration", math.inf, lo=0.0, lo_open=True) if "duration" in sec else None,
                   freq=sec.number("freq", None, lo=0.0, lo_open=True) if "freq" in sec else None,
                   csv_options=trajectory_csv.options(sec), at=sec)


# ------------------------------------------------------------------------------------------------ gnss
@_frozen
class GnssSection:
    """The `gnss` keys as given, outage times as floats (`torchins.aiding.GNSS` checks the values, and its fix
    plan checks them against the trajectory in the build)."""

    fields: dict
    at: Section = dataclasses.field(repr=False, compare=False)

    @classmethod
    def read(cls, g: Section) -> "GnssSection":
        g.check_keys(GNSS_KEYS)
        fields = {k: g.get(k) for k in GNSS_KEYS if k in g}
        # YAML reads 8 as an int: windows in s, as every other time of the file is read
        fields["outages"] = _floats(fields.get("outages") or ())
        return cls(fields=fields, at=g)


def _floats(v):
    """`v` with its integers, in nested lists, as floats (anything else as it is)."""
    if isinstance(v, list):
        return [_floats(x) for x in v]
    return float(v) if isinstance(v, int) and not isinstance(v, bool) else v


# ------------------------------------------------------------------------------------------------ instances
def _values(sec: Section, key: str) -> list:
    """A parameter's values: a list of numbers (floats), a list of strings (names such as sensors, kept as they
    are) or a range of numbers."""
    v = sec.get(key)
    if isinstance(v, list):
        if v and all(isinstance(x, str) for x in v):
            empty = [k for k, x in enumerate(v) if not x.strip()]
            if empty:
                raise sec.error(key, f"value {empty[0]} is an empty string: expected a non-empty name such as "
                                     "kvh1750")
            return list(v)
        if v and any(isinstance(x, str) for x in v):
            raise sec.error(key, f"got {describe(v)}: expected all numbers or all strings, not a mix")
        if not v or not all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in v):
            raise sec.error(key, f"got {describe(v)}: expected a non-empty list of numbers or of strings")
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
    raise sec.error(key, f"got {describe(v)}: expected a list of numbers, a list of strings or "
                         "{logspace: [lo, hi], count: n}")


@_frozen
class InstancesSection:
    """instances: per instance, its parameter values ([{}] without a sweep); selected: indices to run;
    axis: the parameter labelling the figures (None without a sweep); unit: its unit."""

    instances: list
    selected: list
    axis: str | None
    unit: str

    @classmethod
    def read(cls, sec: Section) -> "InstancesSection":
        if not sec.data:
            return cls([{}], [0], None, "")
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
        return cls(instances, _selected(sec, n), axis, unit)


def _selected(sec: Section, n: int) -> list[int]:
    """`instances.select`: all n instances, a count of them spread evenly, or a list of indices."""
    sel = sec.get("select")
    if sel is None:
        return list(range(n))
    if isinstance(sel, int) and not isinstance(sel, bool):
        if not 1 <= sel <= n:
            raise sec.error("select", f"got {sel}: expected a count in [1, {n}] or a list of indices")
        return sorted({int(round(x)) for x in np.linspace(0, n - 1, sel)})
    if isinstance(sel, list) and sel and all(isinstance(i, int) and not isinstance(i, bool) for i in sel):
        bad = [i for i in sel if not 0 <= i < n]
        if bad:
            raise sec.error("select", f"indices {bad} out of range: expected indices in [0, {n - 1}]")
        return sorted(set(sel))
    raise sec.error("select", f"got {describe(sel)}: expected a count or a list of instance indices")


# ------------------------------------------------------------------------------------------------ truth
@_frozen
class TruthSection:
    """The true IMU errors: `static` (real recordings for both sensors, `at["static"]`, with `remove_mean`), or
    a model string per sensor, a sensor given as {static: recording, remove_mean} being a recording
    (`recorded`, in order gyro, accel)."""

    static: bool
    remove_mean: bool
    recorded: tuple
    at: Section = dataclasses.field(repr=False, compare=False)

    @property
    def has_model(self) -> bool:
        """Whether the truth is a noise model (to sample calibration recordings from, or to filter with)."""
        return not self.static and not self.recorded

    @classmethod
    def read(cls, sec: Section) -> "TruthSection":
        if "static" in sec:
            sec.check_keys(["static", "remove_mean"])
            return cls(static=True, remove_mean=sec.boolean("remove_mean", True), recorded=(), at=sec)
        sec.check_keys(["gyro", "accel"], required=["gyro", "accel"])
        recorded = []
        for sensor in ("gyro", "accel"):
            if isinstance(sec.get(sensor), dict):
                s = sec.section(sensor)
                s.check_keys(["static", "remove_mean"], required=["static"])
                s.boolean("remove_mean", True)
                recorded.append(sensor)
        return cls(static=False, remove_mean=True, recorded=tuple(recorded), at=sec)


# ------------------------------------------------------------------------------------------------ initial
@_frozen
class InitialSection:
    """Sigmas of the initial navigation error (position m, velocity m/s, attitude rad), the filter's sensor-state
    rule (`torchins.conventions.check_sensor_rule`) and how the truth's Gauss-Markov states start; each
    defaults to the conventions preset's value."""

    position: float
    velocity: float
    attitude: float
    sensors: object
    truth: str

    @classmethod
    def read(cls, ini: Section, conventions: str) -> "InitialSection":
        preset = PRESETS[conventions]
        truth = ini.string("truth", preset["truth"], choices=list(TRUTH_STARTS))
        ini.check_keys(["position", "velocity", "attitude", "sensors", "truth"])
        sigmas = {k: ini.number(k, preset[k], lo=0) for k in ("position", "velocity", "attitude")}
        return cls(**sigmas, sensors=check_sensor_rule(ini.get("sensors", preset["sensors"]), ini._loc("sensors")),
                   truth=truth)
