"""Static IMU recordings from the files users have, checked before any work and converted to SI units.

    rec = read_recording("static.csv", units={"gyro": "deg/s", "accel": "g"})
    rec = read_recording("log.mat", columns={"gyro": "w", "accel": "f"}, freq=200)
    rec = read_recording("adis16405_imu1")          # a data set of the data folder (`torchins.data.data_dir`)

Formats: `.csv` with a header row (columns grouped into sensors by the prefix before '_', `gyro_x`, ..., or
mapped by `columns`; a `t`/`time` column gives the rate), `.npz` and MATLAB `.mat` (arrays `(N,)` or
`(N, k)`, samples along the first axis; a scalar `freq` or a `t`/`time` array gives the rate), `.npy` (one
array, the rate from `freq`), or a bare name: `<data folder>/static/<name>.npz`. MATLAB v7.3 files are HDF5:
read with h5py when it is installed, else refused with the advice to re-save them as v7.

Units (`units={sensor: unit}`): gyro in rad/s (default), deg/s, deg/h, rad/h; accel in m/s^2 (default), g, mg,
ug (g = 9.80665 m/s^2); time stamps in s (default), ms, us or ns. Everything returned is SI.

Checks, each a `TorchinsError` naming the file and the row, array or column: numeric real arrays (bool and
complex arrays refused, integers accepted), samples along the first axis, at most 2 dimensions, finite values,
equal lengths; time stamps strictly increasing and regular (every stamp within `JITTER_TOL` samples of the
grid `t_0 + k dt`, `dt = (t_{N-1} - t_0) / (N - 1)`, so a gap, a burst or jitter is refused with its rows;
pass `freq` to take the samples as regular at that rate instead); a rate from time stamps below 1 Hz is taken
for time stamps in ms unless `time_unit` is given; a 3-axis accelerometer whose mean norm is about 1 (or 1000)
while declared in m/s^2 is taken for one in g (or mg).
"""
from __future__ import annotations

__all__ = ["ACCEL_UNITS", "JITTER_TOL", "MIN_SAMPLES", "RATE_UNITS", "RECORDING_KEYS", "Recording", "SI_UNITS",
           "SUFFIXES", "TIME_UNITS", "add_cli_options", "check_times", "csv_lines", "from_config", "is_name",
           "options_from_cli", "read_recording", "resolve"]

import dataclasses
import math
import pathlib

import numpy as np

from .errors import TorchinsError, bad_input, one_of
from .files import read_npy, read_npz
from .imu import GRAVITY

_DEG = math.pi / 180.0
RATE_UNITS = {"rad/s": 1.0, "deg/s": _DEG, "deg/h": _DEG / 3600.0, "rad/h": 1.0 / 3600.0}
"""Angular-rate units: value in rad/s of one unit."""
ACCEL_UNITS = {"m/s^2": 1.0, "m/s2": 1.0, "g": GRAVITY, "mg": 1e-3 * GRAVITY, "ug": 1e-6 * GRAVITY}
"""Acceleration units: value in m/s^2 of one unit (g = `torchins.imu.GRAVITY`)."""
TIME_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9}
"""Time-stamp units: value in s of one unit."""
SI_UNITS = {"gyro": "rad/s", "accel": "m/s^2"}
JITTER_TOL = 0.25
"""Largest deviation of a time stamp from the regular grid, in sampling intervals."""
MIN_SAMPLES = 64
"""Fewest samples of a recording (a wavelet variance needs a few octaves of scales)."""
SUFFIXES = (".csv", ".npz", ".npy", ".mat")
_TIME_NAMES = ("t", "time")
_RATE_NAMES = ("freq", "fs", "rate")
_AXES = ("x", "y", "z")
_SHOWN = 5  # offending rows named in a message


@dataclasses.dataclass(frozen=True, eq=False)
class Recording:
    """A static recording in SI units.

    sensors: {name: samples (N, k) float64}, gyro in rad/s and accel in m/s^2 (other sensors as read, times
    their unit's factor); freq: Hz; name: file stem or data-set name; path; units: {sensor: unit read from}.
    """

    sensors: dict
    freq: float
    name: str
    path: pathlib.Path | None = None
    units: dict = dataclasses.field(default_factory=dict)

    def __len__(self) -> int:
        return next(iter(self.sensors.values())).shape[0]

    @property
    def duration(self) -> float:
        """Recording length N / freq, s."""
        return len(self) / self.freq

    def channel_names(self, sensor: str) -> list[str]:
        """"gyro x", "gyro y", "gyro z" for 3 axes, "gyro 0", ... for other counts, the sensor for one."""
        k = self.sensors[sensor].shape[1]
        if k == 1:
            return [sensor]
        return [f"{sensor} {_AXES[i]}" if k == 3 else f"{sensor} {i}" for i in range(k)]

    def to_static(self):
        """The `torchins.data.StaticRecording` (gyro and accel (N, 3) tensors) that studies take."""
        import torch

        from .data import StaticRecording

        where = str(self.path or self.name)
        for s in ("gyro", "accel"):
            if s not in self.sensors:
                raise bad_input(where, "sensors", sorted(self.sensors), f"a gyro and an accel sensor (missing {s})")
            if self.sensors[s].shape[1] != 3:
                raise bad_input(where, f"{s}.shape", self.sensors[s].shape, "(N, 3): three axes")
        return StaticRecording(torch.from_numpy(self.sensors["gyro"]), torch.from_numpy(self.sensors["accel"]),
                               self.freq, self.name, self.path)


# ------------------------------------------------------------------------------------------------ sources
def is_name(source) -> bool:
    """Whether `source` is a bare data-set name (no folder, no suffix) rather than a path."""
    text = str(source)
    return "/" not in text and "\\" not in text and pathlib.Path(text).suffix == "" and bool(text)


def resolve(source, where: str = "recording") -> pathlib.Path:
    """The file `source` names: an existing path, or `<data folder>/static/<name>.npz` for a bare name."""
    p = pathlib.Path(source).expanduser()
    if p.is_file():
        return p
    if p.is_dir():
        raise TorchinsError(f"{where}: {source}: is a folder: expected a recording file ({', '.join(SUFFIXES)}) or "
                            "the name of a data set")
    if not is_name(source):
        raise bad_input(where, "data", str(source), f"an existing {', '.join(SUFFIXES)} file or a data-set name")
    from .data import data_dir

    try:
        folder = data_dir() / "static"
    except TorchinsError as e:
        raise TorchinsError(f"{where}: {source!r} names a data set, but {e}") from None
    candidate = folder / f"{source}.npz"
    if candidate.is_file():
        return candidate
    known = sorted(q.stem for q in folder.glob("*.npz"))
    raise bad_input(where, "data", str(source), f"an existing file or a data set of {folder}: {one_of(known)}")


def _unit_factor(where: str, sensor: str, unit) -> float:
    table = RATE_UNITS if sensor == "gyro" else ACCEL_UNITS if sensor == "accel" else {**RATE_UNITS, **ACCEL_UNITS}
    if not isinstance(unit, str) or unit not in table:
        raise bad_input(where, f"units.{sensor}", unit, one_of(table))
    return table[unit]


def _samples(where: str, name: str, a: np.ndarray) -> np.ndarray:
    """A sensor array checked and as `(N, k)` float64."""
    a = np.asarray(a)
    if a.dtype.kind == "b":
        raise bad_input(where, f"{name}.dtype", str(a.dtype), "numeric samples (a boolean array is no recording)")
    if a.dtype.kind == "c":
        raise bad_input(where, f"{name}.dtype", str(a.dtype), "real samples (a complex array is no recording)")
    if a.dtype.kind not in "iuf":
        raise bad_input(where, f"{name}.dtype", str(a.dtype), "numeric samples")
    if a.ndim not in (1, 2):
        raise bad_input(where, f"{name}.shape", a.shape, "(N,) or (N, channels): at most 2 dimensions")
    a = a.reshape(a.shape[0], -1)
    if a.shape[0] < a.shape[1]:
        raise bad_input(where, f"{name}.shape", a.shape, "(N, channels) with the samples along the first axis "
                                                         "(transpose it)")
    a = np.ascontiguousarray(a, dtype=np.float64)
    bad = ~np.isfinite(a)
    if bad.any():
        i, j = (int(v) for v in np.argwhere(bad)[0])
        raise bad_input(where, f"{name}[{i}, {j}]", float(a[i, j]), "a finite number")
    return a


def _rows(idx, line0: int | None) -> str:
    """"rows 3, 4" (0-based sample indices), with their file lines when the source is a text file."""
    idx = [int(i) for i in idx]
    shown = ", ".join(map(str, idx[:_SHOWN])) + (f" and {len(idx) - _SHOWN} more" if len(idx) > _SHOWN else "")
    lines = f" (file lines {', '.join(str(i + line0) for i in idx[:_SHOWN])})" if line0 is not None else ""
    return f"row{'s' if len(idx) > 1 else ''} {shown}{lines}"


def check_times(t, where: str, line0: int | None = None, regular: bool = True, tol: float = JITTER_TOL,
                remedy: str = "give the rate (--freq, freq:) to take the samples as regular") -> float:
    """Check time stamps `t (N,)`: finite, strictly increasing and (with `regular`) on a regular grid within
    `tol` sampling intervals; return the sampling interval `(t_{N-1} - t_0) / (N - 1)` in the stamps' unit.
    `line0`: file line of row 0, to name the lines of offending rows; `remedy`: what the user can do about
    irregular stamps."""
    t = np.asarray(t, dtype=np.float64)
    bad = np.flatnonzero(~np.isfinite(t))
    if bad.size:
        raise bad_input(where, f"time at {_rows(bad, line0)}", float(t[bad[0]]), "finite time stamps")
    if t.size < 2:
        raise bad_input(where, "time stamps", t.size, "at least 2")
    steps = np.diff(t)
    back = np.flatnonzero(steps <= 0)
    if back.size:
        k = int(back[0])
        what = "repeats" if steps[k] == 0 else "goes back from"
        raise TorchinsError(f"{where}: time at {_rows(back + 1, line0)} not increasing (t[{k + 1}] = {float(t[k + 1])!r} "
                            f"{what} t[{k}] = {float(t[k])!r}; {back.size} such steps): expected strictly increasing "
                            "time stamps")
    dt = float(t[-1] - t[0]) / (t.size - 1)
    if regular:
        # a step off by more than 2 tol moves one of its ends off the grid by more than tol: the grid suffices
        off = np.abs(t - (t[0] + dt * np.arange(t.size))) / dt
        rows = np.flatnonzero(off > tol)
        if rows.size:
            raise TorchinsError(f"{where}: irregular time stamps at {_rows(rows, line0)}: up to "
                                f"{off.max():.3g} sampling intervals off the regular grid of dt = "
                                f"{dt:.6g} (steps from {steps.min():.6g} to {steps.max():.6g}): expected regular "
                                f"sampling within {tol:g} dt (a gap, a burst or jitter); {remedy}")
    return dt


def _rate(where: str, t, time_unit, line0, freq) -> float:
    """Rate in Hz from time stamps `t`, in `time_unit` (None: s, with a check for ms)."""
    if time_unit is not None and time_unit not in TIME_UNITS:
        raise bad_input(where, "time unit", time_unit, one_of(TIME_UNITS))
    dt = check_times(t, where, line0, regular=freq is None)
    rate = 1.0 / (dt * TIME_UNITS[time_unit or "s"])
    if time_unit is None and freq is None and rate < 1.0:
        raise TorchinsError(f"{where}: time stamps step by {dt:.6g}, a rate of {rate:.3g} Hz if they are in s: "
                            f"time stamps in ms? expected the time unit given (--time-unit ms, time_unit: ms) or "
                            "the rate (--freq)")
    return rate


def _check_gravity(where: str, sensors: dict, units: dict) -> None:
    """A static 3-axis accelerometer measures |g|: a mean norm near 1 or 1000 in "m/s^2" is one in g or mg."""
    a = sensors.get("accel")
    if a is None or a.shape[1] != 3 or "accel" in units:
        return
    norm = float(np.linalg.norm(a.mean(0)))
    for unit in ("g", "mg"):
        if abs(norm / (GRAVITY / ACCEL_UNITS[unit]) - 1.0) < 0.1:  # |g| read in `unit`
            raise TorchinsError(f"{where}: accel mean norm {norm:.4g}: a static accelerometer in m/s^2 reads "
                                f"{GRAVITY:g}; accel in {unit}? expected the unit given (--units accel={unit}, "
                                f"units: {{accel: {unit}}})")


# ------------------------------------------------------------------------------------------------ readers
def csv_lines(p: pathlib.Path, where: str, example: str) -> list[str]:
    """The lines of the CSV text file `p`, refusing an unreadable file or one without a header row (`example`
    shows one in the message)."""
    try:
        lines = p.read_text().splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise TorchinsError(f"{where}: cannot read as a CSV text file ({getattr(exc, 'strerror', None) or exc})") from None
    if not lines or not lines[0].strip():
        raise TorchinsError(f"{where}: no header row: expected a first line naming the columns, e.g. {example}, "
                            "then the data lines")
    return lines


def _csv(p: pathlib.Path, where: str, columns, time_column):
    """(arrays {sensor: (N, k)}, times or None, file line of row 0) of a CSV file with a header row."""
    from .trajectory import _read_table

    lines = csv_lines(p, where, "t,gyro_x,gyro_y,gyro_z,accel_x,accel_y,accel_z")
    header = [c.strip() for c in lines[0].split(",")]
    if any(not c for c in header) or len(set(header)) != len(header):
        raise bad_input(where, "header", lines[0], "distinct, non-empty column names")
    try:
        [float(c) for c in header]
        raise bad_input(where, "header", lines[0], "column names (the first line holds numbers)")
    except ValueError:
        pass
    table = _read_table(lines, header, where)
    col = {c: table[:, i] for i, c in enumerate(header)}
    tcol = time_column or next((c for c in header if c.lower() in _TIME_NAMES), None)
    if tcol is not None and tcol not in col:
        raise bad_input(where, "time column", tcol, f"a column of the header: {one_of(header)}")
    if columns is None:
        groups: dict = {}
        for c in header:
            if c != tcol:
                groups.setdefault(c.split("_")[0] if "_" in c else "data", []).append(c)
    else:
        groups = {}
        for s, cs in columns.items():
            cs = [cs] if isinstance(cs, str) else cs
            if not (isinstance(cs, (list, tuple)) and cs and all(isinstance(c, str) for c in cs)):
                raise bad_input(where, f"columns.{s}", cs, "a column name or a list of them")
            missing = [c for c in cs if c not in col]
            if missing:
                raise bad_input(where, f"columns.{s}", missing, f"columns of the header: {one_of(header)}")
            groups[s] = list(cs)
    arrays = {s: np.stack([col[c] for c in cs], -1) for s, cs in groups.items()}
    return arrays, (None if tcol is None else col[tcol]), 2


def _mat(p: pathlib.Path, where: str) -> dict:
    with open(p, "rb") as fh:
        head = fh.read(128)
    if b"MATLAB 7.3" in head or head.startswith(b"\x89HDF"):
        try:
            import h5py
        except ImportError:
            raise TorchinsError(f"{where}: a MATLAB v7.3 (HDF5) file, which needs h5py: expected a v7 file "
                                "(in MATLAB: save(name, ..., '-v7')) or .npz/.csv, or h5py installed") from None
        with h5py.File(p, "r") as f:  # MATLAB writes column-major: h5py sees the arrays transposed
            return {k: np.asarray(f[k]).T for k in f if isinstance(f[k], h5py.Dataset)}
    from scipy.io import loadmat

    try:
        raw = loadmat(p)
    except Exception as exc:  # noqa: BLE001 - scipy raises many types for files it cannot parse
        raise TorchinsError(f"{where}: cannot read as a MATLAB .mat file ({exc})") from None
    return {k: v for k, v in raw.items() if not k.startswith("__")}


def _arrays(where: str, raw: dict, columns, time_column):
    """(arrays {sensor: array}, times or None, rate or None) from the named arrays of an .npz or .mat file."""
    tname = time_column or next((k for k in raw if k.lower() in _TIME_NAMES), None)
    if tname is not None and tname not in raw:
        raise bad_input(where, "time array", tname, f"an array of the file: {one_of(sorted(raw))}")
    file_freq = None
    for k in _RATE_NAMES:
        if k in raw:
            a = np.asarray(raw[k])
            if a.size != 1:
                raise bad_input(where, f"{k}.shape", a.shape, "a scalar, the sampling rate in Hz")
            if a.dtype.kind not in "iuf" or not (math.isfinite(float(a.reshape(()))) and float(a.reshape(())) > 0):
                raise bad_input(where, k, a.reshape(()).tolist(), "a sampling rate > 0 in Hz")
            file_freq = float(a.reshape(()))
            break
    if columns is None:
        # metadata (scalars, strings, the rate) is left aside; anything else is samples and checked as such
        chosen = {k: k for k, a in raw.items()
                  if k != tname and k not in _RATE_NAMES and np.ndim(a) > 0 and np.asarray(a).dtype.kind not in "USO"
                  and np.size(a) > 1}
    else:
        chosen = {}
        for s, k in columns.items():
            if not isinstance(k, str) or k not in raw:
                raise bad_input(where, f"columns.{s}", k, f"the name of an array of the file: {one_of(sorted(raw))}")
            chosen[s] = k
    arrays = {s: _samples(where, k, raw[k]) for s, k in chosen.items()}
    times = None
    if tname is not None:
        times = np.asarray(raw[tname])
        if times.dtype.kind not in "iuf" or times.squeeze().ndim != 1:
            raise bad_input(where, f"{tname}", f"{times.dtype} array of shape {times.shape}", "time stamps (N,)")
        times = times.reshape(-1).astype(np.float64)
    return arrays, times, file_freq


def read_recording(source, freq: float | None = None, columns: dict | None = None, units: dict | None = None,
                   time_column: str | None = None, time_unit: str | None = None,
                   where: str = "recording") -> Recording:
    """Read and check a static recording (module docstring); return it in SI units.

    source: a file path or a data-set name. freq: rate in Hz (overrides the file's; then time stamps are only
    checked to increase). columns: {sensor: CSV column names, or the array name in .npz/.mat}; default: CSV
    columns grouped by their prefix before '_' (else one sensor "data"), every sample array of .npz/.mat.
    units: {sensor: unit} (see `RATE_UNITS`, `ACCEL_UNITS`). time_column: the time stamps' column or array
    (default `t` or `time`). time_unit: unit of the time stamps (default s).
    """
    p = resolve(source, where)
    label, where = where, f"{where}: {p}"
    suffix = p.suffix.lower()
    times, line0, file_freq = None, None, None
    if suffix == ".csv":
        raw, times, line0 = _csv(p, where, columns, time_column)
        arrays = {s: _samples(where, s, a) for s, a in raw.items()}
    elif suffix in (".npz", ".mat"):
        arrays, times, file_freq = _arrays(where, read_npz(p, label) if suffix == ".npz"
                                           else _mat(p, where), columns, time_column)
    elif suffix == ".npy":
        if columns is not None:
            raise bad_input(where, "columns", columns, "none: an .npy file holds one array")
        arrays = {"data": _samples(where, p.name, read_npy(p, label))}
    else:
        raise bad_input(label, "data", str(source), f"a {', '.join(SUFFIXES)} file or a data-set name")
    if not arrays:
        raise bad_input(where, "arrays", "none with samples", "arrays such as gyro (N, 3) and accel (N, 3)")
    lengths = {s: a.shape[0] for s, a in arrays.items()}
    if len(set(lengths.values())) != 1:
        raise bad_input(where, "lengths", lengths, "the same number of samples in every sensor")
    n = next(iter(lengths.values()))
    if times is not None:
        if times.size != n:
            raise bad_input(where, "time stamps", times.size, f"one per sample ({n})")
        rate = _rate(where, times, time_unit, line0, freq)
        file_freq = rate if file_freq is None else file_freq
    f = freq if freq is not None else file_freq
    if f is None:
        why = {".npy": "an .npy file holds samples only (an .npz can store the rate as a scalar array freq)",
               ".npz": "the file has no scalar array freq", ".mat": "the file has no scalar freq or t/time array",
               ".csv": "the file has no t or time column (s)"}[suffix]
        raise TorchinsError(f"{where}: no sampling rate: expected --freq (the freq argument in Python), the rate "
                            f"in Hz, since {why}")
    if not (isinstance(f, (int, float)) and math.isfinite(f) and f > 0):
        raise bad_input(where, "freq", f, "a sampling rate > 0 in Hz")
    if n < MIN_SAMPLES:
        raise bad_input(where, "samples", n, f"at least {MIN_SAMPLES} samples per channel")
    units = dict(units or {})
    for s in units:
        if s not in arrays:
            raise bad_input(where, "units", s, f"a sensor of the file: {one_of(arrays)}")
    _check_gravity(where, arrays, units)
    out = {s: a * _unit_factor(where, s, units[s]) if s in units else a for s, a in arrays.items()}
    name = str(source) if is_name(source) and not pathlib.Path(source).is_file() else p.stem
    return Recording(out, float(f), name, p, {s: units.get(s, SI_UNITS.get(s, "as read")) for s in out})


# ------------------------------------------------------------------------------------------------ config files
RECORDING_KEYS = ("file", "data", "columns", "units", "time_column", "time_unit", "freq")


def from_config(sec, key: str, base: pathlib.Path, hashes: dict) -> Recording:
    """The recording a config file names at `sec[key]`: a data-set name, a path (relative to the file), or a
    mapping {file: path | data: name, columns, units, time_column, time_unit, freq} (see `read_recording`).
    The file's digest goes into `hashes` (the study's digest)."""
    from .config import Section
    from .scenario import _data_file

    v = sec.get(key)
    if isinstance(v, dict):
        s = sec.section(key)
        s.check_keys(RECORDING_KEYS)
        if ("file" in s) == ("data" in s):
            raise s.error(None, "expected one of file (a path) or data (a data-set name)")
        which = "file" if "file" in s else "data"
        p = _data_file(s, which, base, "static", ".npz", hashes)
        opts = {"columns": s.get("columns"), "units": s.get("units"),
                "time_column": s.string("time_column", None) if "time_column" in s else None,
                "time_unit": s.string("time_unit", None, choices=TIME_UNITS) if "time_unit" in s else None,
                "freq": s.number("freq", None, lo=0, lo_open=True) if "freq" in s else None}
        for k in ("columns", "units"):
            if opts[k] is not None and not isinstance(opts[k], dict):
                raise s.error(k, f"got {opts[k]!r}: expected a mapping {{sensor: ...}}")
        at, holder = which, s
    else:
        holder = Section({key: v}, sec.where, sec.path) if not isinstance(v, str) else sec
        p = _data_file(holder, key, base, "static", ".npz", hashes)
        opts, at = {}, key
    try:
        rec = read_recording(p, **opts)
    except TorchinsError as e:
        raise holder.error(at, str(e)) from None
    if isinstance(v, str) and is_name(v):
        rec = dataclasses.replace(rec, name=v)
    return rec


# ------------------------------------------------------------------------------------------------ command line
def add_cli_options(parser) -> None:
    """The options of `read_recording` on an argparse parser (`torchins calibrate`)."""
    parser.add_argument("--columns", action="append", default=[], metavar="SENSOR=COL,COL,COL",
                        help="CSV columns (or .npz/.mat array) of a sensor, e.g. --columns gyro=wx,wy,wz "
                             "(repeatable; default: columns grouped by their prefix before '_')")
    parser.add_argument("--units", action="append", default=[], metavar="SENSOR=UNIT",
                        help=f"unit of a sensor's samples, e.g. --units gyro=deg/s --units accel=g (gyro: "
                             f"{', '.join(RATE_UNITS)}; accel: {', '.join(ACCEL_UNITS)}; default rad/s and m/s^2)")
    parser.add_argument("--time-column", default=None, help="column (or array) of the time stamps (default t or time)")
    parser.add_argument("--time-unit", default=None, choices=list(TIME_UNITS), help="unit of the time stamps (default s)")


def _pairs(items, flag: str, example: str) -> dict:
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip() or not value.strip():
            raise TorchinsError(f"{flag} {item!r}: expected SENSOR=VALUE, e.g. {flag} {example}")
        out[key.strip()] = value.strip()
    return out


def options_from_cli(args) -> dict:
    """`read_recording` keyword arguments (and `max_tau_c`) from parsed `torchins calibrate` arguments."""
    pairs = _pairs(args.columns, "--columns", "gyro=wx,wy,wz")
    columns = {k: [c.strip() for c in v.split(",")] for k, v in pairs.items()}
    cap = str(args.max_tau_c).strip().lower()
    if cap in ("none", "null", "off"):
        max_tau_c = None
    elif cap == "recording":
        max_tau_c = "recording"
    else:
        try:
            max_tau_c = float(cap)
        except ValueError:
            max_tau_c = -1.0
        if not (math.isfinite(max_tau_c) and max_tau_c > 0):
            raise bad_input("calibrate", "--max-tau-c", args.max_tau_c, "a time in s > 0, 'recording' or 'none'")
    return {"columns": columns or None, "units": _pairs(args.units, "--units", "gyro=deg/s") or None,
            "time_column": args.time_column, "time_unit": args.time_unit, "max_tau_c": max_tau_c}
