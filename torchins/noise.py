"""IMU noise sources for the Monte-Carlo engine: sampled sensor models and windows of real static recordings.

`ImuNoise(gyro=..., accel=...)` pairs one source per sensor; each is

- a model (`SensorModel`, `Sum`, process, model string, or 3 of them): sampled by `SensorModel.sampler` with tag
  `f"{tag}/gyro"` or `f"{tag}/accel"`;
- a `StaticChannel`: contiguous windows of a static recording (noise only), e.g. `StaticNoise.from_npz(p).gyro`;
- None: no noise on that sensor.

`ModelNoise(gyro, accel)` and `StaticNoise(gyro, accel, freq)` are the two usual cases; mixing is
`ImuNoise(gyro=StaticNoise.from_npz(p).gyro, accel="WN(sigma2=1e-4)")`. `start="zero"` starts the sampled
models' Gauss-Markov states at x_{-1} = 0 instead of their stationary law (see `torchins.conventions`).

Every source has `open(ids, seed, n_samples, dtype, device, freq=None, tag="imu")` returning a stream whose
`next(T)` gives `(gyro_noise, accel_noise)`, each (B, T, 3) (rad/s and m/s^2), for the next T IMU samples; the
noise is produced chunk by chunk, never all n_samples at once. Replicate i's noise depends on (seed, tag, i) only,
not on the batch composition nor on the chunk lengths. Static window starts are
`derive_seed(seed, "static-window", tag, name, i) % (N - n_samples + 1)` for a recording `name` of N samples,
so both sensors of one recording share the window of a replicate (their noises stay simultaneous).
"""
from __future__ import annotations

__all__ = ["ImuNoise", "ImuNoiseStream", "ModelChannel", "ModelNoise", "SENSORS", "STARTS", "StaticChannel",
           "StaticNoise", "UNITS"]

import math
import pathlib

import numpy as np
import torch

from .errors import bad_input, one_of
from .files import read_npz
from .processes import Process, SensorModel, Sum, check_ids
from .rng import check_seed, derive_seeds

SENSORS = ("gyro", "accel")
STARTS = ("stationary", "zero")  # AR1 truth states: stationary law, or x_{-1} = 0 (see torchins.conventions)
UNITS = {"gyro": "rad/s", "accel": "m/s^2"}


def _check_open(where: str, n_samples, dtype, freq):
    if isinstance(n_samples, bool) or not isinstance(n_samples, int) or n_samples < 0:
        raise bad_input(where, "n_samples", n_samples, "a non-negative number of IMU samples")
    if dtype not in (torch.float64, torch.float32):
        raise bad_input(where, "dtype", dtype, "torch.float64 or torch.float32")
    if freq is not None and (isinstance(freq, bool) or not isinstance(freq, (int, float)) or not math.isfinite(freq)
                             or freq <= 0):
        raise bad_input(where, "freq", freq, "None or the IMU rate in Hz (> 0)")


class _Stream:
    """Common bookkeeping of a per-sensor stream: `t` samples given out of `n_samples`."""

    def __init__(self, where: str, n_samples: int):
        self.where, self.n_samples, self.t = where, n_samples, 0

    def _advance(self, T) -> int:
        if isinstance(T, bool) or not isinstance(T, int) or T < 0:
            raise bad_input(f"{self.where}.next", "T", T, "a non-negative number of samples")
        if self.t + T > self.n_samples:
            raise bad_input(f"{self.where}.next", "T", T,
                            f"at most the {self.n_samples - self.t} samples left of the {self.n_samples} opened")
        t0 = self.t
        self.t += T
        return t0


class _ModelStream(_Stream):
    def __init__(self, where, n_samples, sampler):
        super().__init__(where, n_samples)
        self._sampler = sampler

    def next(self, T: int) -> torch.Tensor:
        self._advance(T)
        return self._sampler.next(T)


class _ZeroStream(_Stream):
    def __init__(self, where, n_samples, B, dtype, device):
        super().__init__(where, n_samples)
        self._B, self._kw = B, dict(dtype=dtype, device=device)

    def next(self, T: int) -> torch.Tensor:
        self._advance(T)
        return torch.zeros(self._B, T, 3, **self._kw)


class _WindowStream(_Stream):
    def __init__(self, where, n_samples, data: torch.Tensor, starts: list[int]):
        super().__init__(where, n_samples)
        self._data = data
        self._starts = torch.tensor(starts, dtype=torch.long, device=data.device)

    def next(self, T: int) -> torch.Tensor:
        t0 = self._advance(T)
        idx = self._starts[:, None] + torch.arange(t0, t0 + T, device=self._data.device)
        return self._data[idx]  # (B, T, 3)


class ModelChannel:
    """One sensor's noise sampled from a `SensorModel` (per-sample parameters: valid at any IMU rate)."""

    freq = None

    def __init__(self, model, sensor: str, start: str = "stationary"):
        if sensor not in SENSORS:
            raise bad_input("ModelChannel", "sensor", sensor, one_of(SENSORS))
        if start not in STARTS:
            raise bad_input("ModelChannel", "start", start, one_of(STARTS))
        self.sensor, self.start = sensor, start
        self.model = model if isinstance(model, SensorModel) else SensorModel(model)

    def __repr__(self):
        return repr(self.model) + (" (zero start)" if self.start == "zero" else "")

    def open(self, ids, seed: int, n_samples: int, dtype=torch.float64, device="cpu", freq=None, tag: str = "imu"):
        """Stream of this sensor's noise; `.next(T)` -> (B, T, 3)."""
        _check_open(f"{self.sensor} noise", n_samples, dtype, freq)
        sampler = self.model.sampler(ids, seed, f"{tag}/{self.sensor}", dtype, device,
                                     stationary=self.start == "stationary", horizon=n_samples)
        return _ModelStream(f"{self.sensor} noise", n_samples, sampler)


class StaticChannel:
    """One sensor (3 axes) of a static recording, used as a pool of real noise windows.

    data: (N, 3) in the sensor unit (rad/s for gyro, m/s^2 for accel), sampled at `freq` Hz. remove_mean: subtract
    the recording's per-axis mean (a static accelerometer measures gravity, and every run has its own turn-on
    bias; what remains is noise about zero). `name` identifies the recording: channels of one recording with the
    same name draw the same window for a replicate.
    """

    def __init__(self, data, freq: float, name: str, sensor: str = "gyro", remove_mean: bool = True):
        where = f"static recording {name!r}"
        if not isinstance(name, str) or not name:
            raise bad_input("StaticChannel", "name", name, "a non-empty string naming the recording")
        if sensor not in SENSORS:
            raise bad_input(where, "sensor", sensor, one_of(SENSORS))
        if isinstance(freq, bool) or not isinstance(freq, (int, float, np.floating)) or not math.isfinite(freq) or freq <= 0:
            raise bad_input(where, "freq", freq, "the recording rate in Hz (> 0)")
        if isinstance(data, torch.Tensor):
            data = data.detach().cpu().numpy()
        try:
            arr = np.asarray(data, dtype=np.float64)
        except (TypeError, ValueError):
            raise bad_input(where, sensor, type(data).__name__, "an (N, 3) array") from None
        if arr.ndim != 2 or arr.shape[1] != 3 or arr.shape[0] < 1:
            raise bad_input(where, f"{sensor}.shape", arr.shape, "(N, 3) with N >= 1")
        if not np.isfinite(arr).all():
            raise bad_input(where, sensor, "non-finite values", "finite readings")
        self.name, self.sensor, self.freq, self.remove_mean = name, sensor, float(freq), bool(remove_mean)
        self.mean = arr.mean(axis=0)  # (3,) recording mean, sensor unit
        self.data = torch.from_numpy(arr - self.mean if remove_mean else arr.copy())  # (N, 3) float64, CPU
        self._cache: dict = {}

    def __repr__(self):
        return f"StaticChannel({self.name!r}, {self.sensor}, {self.n_samples} samples at {self.freq:g} Hz)"

    @property
    def n_samples(self) -> int:
        return int(self.data.shape[0])

    def window_starts(self, ids, seed: int, n_samples: int, tag: str = "imu") -> list[int]:
        """First sample of each replicate's window of `n_samples` samples (see the module docstring)."""
        seed = check_seed(seed)
        N = self.n_samples
        if n_samples > N:
            raise bad_input(f"static recording {self.name!r} ({self.sensor})", "n_samples", n_samples,
                            f"at most the recording's {N} samples ({N / self.freq:g} s at {self.freq:g} Hz)")
        span = N - n_samples + 1
        ids = np.array(check_ids(ids, "static noise"), dtype=np.uint64)
        return (derive_seeds(seed, "static-window", tag, self.name, ids) % np.uint64(span)).tolist()

    def open(self, ids, seed: int, n_samples: int, dtype=torch.float64, device="cpu", freq=None, tag: str = "imu"):
        """Stream of windows (B, T, 3) of this recording; `freq` (Hz), when given, must equal the recording's."""
        where = f"static recording {self.name!r} ({self.sensor})"
        _check_open(where, n_samples, dtype, freq)
        if freq is not None and abs(float(freq) - self.freq) > 1e-9 * self.freq:
            raise bad_input(where, "freq", freq, f"the recording rate {self.freq:g} Hz (noise cannot be resampled)")
        starts = self.window_starts(ids, seed, n_samples, tag)
        device = torch.device(device)
        key = (dtype, device)
        if key not in self._cache:
            self._cache[key] = self.data.to(dtype=dtype, device=device)
        return _WindowStream(where, n_samples, self._cache[key], starts)


def _as_channel(source, sensor: str, start: str = "stationary"):
    if source is None or isinstance(source, (ModelChannel, StaticChannel)):
        if isinstance(source, StaticChannel) and source.sensor != sensor:
            raise bad_input("ImuNoise", sensor, source, f"a {sensor} recording channel (got its {source.sensor})")
        return source
    if isinstance(source, (SensorModel, Sum, Process, str, list, tuple)):
        return ModelChannel(source, sensor, start)
    raise bad_input("ImuNoise", sensor, source, "a sensor model (SensorModel, Sum, process, string), a StaticChannel or None")


class ImuNoiseStream:
    """Joint stream of both sensors; `next(T)` -> (gyro (B, T, 3) rad/s, accel (B, T, 3) m/s^2)."""

    def __init__(self, ids: list[int], n_samples: int, gyro, accel):
        self.ids, self.n_samples = ids, n_samples
        self._gyro, self._accel = gyro, accel

    @property
    def t(self) -> int:
        return self._gyro.t

    def next(self, T: int) -> tuple[torch.Tensor, torch.Tensor]:
        return self._gyro.next(T), self._accel.next(T)


class ImuNoise:
    """Noise source of a 6-channel IMU: one source per sensor (module docstring)."""

    def __init__(self, gyro=None, accel=None, start: str = "stationary"):
        self.gyro = _as_channel(gyro, "gyro", start)
        self.accel = _as_channel(accel, "accel", start)
        _ = self.freq  # recorded channels must agree on the rate

    def __repr__(self):
        return f"{type(self).__name__}(gyro={self.gyro!r}, accel={self.accel!r})"

    @property
    def freq(self) -> float | None:
        """Rate (Hz) of the recorded channels, None when all noise is sampled from models (any rate)."""
        rates = {c.freq for c in (self.gyro, self.accel) if c is not None and c.freq is not None}
        if len(rates) > 1:
            raise bad_input("ImuNoise", "freq", sorted(rates), "gyro and accel recordings at the same rate")
        return rates.pop() if rates else None

    def open(self, ids, seed: int, n_samples: int, dtype=torch.float64, device="cpu", freq=None,
             tag: str = "imu") -> ImuNoiseStream:
        """Noise of replicates `ids` for `n_samples` IMU samples at rate `freq` (Hz, checked against recordings)."""
        ids = check_ids(ids, "ImuNoise.open")
        seed = check_seed(seed)
        if not isinstance(tag, str) or not tag:
            raise bad_input("ImuNoise.open", "tag", tag, "a non-empty string naming the random streams")
        _check_open("ImuNoise.open", n_samples, dtype, freq)
        device = torch.device(device)
        streams = []
        for sensor, ch in (("gyro", self.gyro), ("accel", self.accel)):
            if ch is None:
                streams.append(_ZeroStream(f"{sensor} noise", n_samples, len(ids), dtype, device))
            else:
                streams.append(ch.open(ids, seed, n_samples, dtype, device, freq=freq, tag=tag))
        return ImuNoiseStream(ids, n_samples, *streams)


class ModelNoise(ImuNoise):
    """Noise sampled from sensor models: gyro in rad/s, accel in m/s^2 per sample (None: no noise)."""

    def __init__(self, gyro, accel, start: str = "stationary"):
        for sensor, src in (("gyro", gyro), ("accel", accel)):
            if isinstance(src, StaticChannel):
                raise bad_input("ModelNoise", sensor, src, "a sensor model (use ImuNoise to mix in recordings)")
        super().__init__(gyro, accel, start)


class StaticNoise(ImuNoise):
    """Noise cut from one static recording: gyro (N, 3) rad/s and accel (N, 3) m/s^2 at `freq` Hz.

    remove_mean (default True): subtract each channel's recording mean; the accelerometer of a static IMU
    measures gravity (about 9.81 m/s^2 on z), which is not noise. `.gyro` and `.accel` are the two
    `StaticChannel`s; a replicate gets the same window of both.
    """

    def __init__(self, gyro, accel, freq: float, remove_mean: bool = True, name: str = "static"):
        g = StaticChannel(gyro, freq, name, "gyro", remove_mean)
        a = StaticChannel(accel, freq, name, "accel", remove_mean)
        if g.n_samples != a.n_samples:
            raise bad_input(f"static recording {name!r}", "accel.shape[0]", a.n_samples,
                            f"the gyro's {g.n_samples} samples")
        super().__init__(g, a)

    @property
    def n_samples(self) -> int:
        return self.gyro.n_samples

    @classmethod
    def from_npz(cls, path, remove_mean: bool = True, name: str | None = None) -> "StaticNoise":
        """Load a recording with arrays `gyro` (N, 3) rad/s, `accel` (N, 3) m/s^2 and `freq` (Hz), e.g. the
        files of data/static; `name` defaults to the file stem."""
        path = pathlib.Path(path)
        if not path.is_file():
            raise bad_input("StaticNoise.from_npz", "path", str(path), "an existing .npz file")
        arrays = read_npz(path, "StaticNoise.from_npz")
        missing = [k for k in ("gyro", "accel", "freq") if k not in arrays]
        if missing:
            raise bad_input(f"StaticNoise.from_npz: {path}", "arrays", sorted(arrays), f"also {missing}")
        freq = np.asarray(arrays["freq"])
        if freq.size != 1:
            raise bad_input(f"StaticNoise.from_npz: {path}", "freq", freq.shape, "a scalar rate in Hz")
        return cls(arrays["gyro"], arrays["accel"], float(freq.reshape(())), remove_mean, name or path.stem)
