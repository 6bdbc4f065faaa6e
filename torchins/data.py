"""Loaders for the real data sets: static IMU recordings, reference trajectories, published WV/AV curves.

The data folder (see its README) is found by `data_dir()`; every loader also accepts an explicit file path.
Layout: `static/<name>.npz` (arrays `gyro (N, 3)` rad/s, `accel (N, 3)` m/s^2, scalar `freq` Hz),
`trajectories/<name>.csv` (see `Trajectory.from_csv`), `variances/<sensor>_{wv,av}.json`.
"""
from __future__ import annotations

__all__ = ["StaticRecording", "VarianceData", "data_dir", "load_static", "load_trajectory", "load_variances"]

import dataclasses
import json
import math
import os
import pathlib

import numpy as np
import torch

from .errors import TorchinsError, bad_input, one_of
from .files import read_npz
from .trajectory import Trajectory


def data_dir(near=None) -> pathlib.Path:
    """The data folder: `$TORCHINS_DATA` if set, else `../shared/data` relative to the current directory, else
    (with `near`, e.g. the folder of a config file, so that a project's config finds its data from any folder)
    `shared/data` in `near` or one of the three folders above it, else `shared/data` beside the directory
    holding the package's project. Raises `TorchinsError` when none exists."""
    env = os.environ.get("TORCHINS_DATA")
    if env:
        path = pathlib.Path(env).expanduser()
        if not path.is_dir():
            raise TorchinsError(f"data_dir: $TORCHINS_DATA = {env!r}: expected an existing directory")
        return path
    package_parent = pathlib.Path(__file__).resolve().parent.parent
    candidates = [pathlib.Path.cwd().parent / "shared" / "data"]
    if near is not None:
        near = pathlib.Path(near).resolve()
        candidates += [q / "shared" / "data" for q in (near, *near.parents[:3])]
    candidates.append(package_parent.parent / "shared" / "data")
    for path in candidates:
        if path.is_dir():
            return path
    raise TorchinsError("data_dir: no data folder found: set $TORCHINS_DATA or place it at "
                        + " or ".join(str(c) for c in candidates))


def _resolve(name_or_path, folder: str, suffix: str, where: str) -> pathlib.Path:
    """An existing file: `name_or_path` itself if it names one, else `data_dir()/folder/<name><suffix>`."""
    path = pathlib.Path(name_or_path).expanduser()
    if path.is_file():
        return path
    if path.parent == pathlib.Path(".") and path.suffix in ("", suffix):
        candidate = data_dir() / folder / (path.stem + suffix)
        if candidate.is_file():
            return candidate
        available = sorted(p.stem for p in (data_dir() / folder).glob(f"*{suffix}"))
        raise bad_input(where, "name", str(name_or_path), f"an existing file or one of {one_of(available)}")
    raise TorchinsError(f"{where}: path = {str(name_or_path)!r}: expected an existing file")


# ------------------------------------------------------------------------------------------ static recordings
@dataclasses.dataclass(frozen=True, eq=False)
class StaticRecording:
    """A static IMU recording (sensor noise plus constant gravity and Earth rate).

    `gyro (N, 3)` rad/s and `accel (N, 3)` m/s^2 float64 tensors in the sensor frame, `freq` Hz, `name`, `path`.
    """

    gyro: torch.Tensor
    accel: torch.Tensor
    freq: float
    name: str
    path: pathlib.Path | None = None

    def __len__(self) -> int:
        return self.gyro.shape[0]

    @property
    def duration(self) -> float:
        """Recording length `N / freq`, s."""
        return len(self) / self.freq


def load_static(name_or_path) -> StaticRecording:
    """Load a static recording, e.g. `load_static('adis16405_imu1')` or a path to an `.npz` file holding
    `gyro (N, 3)` rad/s, `accel (N, 3)` m/s^2 and `freq` Hz."""
    path = _resolve(name_or_path, "static", ".npz", "load_static")
    where = str(path)
    arrays = read_npz(path, "load_static")
    for key in ("gyro", "accel", "freq"):
        if key not in arrays:
            raise bad_input(where, key, "missing", f"arrays gyro, accel, freq (found {sorted(arrays)})")
    out = {}
    for key in ("gyro", "accel"):
        x = np.asarray(arrays[key], dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != 3 or x.shape[0] < 2:
            raise bad_input(where, f"{key}.shape", x.shape, "(N, 3) with N >= 2")
        bad = ~np.isfinite(x)
        if bad.any():
            i, j = (int(v) for v in np.argwhere(bad)[0])
            raise bad_input(where, f"{key}[{i}, {j}]", float(x[i, j]), "a finite number")
        out[key] = torch.from_numpy(x)
    if out["gyro"].shape != out["accel"].shape:
        raise bad_input(where, "accel.shape", tuple(out["accel"].shape), f"the gyro shape {tuple(out['gyro'].shape)}")
    freq = np.asarray(arrays["freq"], dtype=np.float64)
    if freq.size != 1 or not (math.isfinite(float(freq)) and float(freq) > 0):
        raise bad_input(where, "freq", arrays["freq"].tolist(), "one sampling frequency > 0 in Hz")
    return StaticRecording(out["gyro"], out["accel"], float(freq), path.stem, path)


# ------------------------------------------------------------------------------------------ trajectories
def load_trajectory(name_or_path, smooth=False) -> Trajectory:
    """Load a trajectory CSV, e.g. `load_trajectory('uav_flight_600s', smooth=True)`.

    `smooth`: False (as recorded), True (`Trajectory.smooth()` defaults) or a dict of `Trajectory.smooth`
    keyword arguments. Real flights need smoothing before IMU readings are derived from them.
    """
    traj = Trajectory.from_csv(_resolve(name_or_path, "trajectories", ".csv", "load_trajectory"))
    if smooth is False or smooth is None:
        return traj
    if smooth is True:
        return traj.smooth()
    if isinstance(smooth, dict):
        return traj.smooth(**smooth)
    raise bad_input("load_trajectory", "smooth", smooth, "True, False or a dict of Trajectory.smooth arguments")


# ------------------------------------------------------------------------------------------ variances
@dataclasses.dataclass(frozen=True, eq=False)
class VarianceData:
    """Published wavelet variance (`kind='wv'`) or Allan variance (`kind='av'`) of a sensor, per channel.

    `s (C, J)` s: scales tau_j (WV) or cluster times (AV); `variance (C, J)` (rad/s)^2 or (m/s^2)^2;
    `ci_low`, `ci_high (C, J)`: 95% confidence bounds of the variance (for AV the files give them on the Allan
    deviation; they are squared here); `channels` names (e.g. 'Gyro. X'); `freq` Hz and `n` samples of the
    recording; `sensor` name; `path`.
    """

    sensor: str
    kind: str
    channels: tuple[str, ...]
    s: torch.Tensor
    variance: torch.Tensor
    ci_low: torch.Tensor
    ci_high: torch.Tensor
    freq: float
    n: int
    path: pathlib.Path | None = None

    def channel(self, name: str) -> int:
        """Row index of channel `name`."""
        if name not in self.channels:
            raise bad_input(str(self.path or self.sensor), "channel", name, one_of(map(repr, self.channels)))
        return self.channels.index(name)


# JSON field names per kind: (scale, variance, low, high, bounds are on the deviation)
_VARIANCE_FIELDS = {"wv": ("scales", "variance", "ci_low", "ci_high", False),
                    "av": ("levels", "allan", "lci", "uci", True)}


def _field_array(where: str, chan: dict, cname: str, key: str) -> np.ndarray:
    if key not in chan:
        raise bad_input(where, f"channels[{cname!r}].{key}", "missing", f"fields {sorted(chan)} to include {key!r}")
    try:
        x = np.asarray(chan[key], dtype=np.float64).reshape(-1)  # WV scales are stored as [[s], [s], ...]
    except (TypeError, ValueError):
        raise bad_input(where, f"channels[{cname!r}].{key}", chan[key], "a list of numbers") from None
    if not np.isfinite(x).all() or x.size == 0:
        raise bad_input(where, f"channels[{cname!r}].{key}", chan[key], "a non-empty list of finite numbers")
    return x


def load_variances(name_or_path, kind: str = "wv") -> VarianceData:
    """Load `variances/<sensor>_<kind>.json`, e.g. `load_variances('kvh1750', 'av')`, or a JSON path.

    Sensors shipped: kvh1750, navchip, ln200, imar. Every channel must give arrays of equal length.
    """
    if kind not in _VARIANCE_FIELDS:
        raise bad_input("load_variances", "kind", kind, "'wv' (wavelet variance) or 'av' (Allan variance)")
    name = str(name_or_path)
    stem = pathlib.Path(name)
    if stem.parent == pathlib.Path(".") and stem.suffix == "" and not stem.name.endswith(f"_{kind}"):
        name = f"{name}_{kind}"
    path = _resolve(name, "variances", ".json", "load_variances")
    where = str(path)
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise TorchinsError(f"{where}: cannot read as JSON ({exc})") from None
    if not isinstance(doc, dict):
        raise bad_input(where, "top level", type(doc).__name__, "a JSON object")
    for key in ("freq", "n", "channels"):
        if key not in doc:
            raise bad_input(where, key, "missing", f"top-level fields sensor, freq, n, channels (found {sorted(doc)})")
    if not isinstance(doc["channels"], dict) or not doc["channels"]:
        raise bad_input(where, "channels", doc["channels"], "a non-empty object of per-channel arrays")
    try:
        freq, n = float(doc["freq"]), int(doc["n"])
    except (TypeError, ValueError):
        raise bad_input(where, "freq/n", (doc["freq"], doc["n"]), "numbers") from None
    if not (math.isfinite(freq) and freq > 0) or n <= 0:
        raise bad_input(where, "freq/n", (doc["freq"], doc["n"]), "freq > 0 Hz and n > 0 samples")
    s_key, v_key, lo_key, hi_key, on_deviation = _VARIANCE_FIELDS[kind]
    rows = {k: [] for k in ("s", "variance", "ci_low", "ci_high")}
    for cname, chan in doc["channels"].items():
        if not isinstance(chan, dict):
            raise bad_input(where, f"channels[{cname!r}]", chan, "an object of arrays")
        vals = [_field_array(where, chan, cname, k) for k in (s_key, v_key, lo_key, hi_key)]
        if len({v.size for v in vals}) != 1 or (rows["s"] and vals[0].size != rows["s"][0].size):
            raise bad_input(where, f"channels[{cname!r}] lengths", [v.size for v in vals],
                            "equal lengths for every field and channel")
        if on_deviation:
            vals[2], vals[3] = vals[2] ** 2, vals[3] ** 2
        for key, v in zip(rows, vals):
            rows[key].append(v)
    arrays = {k: torch.from_numpy(np.stack(v)) for k, v in rows.items()}
    return VarianceData(str(doc.get("sensor", path.stem)), kind, tuple(doc["channels"]), freq=freq, n=n, path=path,
                        **arrays)
