"""The reference of scenario files: every key of every section, with its type or allowed values, default, unit
and meaning, in one table per section next to the schema that reads it (`torchins.scenario.schema`,
`torchins.scenario.schema_filters`, `torchins.recordings`, `torchins.trajectory_csv`).

`reference_markdown()` renders the tables as the Markdown page docs/scenario_reference.md (`torchins reference`
writes it); the tests regenerate that page and compare, and check that the keys of each table are exactly those
the validation accepts, so the page cannot drift from the schema. Allowed values are taken from the constants the
validation checks against wherever there is one.
"""
from __future__ import annotations

__all__ = ["AIDING", "AIDING_KINDS", "AVLR", "AVLR_REGIONS", "CALIBRATION", "FILTERS", "FILTER_MODEL", "GMWM", "GNSS",
           "INITIAL", "INSTANCES", "INSTANCE_RANGE", "Key", "OUTPUTS", "RECORDING", "REFERENCE_FILE", "TABLES", "TOP",
           "TRAJECTORY_GENERATOR", "TRAJECTORY_RECORDED", "TRAJECTORY_SMOOTH", "TRUTH_MODEL", "TRUTH_SENSOR",
           "TRUTH_STATIC", "Table", "VARIANT", "WINDOWS", "documented_keys", "reference_markdown"]

import dataclasses

import yaml

from .. import recordings, trajectory_csv
from ..aiding import GNSS as GNSS_MODEL
from ..aiding import config as aiding_config
from ..conventions import PRESETS, SENSOR_RULES, TRUTH_STARTS
from . import schema, schema_filters, templates
from .specs import METHODS

REFERENCE_FILE = "docs/scenario_reference.md"
"""Where the rendered reference lives in the repository."""


@dataclasses.dataclass(frozen=True)
class Key:
    """One key of a section: `kind` its type or allowed values, `default` what leaving it out means, `unit`
    its physical unit ("" if none), `meaning` what it does."""

    name: str
    kind: str
    default: str
    unit: str
    meaning: str


@dataclasses.dataclass(frozen=True)
class Table:
    """The keys of one section. `path`: the section's key path in the file ("" for the top level; `<name>`
    stands for a key the user chooses, `<sensor>` for gyro or accel); `title`: a heading where one path has
    several forms; `reader`: the class or function that reads it; `reserved`: kept as given, not checked."""

    path: str
    title: str
    reader: object
    intro: str
    keys: tuple
    reserved: bool = False

    @property
    def names(self) -> tuple:
        return tuple(k.name for k in self.keys)


def _alt(values) -> str:
    return " \\| ".join(f"`{v}`" for v in values)


_SECTION = "section"
_REC = "recording: a data-set name, a path (`.npz`, `.csv`, `.npy`, `.mat`, relative to the file) or a [recording](#recording) mapping"

TOP = Table("", "", schema.Settings, "The top-level keys. Every key but `truth` has a default.", (
    Key("name", "string", "the file's name", "", "names the study and its output folder `torchins-out/<name>`"),
    Key("conventions", _alt(PRESETS), "`realistic`", "",
        "initial-condition preset (`torchins.conventions`): the defaults of [`initial`](#initial)"),
    Key("trajectory", _SECTION, "`{generator: figure_eight}`", "", "the reference trajectory: [built-in generator]"
        "(#trajectory-built-in-generator) or [recorded flight](#trajectory-recorded-flight)"),
    Key("gnss", _SECTION, "every key's default", "", "GNSS fixes and outages: [`gnss`](#gnss)"),
    Key("instances", _SECTION, "none: one instance", "", "a sweep of true models: [`instances`](#instances)"),
    Key("truth", _SECTION, "required", "", "the true IMU errors: [model strings](#truth-noise-models) or "
        "[real recordings](#truth-real-recordings)"),
    Key("calibration", _SECTION, "none", "", "filters fitted to a static recording: [`calibration`](#calibration)"),
    Key("filters", _SECTION, "none", "", "more named filter models: [`filters`](#filters); at least one filter "
        "here or in `calibration.methods`"),
    Key("initial", _SECTION, "the preset's values", "", "initial errors and covariances: [`initial`](#initial)"),
    Key("n_runs", "integer >= 1", "200", "", "Monte-Carlo runs (replicates) per cell"),
    Key("seed", "integer >= 0", "0", "", "seed of every random stream (replicate i's noise depends on (seed, i) only)"),
    Key("output_rate", "number > 0", "1", "Hz", "rate of the stored output epochs; must divide the IMU rate"),
    Key("outputs", _SECTION, "every key's default", "", "what the report compares: [`outputs`](#outputs)"),
    Key("device", "`cpu` \\| `cuda` \\| `cuda:N` \\| `mps`", "`cpu`", "", "where the filters run; must exist on "
        "this machine"),
    Key("dtype", _alt(schema.DTYPES), "`float64`", "", "floating-point type of the computations"),
    Key("chunk_size", "integer >= 1", "512", "", "replicates per batch (memory only: results do not depend on it)"),
    Key("threads", "integer >= 1 or `null`", "1", "", "intra-op torch threads per batch (`null`: torch's choice)"),
    Key("shared_gain", "boolean", "`false`", "", "covariance-analysis mode (`torchins.monte_carlo`): one reference "
        "covariance and gain per step for all runs; much faster"),
    Key("aiding", "mapping", "none", "", "aiding sources besides GNSS (NHC, odometer, heading, ZUPT): "
        "[`aiding`](#aiding)"),
))

TRAJECTORY_GENERATOR = Table(
    "trajectory", "built-in generator", schema.TrajectorySection,
    "A trajectory generated by torchins (`torchins.trajectory`); used when neither `file` nor `data` is given.", (
        Key("generator", _alt(schema.GENERATORS), "`figure_eight`", "", "which generator"),
        Key("duration", "number >= 1", "120", "s", "length of the flight"),
        Key("freq", "number >= 1", "100", "Hz", "IMU rate (the filter's step)"),
    ))

TRAJECTORY_RECORDED = Table(
    "trajectory", "recorded flight", schema.TrajectorySection,
    "A reference trajectory from a CSV file (`torchins.trajectory_csv`): columns `t,north,east,down` (m, local "
    "NED) or `t,lat,lon,height` (WGS-84, height in m above the ellipsoid), and `roll,pitch,yaw` (ZYX Euler) or "
    "`qw,qx,qy,qz`. Give exactly one of `file` and `data`.", (
        Key("file", "path", "-", "", "the CSV file, relative to the scenario file"),
        Key("data", "data-set name", "-", "", "a CSV of the data folder's `trajectories/` (e.g. `uav_flight_600s`)"),
        Key("smooth", "`true` \\| `false` \\| [mapping](#trajectorysmooth)", "`true`", "",
            "smooth the flight before differentiating it into IMU readings (real trajectories are jittery)"),
        Key("start", "number >= 0", "0", "s", "where the flight starts, after the file's first sample"),
        Key("duration", "number > 0", "to the end", "s", "how much of the flight to use from `start`"),
        Key("freq", "number > 0", "the file's rate", "Hz", "resample the flight to this IMU rate"),
        Key("angles", _alt(trajectory_csv.ANGLE_UNITS), "`rad` (refused if evidently degrees)", "",
            "unit of latitude, longitude and Euler angles"),
        Key("origin", "`[lat, lon, height]`", "the first sample", "`angles`, m",
            "origin of the local NED frame of a geodetic file"),
        Key("resample", "`true` \\| number > 0 \\| `false`", "`false`: irregular time stamps are refused", "Hz",
            "interpolate irregular time stamps onto a regular grid (`true`: at the mean rate)"),
    ))

TRAJECTORY_SMOOTH = Table(
    "trajectory.smooth", "", schema.TrajectorySection, "Cut-off frequencies of the smoothing (`Trajectory.smooth`"
    "); `null` leaves a channel as it is.", (
        Key("cutoff", "number or `[north, east, down]`", "`[5, 5, 2]`", "Hz", "position smoothing cut-off"),
        Key("attitude_cutoff", "number or `null`", "10", "Hz", "attitude smoothing cut-off"),
    ))


def _gnss(name: str) -> str:
    """The default of a gnss key: that of `torchins.aiding.GNSS`, which the section is passed to, as YAML."""
    v = next(f.default for f in dataclasses.fields(GNSS_MODEL) if f.name == name)
    return f"`{yaml.safe_dump(list(v) if isinstance(v, tuple) else v, default_flow_style=True).splitlines()[0]}`"


GNSS = Table("gnss", "", schema.GnssSection, "GNSS fixes (`torchins.aiding.GNSS`, which checks the values).", (
    Key("rate", "number > 0", _gnss("rate"), "Hz", "fix rate; must divide the IMU rate"),
    Key("sigma_h", "number > 0", _gnss("sigma_h"), "m", "standard deviation of the north and east position noise"),
    Key("sigma_v", "number > 0", _gnss("sigma_v"), "m", "standard deviation of the down position noise"),
    Key("velocity", "boolean", _gnss("velocity"), "", "also measure the NED velocity"),
    Key("sigma_vel", "number > 0", _gnss("sigma_vel"), "m/s", "standard deviation of the velocity noise"),
    Key("baro", "number > 0 or `null`", _gnss("baro") + ": no barometer", "m",
        "standard deviation of a barometric altitude measured at every fix epoch, outages included"),
    Key("outages", "list of `[t_start, t_end)`", _gnss("outages"), "s", "windows without GNSS fixes (no overlaps)"),
))

INSTANCES = Table(
    "instances", "", schema.InstancesSection, "A sweep: one true model per instance, the truth's model strings "
    "reading the parameters as `{name}` placeholders (a number as its value, a string as written, e.g. "
    "`gyro: \"sensor:{gyro_imu}\"`); every (instance, filter) pair is one cell of the study.", (
        Key("parameters", "mapping `<name>: values`", "required", "", "the swept parameters, each a list of numbers, "
            "a list of non-empty strings (names, e.g. built-in sensors; not mixed with numbers) or a "
            "[range](#instancesparametersname); lists zip together (equal lengths)"),
        Key("axis", "a parameter name", "the first parameter", "", "parameter labelling the report, its tables, "
            "summary.csv and figures (a string parameter: a categorical axis in instance order)"),
        Key("unit", "string", "`\"\"`", "", "unit of `axis` in the figures"),
        Key("select", "integer or list of indices", "`null`: all", "",
            "run only these instance indices, or a count of them spread evenly"),
    ))

INSTANCE_RANGE = Table(
    "instances.parameters.<name>", "", schema.InstancesSection, "A parameter's values as a range; give exactly "
    "one of `logspace` and `linspace`.", (
        Key("logspace", "`[lo, hi]`", "-", "decades", "`count` values from 10^lo to 10^hi, evenly in log"),
        Key("linspace", "`[lo, hi]`", "-", "", "`count` values from lo to hi, evenly"),
        Key("count", "integer >= 1", "required", "", "number of values"),
    ))

_MODEL = ("model string (`torchins.processes`, discrete per sample at the IMU rate, e.g. `WN(sigma2=1e-12) + "
          "GM(tau_c={tau_c}, variance=5e-8)`), `sensor:<name>` (a built-in sensor model, `torchins.sensors`)")

TRUTH_MODEL = Table("truth", "noise models", schema.TruthSection, "The true IMU errors as noise models.", (
    Key("gyro", f"{_MODEL} or a [recorded sensor](#truthsensor)", "required", "rad/s",
        "the gyroscope errors"),
    Key("accel", f"{_MODEL} or a [recorded sensor](#truthsensor)", "required", "m/s^2",
        "the accelerometer errors"),
))

TRUTH_STATIC = Table("truth", "real recordings", schema.TruthSection,
                     "The true IMU errors read from real static recordings, both sensors.", (
    Key("static", f"{_REC}, or a list of them", "required", "", "the recordings; each run draws its noise from one of them"),
    Key("remove_mean", "boolean", "`true`", "", "remove each channel's mean (the turn-on bias) first"),
))

TRUTH_SENSOR = Table("truth.<sensor>", "", schema.TruthSection,
                     "One sensor's true errors read from a real static recording, the other given as a model.", (
    Key("static", _REC, "required", "", "the recording of that sensor"),
    Key("remove_mean", "boolean", "`true`", "", "remove each channel's mean first"),
))

RECORDING = Table(
    "recording", "", recordings.from_config, "A static recording given as a mapping wherever a recording is "
    "accepted (`truth.static`, `calibration.static`, ...); give exactly one of `file` and `data`. Samples are "
    "converted to SI units (`torchins.recordings`).", (
        Key("file", "path", "-", "", "`.csv`, `.npz`, `.npy` or `.mat` file, relative to the scenario file"),
        Key("data", "data-set name", "-", "", "a recording of the data folder's `static/` (e.g. `adis16405_imu1`)"),
        Key("columns", "mapping `<sensor>: [col, col, col]`", "columns grouped by their prefix before `_`", "",
            "the CSV columns (or array names) of each sensor"),
        Key("units", f"mapping: gyro {_alt(recordings.RATE_UNITS)}; accel {_alt(recordings.ACCEL_UNITS)}",
            "SI: `rad/s`, `m/s^2`", "", "unit of each sensor's samples"),
        Key("time_column", "string", "`t` or `time`", "", "the time-stamp column"),
        Key("time_unit", _alt(recordings.TIME_UNITS), "`s` (ms if the rate would be below 1 Hz)", "",
            "unit of the time stamps"),
        Key("freq", "number > 0", "from the time stamps or the file", "Hz", "sampling rate; samples taken as regular"),
    ))

CALIBRATION = Table(
    "calibration", "", schema_filters.CalibrationSection, "Filters fitted by stochastic calibration (GMWM, "
    "AVLR) of a static recording: a synthetic one sampled from the true model, or a real one.", (
        Key("methods", f"{_alt(METHODS)} \\| `both`, a list of them, or [variants](#calibrationmethods)",
            "required", "", "the calibrated filters, named `GMWM` and `AVLR` (variants: their own `name`)"),
        Key("duration", "number > 0", "required without `static`; with it: the whole recording / `repeats`",
            "s", "length of each synthetic recording, or of each part of a real one, kept from its start"),
        Key("static", _REC, "none: synthetic recordings sampled from the truth", "", "a real calibration recording"),
        Key("gmwm", "[mapping](#calibrationgmwm)", "required when `gmwm` is a method", "", "GMWM settings"),
        Key("avlr", "[mapping](#calibrationavlr)", "`{gyro: auto, accel: auto}`", "", "AVLR settings"),
        Key("seed", "integer >= 0", "the top-level `seed`", "", "seed of the recordings and of the GMWM starts"),
        Key("max_tau_c", "number > 0 \\| `recording` \\| `null`", "`null`: the fits as they are", "s",
            "bound on fitted AR1 correlation times (`recording`: the recording's length)"),
        Key("repeats", "integer >= 1", "1", "", "independent calibration recordings per instance (K draws)"),
    ))

VARIANT = Table(
    "calibration.methods[]", "", schema_filters.CalibrationSection, "A method given as a mapping: its own filter name "
    "and settings replacing those of the method's section, e.g. `{method: avlr, name: AVLR-long, rule: long}`; "
    "other keys are those of [`calibration.gmwm`](#calibrationgmwm) or [`calibration.avlr`](#calibrationavlr).", (
        Key("method", _alt(METHODS), "required", "", "the calibration method"),
        Key("name", "string", "`GMWM` or `AVLR`", "", "the filter's name (distinct from every other filter's)"),
    ))

GMWM = Table("calibration.gmwm", "", schema_filters.CalibrationSection, "Generalized method of wavelet moments.", (
    Key("gyro", "model structure, e.g. `WN + AR1`", "required", "", "the model fitted to each gyro axis"),
    Key("accel", "model structure, e.g. `WN`", "required", "", "the model fitted to each accelerometer axis"),
    Key("n_starts", "integer >= 1", "200", "", "random starts of the optimiser"),
    Key("weights", "`ci` \\| `diag`", "`ci`", "", "weighting of the wavelet-variance misfit"),
    Key("robust", "boolean", "`false`", "", "fit the robust (Tukey biweight) wavelet variance"),
))

AVLR = Table("calibration.avlr", "", schema_filters.CalibrationSection, "Allan-variance linear regression.", (
    Key("gyro", "`auto` or [regions](#calibrationavlrsensor)", "`auto`", "",
        "the gyro's fit: white noise and random walk regions found automatically, or given"),
    Key("accel", "`auto` or [regions](#calibrationavlrsensor)", "`auto`", "", "the accelerometer's fit"),
    Key("rule", _alt(schema_filters.AVLR_RULES), "`short`", "",
        "`auto`'s white-noise line: the shortest or the longest -1/2 slope region"),
    Key("turn_on_bias", "boolean", "`false`", "", "add RC(recording variance - WN): a turn-on bias state"),
))

AVLR_REGIONS = Table("calibration.avlr.<sensor>", "", schema_filters.CalibrationSection,
                     "Allan-variance regions fitted by AVLR, each `[tau_min, tau_max]`, 0 < min <= max; at least "
                     "one.", (
    Key("wn", "`[tau_min, tau_max]`", "-", "s", "white noise (slope -1/2 of the Allan deviation)"),
    Key("rw", "`[tau_min, tau_max]`", "-", "s", "random walk (slope +1/2)"),
    Key("qn", "`[tau_min, tau_max]`", "-", "s", "quantization noise (slope -1)"),
    Key("dr", "`[tau_min, tau_max]`", "-", "s", "drift (slope +1)"),
    Key("bi", "`[tau_min, tau_max]`", "-", "s", "bias instability (flat)"),
))

FILTERS = Table("filters", "", schema_filters.FiltersSection, "Named filter models besides the calibrated "
                "ones; names must give distinct result file names.", (
    Key("<name>", "`truth` or [`{gyro: model, accel: model}`](#filtersname)", "-", "",
        "a filter using the true model (needs a noise-model truth) or the models given"),
))

FILTER_MODEL = Table("filters.<name>", "", templates.parse_imu_model, "A filter's sensor models.", (
    Key("gyro", _MODEL, "required", "rad/s", "the gyro model the filter assumes"),
    Key("accel", _MODEL, "required", "m/s^2", "the accelerometer model the filter assumes"),
))

INITIAL = Table("initial", "", schema.InitialSection, "Initial conditions; each key defaults to the value of "
                "the `conventions` preset (" + "; ".join(
                    f"{p}: " + ", ".join(f"{k} {v}" for k, v in PRESETS[p].items()) for p in PRESETS) + ").", (
    Key("position", "number >= 0", "the preset's", "m", "sigma of the initial position error (0: the filter "
        "starts at the true position with zero variance)"),
    Key("velocity", "number >= 0", "the preset's", "m/s", "sigma of the initial velocity error"),
    Key("attitude", "number >= 0", "the preset's", "rad", "sigma of the initial attitude error"),
    Key("sensors", f"{_alt(SENSOR_RULES)} or `{{gyro: ..., accel: ...}}`, each a rule or `{{AR1: rule, RW: "
        "variance, ...}}`", "the preset's", "unit^2",
        "the filter's initial sensor-state variances: the stationary law, zero, or given"),
    Key("truth", _alt(TRUTH_STARTS), "the preset's", "", "how the truth's Gauss-Markov states start: drawn from "
        "their stationary law, or at zero"),
))

OUTPUTS = Table("outputs", "", schema_filters.OutputsSection, "What the report compares and how.", (
    Key("compare", "`[A, B]` or a list of such pairs", "every calibrated filter vs GMWM, else the first two "
        "filters", "", "relative errors A / B in the report"),
    Key("reference", "a filter's name", "none", "", "compare every other filter with this one (instead of "
        "`compare`)"),
    Key("level", "number in (0, 1)", "0.7", "", "coverage level"),
    Key("alpha", "number in (0, 1)", "0.05", "", "NEES bounds at level 1 - alpha"),
    Key("runs", "boolean", "`false`", "", "also keep every cell's full Monte-Carlo result (large)"),
    Key("windows", "[mapping](#outputswindows)", "`{converge: 60, after: 60}`", "s", "the summary windows"),
))

WINDOWS = Table("outputs.windows", "", schema_filters.OutputsSection, "Summary windows: `before` (from "
                "`converge` s after the start to the first outage), `outage`, and `after` each outage.", (
    Key("converge", "number >= 0", "60", "s", "time left to the filter to converge before `before` starts"),
    Key("after", "number > 0", "60", "s", "length of the `after` window following each outage"),
))

_AID_MEANING = {
    "sigma": ("m/s", "standard deviation of the measurement noise"),
    "nhc.sigma": ("m/s", "sets both sigma_lateral and sigma_vertical"),
    "heading.sigma": ("rad", "standard deviation of the heading fix"),
    "sigma_lateral": ("m/s", "standard deviation of the lateral body velocity (side slip)"),
    "sigma_vertical": ("m/s", "standard deviation of the vertical body velocity"),
    "min_speed": ("m/s", "apply only where the reference speed exceeds this (`null`: at every epoch)"),
    "sigma_deg": ("deg", "standard deviation of the heading fix, in degrees (instead of `sigma`)"),
    "speed_threshold": ("m/s", "reference speed below which the vehicle counts as stopped"),
    "rate": ("Hz", "updates per s; must divide the IMU rate"),
    "outages": ("s", "windows `[t_start, t_end]` without updates"),
    "name": ("", "key of its noise streams (distinct among sources of one kind, given as a list)"),
}
_AID_TITLE = {"nhc": "non-holonomic constraints: zero lateral and vertical body velocity",
              "odometer": "forward body speed from a wheel odometer", "heading": "heading (yaw) fixes",
              "zupt": "zero-velocity updates at stops"}


def _aid_default(cls, key: str) -> str:
    """The default of an aiding key: the field of its class (`heading.sigma`'s in rad), as YAML."""
    fields = {f.name: f.default for f in dataclasses.fields(cls)}
    if key not in fields:  # an alias of another field (sigma of nhc, sigma_deg of heading)
        return "-"
    v = fields[key]
    return f"`{yaml.safe_dump(list(v) if isinstance(v, tuple) else v, default_flow_style=True).splitlines()[0]}`"


AIDING = Table("aiding", "", aiding_config.aiding_from_config, "Aiding sources applied after the GNSS fixes "
               "(`torchins.aiding.config`); each kind is a mapping, or a list of them (each with its own `name`).",
               tuple(Key(k, f"[mapping](#aiding{k}) or a list of them", "none: off", "", _AID_TITLE[k])
                     for k in aiding_config.KINDS))
AIDING_KINDS = tuple(
    Table(f"aiding.{kind}", "", cls, f"{_AID_TITLE[kind].capitalize()}.",
          tuple(Key(k, "string" if k == "name" else ("list of `[t_start, t_end]`" if k == "outages" else
                                                     "number > 0" + (" or `null`" if k == "min_speed" else "")),
                    _aid_default(cls, k), *_AID_MEANING.get(f"{kind}.{k}", _AID_MEANING[k])) for k in keys))
    for kind, (cls, keys) in aiding_config.KINDS.items())

TABLES = (TOP, TRAJECTORY_GENERATOR, TRAJECTORY_RECORDED, TRAJECTORY_SMOOTH, GNSS, INSTANCES, INSTANCE_RANGE,
          TRUTH_MODEL, TRUTH_STATIC, TRUTH_SENSOR, RECORDING, CALIBRATION, VARIANT, GMWM, AVLR, AVLR_REGIONS,
          FILTERS, FILTER_MODEL, INITIAL, OUTPUTS, WINDOWS, AIDING, *AIDING_KINDS)
"""Every section of a scenario file, in the order of the reference."""

_HEAD = """# Scenario file reference

A scenario (or study) file is one YAML file: `torchins run my.yaml`. Units are SI (s, m, rad) unless a row
says otherwise; model strings are discrete, per sample at the IMU rate (`torchins.processes`), and may write a
Gauss-Markov process in continuous form `GM(tau_c=100, variance=1e-8)` (correlation time in s, stationary
variance in unit^2). A `tuning` section is read only by `torchins tune` (`torchins.tuning.command`).

This page is generated from the schema (`torchins.scenario.reference`); regenerate it with
`torchins reference --out docs/scenario_reference.md`.
"""


def _heading(t: Table) -> str:
    name = f"`{t.path}`" if t.path else "Top level"
    return f"{name} ({t.title})" if t.title else name


def reference_markdown() -> str:
    """The scenario file reference as Markdown: one table per section (`TABLES`)."""
    out = [_HEAD]
    for t in TABLES:
        out.append(f"## {_heading(t)}\n")
        out.append(f"{t.intro} Read by `{t.reader.__module__}.{t.reader.__qualname__}`.\n")
        out.append("| key | type / allowed values | default | unit | meaning |")
        out.append("|---|---|---|---|---|")
        for k in t.keys:
            out.append(f"| `{k.name}` | {k.kind} | {k.default} | {k.unit} | {k.meaning} |")
        out.append("")
    return "\n".join(out)


def documented_keys(path: str) -> list[tuple]:
    """The key tuples documented for the section at `path` (several where one path has several forms)."""
    return [t.names for t in TABLES if t.path == path]
