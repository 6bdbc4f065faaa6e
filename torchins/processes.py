"""Stochastic processes for inertial sensor errors, in the discrete per-sample parameterisation.

Each process is defined at the sensor rate (sample index t = 0, 1, ...), as in simts:

    WN(sigma2)       x_t = e_t,                       e_t ~ N(0, sigma2)
    QN(q2)           x_t = sqrt(q2) (u_t - u_{t-1}),  u_t ~ N(0, 1)   (second-order model of quantisation)
    RW(gamma2)       x_t = x_{t-1} + e_t,  x_{-1} = 0, e_t ~ N(0, gamma2)
    DR(omega)        x_t = x_{t-1} + omega, x_{-1} = 0  (deterministic drift, omega per sample)
    AR1(phi, sigma2) x_t = phi x_{t-1} + e_t,         e_t ~ N(0, sigma2), x_{-1} from the stationary law
    RC(sigma2)       x_t = x_{-1} ~ N(0, sigma2)      (random constant, turn-on bias)

Parameters are Python floats, 0-dim tensors (possibly requiring grad: every formula is written in torch so a
loss differentiates through it) or None (unset, to be fitted). A `Sum` of processes is a sensor error model for
one channel; a `SensorModel` holds one `Sum` per axis.

Theoretical wavelet and Allan variances. `haar_wv(tau)` is the Haar MODWT wavelet variance at scales `tau`
(samples, even, usually 2^j): the variance of W = (sum of the latest tau/2 samples - sum of the previous tau/2)
/ tau. `allan_variance(m)` is the Allan variance at cluster size m samples, AV(m) = 2 WV(2m). Both are in the
process unit squared and differentiate with respect to tensor parameters.

Sampling. `SensorModel.sampler(ids, seed, tag)` (and `Sum.sampler`) stream realisations in time chunks;
replicate i is a function of (seed, tag, i) only, bit for bit, whatever the batch it runs in and however the
time axis is chunked. All randomness comes from `torchins.rng.NormalStream`:

- innovations: `NormalStream(seed, tag, C)` with one channel per AR1/RW term (axis-major, term order), then one
  per WN/QN term (same order);
- initial values: `NormalStream(seed, tag, C0).initial(ids)` with one channel per AR1, QN and RC term (axis-major,
  term order): AR1 x_{-1} (stationary law), QN u_{-1}, RC value.

Recursions run over blocks of 4096 samples aligned to absolute time with elementwise operations only (one
rounding each, no fused multiply-add, no reductions), so the floating-point operations applied to each sample
never depend on the chunking or the batch.
"""
from __future__ import annotations

import math
import operator
from dataclasses import dataclass
from typing import ClassVar, Iterable, Sequence

import numpy as np
import torch

from .errors import TorchinsError, bad_input, one_of
from .rng import NormalStream, native_library, check_seed

Value = "float | torch.Tensor | None"


def _check(name: str, field: str, v, lo: float, hi: float, lo_open: bool, hi_open: bool):
    if v is None:
        return None
    if isinstance(v, torch.Tensor):
        if v.numel() != 1:
            raise bad_input(name, field, tuple(v.shape), "a scalar")
        x = float(v.detach())
    else:
        try:
            x = float(v)
        except (TypeError, ValueError):
            raise bad_input(name, field, v, "a number") from None
        v = x
    ok = math.isfinite(x) and (x > lo if lo_open else x >= lo) and (x < hi if hi_open else x <= hi)
    if not ok:
        lb = "(" if lo_open else "["
        rb = ")" if hi_open else "]"
        raise bad_input(name, field, x, f"a finite value in {lb}{lo:g}, {hi:g}{rb}")
    return v


# ----------------------------------------------------------------------------------------------- small helpers
def _t(v) -> torch.Tensor:
    """A parameter or argument as a float64 tensor (keeps the autograd graph of tensors)."""
    if isinstance(v, torch.Tensor):
        return v.to(torch.float64).reshape(())
    return torch.tensor(float(v), dtype=torch.float64)


def _plain(v) -> float | None:
    """A parameter as a plain float (None stays None), detached from any graph."""
    if v is None:
        return None
    return float(v.detach()) if isinstance(v, torch.Tensor) else float(v)


def _like_inputs(x: torch.Tensor, *inputs):
    """`x` as a Python float when no input was a tensor, else the tensor (so float models stay plain)."""
    if any(isinstance(i, torch.Tensor) for i in inputs):
        return x
    return float(x)


def _positive(where: str, field: str, v, allow_zero: bool = False):
    """Validate a positive finite scalar (float or 1-element tensor); returns it unchanged."""
    _check(where, field, v, 0.0, math.inf, not allow_zero, True)
    return v


def _scales(tau, where: str, field: str, even: bool) -> torch.Tensor:
    """Scales as a float64 tensor; integers >= 2 and even (WV) or >= 1 (AV)."""
    try:
        t = torch.as_tensor(tau)
    except (TypeError, ValueError, RuntimeError):
        raise bad_input(where, field, tau, "a tensor or list of scales in samples") from None
    t = t.detach().to(torch.float64)
    lo = 2 if even else 1
    bad = ~torch.isfinite(t) | (t < lo) | (t != torch.round(t))
    if even:
        bad = bad | (torch.remainder(t, 2) != 0)
    if bool(bad.any()):
        what = "even integers >= 2 (scales in samples, e.g. 2**j)" if even else "integers >= 1 (cluster sizes in samples)"
        raise bad_input(where, field, t[bad][:3].tolist(), what)
    return t


def _horner(coeffs: Sequence[float], x: torch.Tensor) -> torch.Tensor:
    """sum_k coeffs[k] x^k."""
    acc = torch.full_like(x, coeffs[-1])
    for c in reversed(coeffs[:-1]):
        acc = acc * x + c
    return acc


# f(y) = 2y - 3 + 4 exp(-y) - exp(-2y) = sum_{n>=3} (-1)^(n+1) (2^n - 4) y^n / n!, O(y^3) at 0
_F_SERIES = [(-1) ** (n + 1) * (2.0**n - 4.0) / math.factorial(n) for n in range(3, 31)]
# sinh(a) - a = a^3 sum_{k>=0} a^(2k) / (2k+3)!
_SINH_SERIES = [1.0 / math.factorial(2 * k + 3) for k in range(11)]


def _f_cubic(y: torch.Tensor) -> torch.Tensor:
    """2y - 3 + 4 exp(-y) - exp(-2y) for y >= 0 without cancellation (series below 1)."""
    small = y < 1.0
    ys = torch.where(small, y, torch.full_like(y, 0.5))
    yl = torch.where(small, torch.full_like(y, 2.0), y)
    series = ys**3 * _horner(_F_SERIES, ys)
    direct = 2.0 * yl - 3.0 + 4.0 * torch.exp(-yl) - torch.exp(-2.0 * yl)
    return torch.where(small, series, direct)


def _ar1_haar_wv(phi: torch.Tensor, sigma2: torch.Tensor, L: torch.Tensor) -> torch.Tensor:
    """Haar WV of AR1(phi, sigma2) at scale tau = 2L (shape of L).

    WV = sigma2 N / (2 L^2 (1-phi)^2 (1-phi^2)),  N = L (1-phi^2) - 3 phi + 4 phi^(L+1) - phi^(2L+1).
    N has a triple root at phi = 1, so for phi > 1/2 it is rewritten with a = -log(phi) as
    N = phi [2L (sinh a - a) + f(La)], the denominator as 8 phi^2 sinh^2(a/2) sinh(a), every part free of
    cancellation; the AR1 then tends smoothly to the random walk's WV as phi -> 1. Both branches are fed
    safe inputs (the unused one a dummy) so gradients stay finite.
    """
    lo = phi <= 0.5
    pd = torch.where(lo, phi, torch.full_like(phi, 0.25))
    num = L * (1.0 - pd**2) - 3.0 * pd + 4.0 * pd ** (L + 1.0) - pd ** (2.0 * L + 1.0)
    direct = num / (2.0 * L**2 * (1.0 - pd) ** 2 * (1.0 - pd**2))
    ph = torch.where(lo, torch.full_like(phi, 0.75), phi)
    a = -torch.log(ph)
    sinh_minus_a = a**3 * _horner(_SINH_SERIES, a * a)  # a <= log 2 here
    stable = (2.0 * L * sinh_minus_a + _f_cubic(L * a)) / (16.0 * L**2 * torch.sinh(a / 2.0) ** 2 * torch.sinh(a) * ph)
    return sigma2 * torch.where(lo, direct, stable)


# ------------------------------------------------------------------------------------------------- processes
class Process:
    """Base class: one elementary process with named parameters (see the module docstring)."""

    name: ClassVar[str]
    param_names: ClassVar[tuple[str, ...]]
    # (lower, upper, lower open, upper open) per parameter
    bounds: ClassVar[dict[str, tuple[float, float, bool, bool]]]
    # number of augmented states this process needs in an error-state filter
    n_states: ClassVar[int]

    def __init__(self, *args, **kwargs):
        if len(args) > len(self.param_names):
            raise TorchinsError(f"{self.name}: takes at most {len(self.param_names)} parameters, got {len(args)}")
        values = dict(zip(self.param_names, args))
        for k, v in kwargs.items():
            if k not in self.param_names:
                raise TorchinsError(f"{self.name}: unknown parameter {k!r}; expected {one_of(self.param_names)}")
            if k in values:
                raise TorchinsError(f"{self.name}: parameter {k!r} given twice")
            values[k] = v
        for k in self.param_names:
            lo, hi, lo_open, hi_open = self.bounds[k]
            object.__setattr__(self, k, _check(self.name, k, values.get(k), lo, hi, lo_open, hi_open))

    def __setattr__(self, key, value):
        raise AttributeError(f"{self.name} is immutable; use .replace({key}=...)")

    @property
    def params(self) -> dict:
        return {k: getattr(self, k) for k in self.param_names}

    @property
    def is_set(self) -> bool:
        return all(v is not None for v in self.params.values())

    def replace(self, **kwargs) -> "Process":
        p = self.params
        p.update(kwargs)
        return type(self)(**p)

    def __repr__(self):
        def fmt(v):
            if v is None:
                return None
            return f"{float(v.detach()) if isinstance(v, torch.Tensor) else v:.6g}"

        inner = ", ".join(f"{k}={fmt(v)}" for k, v in self.params.items() if v is not None)
        return f"{self.name}({inner})"

    def __eq__(self, other):
        if type(self) is not type(other):
            return NotImplemented
        a, b = self.params, other.params
        return all(_plain(a[k]) == _plain(b[k]) for k in a)

    def __hash__(self):
        return hash((self.name,) + tuple(_plain(v) for v in self.params.values()))

    def __add__(self, other) -> "Sum":
        return Sum([self]) + other

    def __radd__(self, other):
        if other == 0:  # allows sum([...])
            return Sum([self])
        return NotImplemented

    def __rmul__(self, k: int) -> "Sum":
        if isinstance(k, bool) or not isinstance(k, int) or k < 1:
            raise bad_input(self.name, "multiplier", k, "a positive integer (number of copies)")
        return Sum([self] * k)

    __mul__ = __rmul__

    # -- parameters as tensors ------------------------------------------------------------------------------
    def _p(self, k: str, what: str) -> torch.Tensor:
        v = getattr(self, k)
        if v is None:
            raise TorchinsError(f"{self!r}: parameter {k!r} is unset; set it (or fit the model) before {what}")
        return _t(v)

    def _float(self, k: str, what: str) -> float:
        return _plain(self._p(k, what))

    # -- theoretical variances -----------------------------------------------------------------------------
    def haar_wv(self, tau) -> torch.Tensor:
        """Haar wavelet variance (unit^2, float64, shape of `tau`) at scales `tau` (samples, even, e.g. 2^j)."""
        t = _scales(tau, f"{self.name}.haar_wv", "tau", even=True)
        return self._haar_wv(t)

    def allan_variance(self, m) -> torch.Tensor:
        """Allan variance (unit^2, float64, shape of `m`) at cluster sizes `m` (samples): AV(m) = 2 WV(2m)."""
        t = _scales(m, f"{self.name}.allan_variance", "m", even=False)
        return 2.0 * self._haar_wv(2.0 * t)

    def _haar_wv(self, tau: torch.Tensor) -> torch.Tensor:  # pragma: no cover - every subclass defines it
        raise NotImplementedError

    # -- serialisation -------------------------------------------------------------------------------------
    def to_dict(self) -> dict:
        """`{"type": "AR1", "phi": 0.99, "sigma2": 1e-9}` with plain floats (None when unset)."""
        return {"type": self.name, **{k: _plain(v) for k, v in self.params.items()}}

    @classmethod
    def from_dict(cls, d: dict) -> "Process":
        """Inverse of `to_dict`; `Process.from_dict` dispatches on `d["type"]`."""
        if not isinstance(d, dict) or "type" not in d:
            raise bad_input("Process.from_dict", "d", d, "a dict with a 'type' key, e.g. {'type': 'WN', 'sigma2': 1e-6}")
        name = str(d["type"]).upper()
        name = "AR1" if name == "GM" else name
        if name not in PROCESS_TYPES:
            raise bad_input("Process.from_dict", "type", d["type"], f"one of {', '.join(PROCESS_TYPES)}")
        target = PROCESS_TYPES[name]
        if cls is not Process and target is not cls:
            raise bad_input(f"{cls.name}.from_dict", "type", d["type"], cls.name)
        return target(**{k: v for k, v in d.items() if k != "type"})

    def to_string(self) -> str:
        """`"AR1(phi=0.99, sigma2=1e-09)"` (shortest exact float repr), read back by `parse_model`."""
        inner = ", ".join(f"{k}={_plain(v)!r}" for k, v in self.params.items() if v is not None)
        return f"{self.name}({inner})" if inner else self.name


_POS = (0.0, math.inf, False, True)  # [0, inf)


class WN(Process):
    """White noise: per-sample variance sigma2 (unit^2). IEEE-952 N (angle/velocity random walk): N^2 = sigma2/f."""

    name, param_names, n_states = "WN", ("sigma2",), 0
    bounds = {"sigma2": _POS}

    def _haar_wv(self, tau):
        return self._p("sigma2", "computing its wavelet variance") / tau

    def ieee952(self, freq):
        """Random-walk coefficient N (unit/sqrt(Hz), e.g. rad/s/sqrt(Hz) = rad/sqrt(s)) at rate `freq` (Hz)."""
        _positive("WN.ieee952", "freq", freq)
        return _like_inputs(torch.sqrt(self._p("sigma2", "converting it") / _t(freq)), self.sigma2, freq)

    @classmethod
    def from_ieee(cls, N, freq) -> "WN":
        """WN with N^2 / tau_s Allan variance: sigma2 = N^2 f."""
        _positive("WN.from_ieee", "freq", freq)
        _positive("WN.from_ieee", "N", N, allow_zero=True)
        return cls(_like_inputs(_t(N) ** 2 * _t(freq), N, freq))


class QN(Process):
    """Quantisation noise (MA(1) of the module docstring), q2 in unit^2. IEEE-952 Q (unit*s): Q^2 = q2/f^2."""

    name, param_names, n_states = "QN", ("q2",), 1
    bounds = {"q2": _POS}

    def _haar_wv(self, tau):
        return 6.0 * self._p("q2", "computing its wavelet variance") / tau**2

    def ieee952(self, freq):
        """Quantisation coefficient Q (unit*s, e.g. rad for a gyro) at rate `freq` (Hz)."""
        _positive("QN.ieee952", "freq", freq)
        return _like_inputs(torch.sqrt(self._p("q2", "converting it")) / _t(freq), self.q2, freq)

    @classmethod
    def from_ieee(cls, Q, freq) -> "QN":
        """QN with 3 Q^2 / tau_s^2 Allan variance: q2 = (Q f)^2."""
        _positive("QN.from_ieee", "freq", freq)
        _positive("QN.from_ieee", "Q", Q, allow_zero=True)
        return cls(_like_inputs((_t(Q) * _t(freq)) ** 2, Q, freq))


class RW(Process):
    """Random walk, innovation variance gamma2 (unit^2) per sample. IEEE-952 K (rate random walk): K^2 = gamma2 f."""

    name, param_names, n_states = "RW", ("gamma2",), 1
    bounds = {"gamma2": _POS}

    def _haar_wv(self, tau):
        return self._p("gamma2", "computing its wavelet variance") * (tau**2 + 2.0) / (12.0 * tau)

    def ieee952(self, freq):
        """Rate random-walk coefficient K (unit*sqrt(Hz), e.g. rad/s/sqrt(s)) at rate `freq` (Hz)."""
        _positive("RW.ieee952", "freq", freq)
        return _like_inputs(torch.sqrt(self._p("gamma2", "converting it") * _t(freq)), self.gamma2, freq)

    @classmethod
    def from_ieee(cls, K, freq) -> "RW":
        """RW with K^2 tau_s / 3 Allan variance at long clusters: gamma2 = K^2 / f."""
        _positive("RW.from_ieee", "freq", freq)
        _positive("RW.from_ieee", "K", K, allow_zero=True)
        return cls(_like_inputs(_t(K) ** 2 / _t(freq), K, freq))


class DR(Process):
    """Deterministic drift, omega (unit) per sample. IEEE-952 rate ramp R (unit/s): R = omega f."""

    name, param_names, n_states = "DR", ("omega",), 1
    bounds = {"omega": (-math.inf, math.inf, True, True)}

    def _haar_wv(self, tau):
        return self._p("omega", "computing its wavelet variance") ** 2 * tau**2 / 16.0

    def ieee952(self, freq):
        """Rate-ramp coefficient R (unit/s, e.g. rad/s^2) at rate `freq` (Hz)."""
        _positive("DR.ieee952", "freq", freq)
        return _like_inputs(self._p("omega", "converting it") * _t(freq), self.omega, freq)

    @classmethod
    def from_ieee(cls, R, freq) -> "DR":
        """DR with R^2 tau_s^2 / 2 Allan variance: omega = R / f."""
        _positive("DR.from_ieee", "freq", freq)
        _check("DR.from_ieee", "R", R, -math.inf, math.inf, True, True)
        return cls(_like_inputs(_t(R) / _t(freq), R, freq))


class AR1(Process):
    """First-order autoregression (discrete Gauss-Markov): phi in [0, 1), innovation variance sigma2 (unit^2).

    Continuous form (paper eq. 11) at rate f: phi = exp(-1/(tau_c f)), sigma2 = q tau_c / 2 (1 - exp(-2/(tau_c f)))
    with correlation time tau_c (s) and driving white-noise PSD q (unit^2/s); stationary variance q tau_c / 2.
    """

    name, param_names, n_states = "AR1", ("phi", "sigma2"), 1
    bounds = {"phi": (0.0, 1.0, False, True), "sigma2": _POS}

    def _haar_wv(self, tau):
        what = "computing its wavelet variance"
        return _ar1_haar_wv(self._p("phi", what), self._p("sigma2", what), tau / 2.0)

    @property
    def variance(self):
        """Stationary variance sigma2 / (1 - phi^2) (unit^2)."""
        phi, s2 = self._p("phi", "computing its variance"), self._p("sigma2", "computing its variance")
        return _like_inputs(s2 / (1.0 - phi**2), self.phi, self.sigma2)

    def tau_c(self, freq):
        """Correlation time -1 / (f log phi) (s) at rate `freq` (Hz); 0 for phi = 0."""
        _positive("AR1.tau_c", "freq", freq)
        return _like_inputs(-1.0 / (_t(freq) * torch.log(self._p("phi", "converting it"))), self.phi, freq)

    def psd(self, freq):
        """PSD q = 2 variance / tau_c (unit^2/s) of the continuous driving noise (inf for phi = 0)."""
        _positive("AR1.psd", "freq", freq)
        phi, s2 = self._p("phi", "converting it"), self._p("sigma2", "converting it")
        tau = -1.0 / (_t(freq) * torch.log(phi))
        return _like_inputs(2.0 * s2 / ((1.0 - phi**2) * tau), self.phi, self.sigma2, freq)

    @classmethod
    def _phi_from_tau(cls, where: str, tau_c, freq) -> tuple[torch.Tensor, torch.Tensor]:
        _positive(where, "tau_c", tau_c)
        _positive(where, "freq", freq)
        x = 1.0 / (_t(tau_c) * _t(freq))
        return torch.exp(-x), -torch.expm1(-2.0 * x)  # phi, 1 - phi^2

    @classmethod
    def from_tau_variance(cls, tau_c, variance, freq) -> "AR1":
        """AR1 with correlation time `tau_c` (s) and stationary variance `variance` (unit^2) at `freq` (Hz)."""
        _positive("AR1.from_tau_variance", "variance", variance, allow_zero=True)
        phi, one_m = cls._phi_from_tau("AR1.from_tau_variance", tau_c, freq)
        return cls(_like_inputs(phi, tau_c, freq), _like_inputs(_t(variance) * one_m, tau_c, variance, freq))

    @classmethod
    def from_tau_psd(cls, tau_c, q, freq) -> "AR1":
        """AR1 from correlation time `tau_c` (s) and driving PSD `q` (unit^2/s) at `freq` (Hz), paper eq. (11)."""
        _positive("AR1.from_tau_psd", "q", q, allow_zero=True)
        phi, one_m = cls._phi_from_tau("AR1.from_tau_psd", tau_c, freq)
        sigma2 = _t(q) * _t(tau_c) / 2.0 * one_m
        return cls(_like_inputs(phi, tau_c, freq), _like_inputs(sigma2, tau_c, q, freq))


class RC(Process):
    """Random constant (turn-on bias) of variance sigma2 (unit^2); invisible to the wavelet variance."""

    name, param_names, n_states = "RC", ("sigma2",), 1
    bounds = {"sigma2": _POS}

    def _haar_wv(self, tau):
        return self._p("sigma2", "computing its wavelet variance") * torch.zeros_like(tau)


PROCESS_TYPES: dict[str, type[Process]] = {c.name: c for c in (WN, QN, RW, DR, AR1, RC)}


# ------------------------------------------------------------------------------------------------------ sums
class Sum:
    """A sum of independent processes: the error model of one sensor channel."""

    def __init__(self, terms: Iterable[Process]):
        terms = tuple(terms)
        for t in terms:
            if not isinstance(t, Process):
                raise bad_input("Sum", "term", t, "a process (WN, QN, RW, DR, AR1, RC)")
        self.terms = terms

    def __add__(self, other) -> "Sum":
        if isinstance(other, Process):
            return Sum(self.terms + (other,))
        if isinstance(other, Sum):
            return Sum(self.terms + other.terms)
        return NotImplemented

    def __radd__(self, other):
        if other == 0:
            return self
        return NotImplemented

    def __iter__(self):
        return iter(self.terms)

    def __len__(self):
        return len(self.terms)

    def __eq__(self, other):
        return isinstance(other, Sum) and self.terms == other.terms

    def __hash__(self):
        return hash(self.terms)

    def __repr__(self):
        return " + ".join(repr(t) for t in self.terms) if self.terms else "Sum([])"

    @property
    def is_set(self) -> bool:
        return all(t.is_set for t in self.terms)

    @property
    def n_states(self) -> int:
        return sum(t.n_states for t in self.terms)

    def haar_wv(self, tau) -> torch.Tensor:
        """Haar WV (unit^2, shape of `tau`) of the sum: the sum of the terms' WVs."""
        t = _scales(tau, "Sum.haar_wv", "tau", even=True)
        return sum((p._haar_wv(t) for p in self.terms), torch.zeros_like(t))

    def allan_variance(self, m) -> torch.Tensor:
        """Allan variance (unit^2, shape of `m`) at cluster sizes `m` (samples): AV(m) = 2 WV(2m)."""
        t = _scales(m, "Sum.allan_variance", "m", even=False)
        return 2.0 * sum((p._haar_wv(2.0 * t) for p in self.terms), torch.zeros_like(t))

    def to_dict(self) -> dict:
        return {"terms": [p.to_dict() for p in self.terms]}

    @classmethod
    def from_dict(cls, d: dict) -> "Sum":
        if not isinstance(d, dict) or not isinstance(d.get("terms"), list):
            raise bad_input("Sum.from_dict", "d", d, "a dict {'terms': [process dicts]}")
        return cls(Process.from_dict(p) for p in d["terms"])

    def to_string(self) -> str:
        """`"WN(sigma2=1e-06) + AR1(phi=0.99, sigma2=1e-09)"`, read back exactly by `parse_model`."""
        return " + ".join(p.to_string() for p in self.terms)

    def sampler(self, ids, seed: int, tag: str, dtype=torch.float64, device="cpu", stationary: bool = True,
                horizon: int | None = None) -> "ProcessStream":
        """Streaming realisations of replicates `ids`: `.next(T)` returns (B, T) in the process unit.

        See `SensorModel.sampler` for the arguments and the reproducibility guarantees.
        """
        return ProcessStream([self], ids, seed, tag, dtype, device, stationary, horizon, squeeze=True)

    def sample(self, ids, T: int, seed: int, tag: str = "sample", dtype=torch.float64, device="cpu",
               stationary: bool = True) -> torch.Tensor:
        """One-shot realisations (B, T); `ids` is a number of series (ids 0..n-1) or a list of replicate ids."""
        return self.sampler(_ids_or_count(ids), seed, tag, dtype, device, stationary, horizon=T).next(T)


def as_sum(model) -> Sum:
    if isinstance(model, Sum):
        return model
    if isinstance(model, Process):
        return Sum([model])
    if isinstance(model, str):
        return parse_model(model)
    raise bad_input("", "model", model, "a process, a sum of processes or a model string")


@dataclass(frozen=True)
class SensorModel:
    """Error models of a 3-axis sensor: `axes` holds one `Sum` per axis (x, y, z of the body frame).

    Built from one model for all axes (a `Sum`, a process or a model string) or three of them (a list, or a
    string with three models separated by ';').
    """

    axes: tuple

    def __init__(self, model: "Sum | Process | str | Sequence"):
        if isinstance(model, str) and ";" in model:
            model = [m for m in model.split(";")]
        if isinstance(model, (list, tuple)):
            if len(model) != 3:
                raise bad_input("SensorModel", "axes", len(model), "one model for all axes, or exactly 3")
            axes = tuple(as_sum(m) for m in model)
        else:
            axes = (as_sum(model),) * 3
        object.__setattr__(self, "axes", axes)

    def __repr__(self):
        if self.axes[0] == self.axes[1] == self.axes[2]:
            return f"SensorModel({self.axes[0]!r})"
        return f"SensorModel([{', '.join(repr(a) for a in self.axes)}])"

    @property
    def n_states(self) -> int:
        return sum(a.n_states for a in self.axes)

    @property
    def is_set(self) -> bool:
        return all(a.is_set for a in self.axes)

    def haar_wv(self, tau) -> torch.Tensor:
        """Haar WV per axis (3, *tau.shape) in unit^2."""
        return torch.stack([a.haar_wv(tau) for a in self.axes])

    def allan_variance(self, m) -> torch.Tensor:
        """Allan variance per axis (3, *m.shape) in unit^2."""
        return torch.stack([a.allan_variance(m) for a in self.axes])

    def to_dict(self) -> dict:
        return {"axes": [a.to_dict() for a in self.axes]}

    @classmethod
    def from_dict(cls, d: dict) -> "SensorModel":
        if not isinstance(d, dict) or not isinstance(d.get("axes"), list) or len(d["axes"]) != 3:
            raise bad_input("SensorModel.from_dict", "d", d, "a dict {'axes': [3 sum dicts]}")
        return cls([Sum.from_dict(a) for a in d["axes"]])

    def to_string(self) -> str:
        """One model string when the axes agree, else three separated by '; ' (both read by `SensorModel`)."""
        if self.axes[0] == self.axes[1] == self.axes[2]:
            return self.axes[0].to_string()
        return "; ".join(a.to_string() for a in self.axes)

    def sampler(self, ids, seed: int, tag: str, dtype=torch.float64, device="cpu", stationary: bool = True,
                horizon: int | None = None) -> "ProcessStream":
        """Streaming realisations of replicates `ids`: `.next(T)` returns (B, T, 3) in the sensor unit.

        ids: replicate ids (non-negative ints); B = len(ids). seed, tag: name the random streams (module
        docstring); the three axes are independent. stationary: AR1 terms start from their stationary law
        (False: x_{-1} = 0); RW and DR start at 0, RC is drawn once, QN is always the stationary MA(1).
        horizon: the number of samples that will be asked for, a hint that lets the stream work ahead in
        larger blocks (never past it). Replicate i's values are the same, bit for bit, whatever the batch
        composition, the chunk lengths passed to `next` and `horizon`.
        """
        return ProcessStream(list(self.axes), ids, seed, tag, dtype, device, stationary, horizon, squeeze=False)

    def sample(self, ids, T: int, seed: int, tag: str = "sample", dtype=torch.float64, device="cpu",
               stationary: bool = True) -> torch.Tensor:
        """One-shot realisations (B, T, 3); `ids` is a number of series (ids 0..n-1) or a list of ids."""
        return self.sampler(_ids_or_count(ids), seed, tag, dtype, device, stationary, horizon=T).next(T)


def parse_model(text: str) -> Sum:
    """Parse `"WN + 2*AR1"` or `"WN(sigma2=1e-6) + AR1(phi=0.99, sigma2=1e-9)"` into a `Sum`."""
    import re

    if not isinstance(text, str) or not text.strip():
        raise bad_input("model string", "text", text, "e.g. 'WN + 2*AR1' or 'WN(sigma2=1e-6) + RW(gamma2=1e-12)'")
    terms: list[Process] = []
    # split on '+' that is not inside parentheses or an exponent like 1e+5
    parts, depth, cur = [], 0, ""
    for i, ch in enumerate(text):
        if ch == "(":
            depth += 1
        elif ch == ")":
            depth -= 1
        if ch == "+" and depth == 0 and not (cur.rstrip()[-1:].lower() == "e" and cur.rstrip()[-2:-1].isdigit()):
            parts.append(cur)
            cur = ""
        else:
            cur += ch
    parts.append(cur)
    pat = re.compile(r"^\s*(?:(\d+)\s*\*\s*)?([A-Za-z0-9]+)\s*(?:\((.*)\))?\s*$")
    for part in parts:
        m = pat.match(part)
        if not m:
            raise bad_input(f"model string {text!r}", "term", part.strip(), "[k*]NAME[(param=value, ...)]")
        count, name, args = int(m.group(1) or 1), m.group(2).upper(), m.group(3)
        if name == "GM":
            name = "AR1"
        if name not in PROCESS_TYPES:
            raise bad_input(f"model string {text!r}", "process", m.group(2), f"one of {', '.join(PROCESS_TYPES)}")
        cls = PROCESS_TYPES[name]
        pos, kw = [], {}
        if args and args.strip():
            for a in args.split(","):
                if "=" in a:
                    k, v = a.split("=", 1)
                    kw[k.strip()] = _num(v, text)
                else:
                    pos.append(_num(a, text))
        terms.extend([cls(*pos, **kw)] * count)
    return Sum(terms)


def _num(s: str, text: str) -> float:
    try:
        return float(s)
    except ValueError:
        raise bad_input(f"model string {text!r}", "parameter", s.strip(), "a number") from None


# -------------------------------------------------------------------------------------------------- sampling
_K1 = 64  # inner block: sequential steps vectorised over all inner blocks
_K2 = 64  # inner blocks per block
BLOCK = _K1 * _K2  # recursion block (samples), aligned to absolute time
_UNIT = 1 << 22  # normals generated per work unit on the CPU (memory bound: 32 MiB in float64, cache-sized)
_UNIT_DEVICE = 1 << 27  # on a GPU (1 GiB): each unit's scan is ~400 kernel launches, so units must be large


def check_ids(ids, where: str) -> list[int]:
    """Replicate ids as a list of non-negative ints (from a sequence, range or 1-D tensor/array)."""
    if hasattr(ids, "tolist") and not isinstance(ids, (list, tuple)):
        ids = ids.tolist()
    if isinstance(ids, (int, str, bytes)) or not isinstance(ids, Iterable):
        raise bad_input(where, "ids", ids, "a sequence of non-negative replicate ids")
    out = []
    for i in ids:
        try:
            if isinstance(i, bool):
                raise TypeError
            v = operator.index(i)
        except TypeError:
            raise bad_input(where, "ids", i, "non-negative integer replicate ids") from None
        if v < 0:
            raise bad_input(where, "ids", v, "non-negative integer replicate ids")
        out.append(v)
    return out


def _ids_or_count(ids):
    if isinstance(ids, int) and not isinstance(ids, bool):
        if ids < 0:
            raise bad_input("sample", "n_series", ids, "a non-negative number of series or a list of ids")
        return list(range(ids))
    return ids


def _powers(base: torch.Tensor, n: int) -> torch.Tensor:
    """(n + 1, R) powers base^0 .. base^n by doubling: elementwise products only, about log2(n) roundings."""
    p = torch.empty((n + 1,) + base.shape, dtype=base.dtype, device=base.device)
    p[0] = 1.0
    if n >= 1:
        p[1] = base
    m = 1
    while m < n:
        hi = min(2 * m, n)
        torch.mul(p[1 : hi - m + 1], p[m], out=p[m + 1 : hi + 1])
        m = hi
    return p


class _Ops:
    """The few array operations of the sampler, for numpy arrays (CPU) or torch tensors (other devices).

    numpy runs the CPU work on the calling thread: these are many medium-sized elementwise ops, which torch's
    intra-op threads slow down badly when other processes share the cores (`_ops_for` picks the backend). Both
    backends round each IEEE multiply and add the same way, so the results are identical bit for bit.
    """

    def __init__(self, numpy_backend: bool):
        self.np = numpy_backend
        self.mul = np.multiply if numpy_backend else torch.mul
        self.add = np.add if numpy_backend else torch.add
        self.sub = np.subtract if numpy_backend else torch.sub
        self.empty_like = np.empty_like if numpy_backend else torch.empty_like

    def wrap(self, t: torch.Tensor):
        """The backend's array for tensor `t`, sharing its memory (a numpy view of a CPU tensor, or `t`)."""
        return t.numpy() if self.np else t

    def cast(self, a, like):
        """`a` in the dtype of `like`."""
        return a.astype(like.dtype, copy=False) if self.np else a.to(like.dtype)

    def tile(self, a, reps: int):
        """(N, reps * M) copies of the rows of `a` (N, M) laid end to end."""
        return np.tile(a, (1, reps)) if self.np else a.repeat(1, reps)

    def permuted(self, a, dims):
        """A contiguous copy of `a` with its axes in the order `dims` (a copy even where a view would do)."""
        if self.np:
            return np.array(a.transpose(dims), order="C", copy=True)
        return a.permute(dims).clone(memory_format=torch.contiguous_format)

    def step_major(self, zv):
        """(K1, Bg, n, K2, R) lanes of the blocks zv (Bg, n, K2, K1, R): a contiguous copy for numpy, whose ops
        are slow along short strided rows; a view for torch, which handles them well and saves the copy."""
        return self.permuted(zv, (3, 0, 1, 2, 4)) if self.np else zv.permute(3, 0, 1, 2, 4)

    def view(self, a, shape):
        """`a` reshaped without a copy (an error if that is impossible), so that writes reach `a`."""
        return np.reshape(a, shape, copy=False) if self.np else a.view(shape)


_NUMPY_OPS, _TORCH_OPS = _Ops(True), _Ops(False)


def _ops_for(device: torch.device) -> _Ops:
    # single-threaded torch is a little faster than numpy on these strided ops; with several intra-op threads
    # it is much slower as soon as other processes compete for the cores
    return _NUMPY_OPS if device.type == "cpu" and torch.get_num_threads() > 1 else _TORCH_OPS


def _ar_scan(z, R: int, p1, psub, xi, scale):
    """Run x_t = phi x_{t-1} + z_t on channels [0, R) of z (Bg, n*BLOCK, C), from states xi (Bg, R), and write
    scale * x_t (scale: (R,)) in their place.

    All arrays are numpy arrays or all torch tensors. p1 (K1 + 1, R): phi^k; psub (K2 + 1, R): phi^(K1 j).
    Returns the state x at the end (Bg, R). Time is cut into BLOCK-aligned blocks of K2 inner blocks of K1
    samples: (1) the zero-state recursion inside every inner block, stepping k = 1..K1-1 over all inner blocks
    at once; (2) the same across inner blocks with phi^K1; (3) block to block, sequentially, with phi^BLOCK;
    (4) each sample adds phi^(k+1) times the state entering its inner block. Every step is an elementwise
    multiply or add, so each sample's result is independent of how many blocks and replicates are processed
    together. numpy works on a step-major copy of the lanes (`_Ops.step_major`) and multiplies by powers laid
    out like its rows, so that its ops run along long contiguous rows.
    """
    ops = _NUMPY_OPS if isinstance(z, np.ndarray) else _TORCH_OPS
    mul, add = ops.mul, ops.add
    Bg, nS, C = z.shape
    n = nS // BLOCK
    zv = ops.view(z, (Bg, n, _K2, _K1, C))[..., :R]
    e = ops.step_major(zv)  # (K1, Bg, n, K2, R)
    p1_rows = ops.tile(p1, _K2).reshape(_K1 + 1, _K2, R)  # phi^k for each sample of one step of (1) and (4)
    tmp = ops.permuted(e[0], (0, 1, 2, 3))  # scratch (Bg, n, K2, R)
    for k in range(1, _K1):
        mul(e[k - 1], p1_rows[1], out=tmp)
        add(e[k], tmp, out=e[k])
    v = ops.permuted(e[_K1 - 1], (2, 0, 1, 3))  # (K2, Bg, n, R) inner-block end values
    tmp2 = ops.empty_like(v[0])
    for j in range(1, _K2):
        mul(v[j - 1], psub[1], out=tmp2)
        add(v[j], tmp2, out=v[j])
    s_in = ops.empty_like(v[0])  # (Bg, n, R) state entering each block
    s = xi
    for i in range(n):
        s_in[:, i] = s
        s = mul(s, psub[_K2])
        add(s, v[_K2 - 1, :, i], out=s)
    g = ops.empty_like(v)  # (K2, Bg, n, R) state entering each inner block
    g[0] = s_in
    mul(psub[1:_K2].reshape(_K2 - 1, 1, 1, R), s_in, out=g[1:])
    add(g[1:], v[:-1], out=g[1:])
    g = ops.permuted(g, (1, 2, 0, 3))  # (Bg, n, K2, R)
    scale_rows = ops.tile(scale.reshape(1, R), _K2).reshape(_K2, R)
    for k in range(_K1):  # writes the results back into z (in place where e is a view of z)
        mul(g, p1_rows[k + 1], out=tmp)
        add(e[k], tmp, out=tmp)
        mul(tmp, scale_rows, out=zv[:, :, :, k])
    return s


class _Plan:
    """Channel layout and constants of per-axis sums.

    Channels are numbered position-major (term 0 of every axis, then term 1, ...), so that the same term of
    identically structured axes occupies consecutive channels and is applied to all axes in one operation.
    `groups` lists, position by position, (kind, runs) with runs (axis0, axis1, index0) of consecutive axes
    whose table entries (and channels) are consecutive; each axis is thus summed in its term order.
    """

    KINDS = ("rec", "wn", "qn", "dr", "rc")

    def __init__(self, axes: list[Sum]):
        for a in axes:
            for p in a.terms:
                if not p.is_set:
                    raise TorchinsError(f"{p!r}: all parameters must be set before sampling (got {a!r})")
        self.rec_phi, self.rec_sigma, self.rec_init = [], [], []
        self.wn_ch, self.wn_sigma, self.qn_ch, self.qn_init, self.qn_scale = [], [], [], [], []
        self.dr_omega, self.rc_init, self.rc_sigma = [], [], []
        members = []  # (position, kind, axis, table index)
        n_init = 0
        depth = max((len(a.terms) for a in axes), default=0)
        for k in range(depth):
            for ax, a in enumerate(axes):
                if k >= len(a.terms):
                    continue
                p = a.terms[k]
                if isinstance(p, AR1):
                    kind, i = "rec", len(self.rec_phi)
                    self.rec_phi.append(p._float("phi", "sampling"))
                    self.rec_sigma.append(math.sqrt(p._float("sigma2", "sampling")))
                    self.rec_init.append(n_init)
                    n_init += 1
                elif isinstance(p, RW):
                    kind, i = "rec", len(self.rec_phi)
                    self.rec_phi.append(1.0)
                    self.rec_sigma.append(math.sqrt(p._float("gamma2", "sampling")))
                    self.rec_init.append(None)
                elif isinstance(p, WN):
                    kind, i = "wn", len(self.wn_sigma)
                    self.wn_sigma.append(math.sqrt(p._float("sigma2", "sampling")))
                elif isinstance(p, QN):
                    kind, i = "qn", len(self.qn_scale)
                    self.qn_scale.append(math.sqrt(p._float("q2", "sampling")))
                    self.qn_init.append(n_init)
                    n_init += 1
                elif isinstance(p, DR):
                    kind, i = "dr", len(self.dr_omega)
                    self.dr_omega.append(p._float("omega", "sampling"))
                elif isinstance(p, RC):
                    kind, i = "rc", len(self.rc_sigma)
                    self.rc_sigma.append(math.sqrt(p._float("sigma2", "sampling")))
                    self.rc_init.append(n_init)
                    n_init += 1
                else:  # pragma: no cover - Sum only holds the six process types
                    raise bad_input("sampler", "term", p, "WN, QN, RW, DR, AR1 or RC")
                members.append((k, kind, ax, i))
        self.n_rec = len(self.rec_phi)
        # WN and QN innovations follow the recursive lanes, in the same traversal order
        n_other = 0
        order = sorted((m for m in members if m[1] in ("wn", "qn")), key=lambda m: (m[0], m[2]))
        for _, kind, _, _ in order:
            (self.wn_ch if kind == "wn" else self.qn_ch).append(self.n_rec + n_other)
            n_other += 1
        self.n_innov, self.n_init = self.n_rec + n_other, n_init
        self.groups = []
        for k in range(depth):
            for kind in self.KINDS:
                ms = [(ax, i) for (kk, kd, ax, i) in members if kk == k and kd == kind]
                runs = []
                for ax, i in ms:
                    if runs and runs[-1][1] == ax and runs[-1][2] + (ax - runs[-1][0]) == i:
                        runs[-1][1] = ax + 1
                    else:
                        runs.append([ax, ax + 1, i])
                if runs:
                    self.groups.append((kind, [tuple(r) for r in runs]))


class ProcessStream:
    """Streaming sampler of per-axis sums for replicates `ids` (made by `Sum.sampler`/`SensorModel.sampler`).

    `next(T)` returns the next T samples, (B, T, n_axes) or (B, T) for a single `Sum`; `t` counts the samples
    returned so far. Work proceeds in BLOCK-aligned blocks; values computed ahead wait in a buffer.
    """

    def __init__(self, axes: list[Sum], ids, seed: int, tag: str, dtype, device, stationary: bool,
                 horizon: int | None, squeeze: bool):
        self.ids = tuple(check_ids(ids, "sampler"))
        self.seed = check_seed(seed)
        if not isinstance(tag, str) or not tag:
            raise bad_input("sampler", "tag", tag, "a non-empty string naming the random stream")
        if dtype not in (torch.float64, torch.float32):
            raise bad_input("sampler", "dtype", dtype, "torch.float64 or torch.float32")
        if horizon is not None and (isinstance(horizon, bool) or not isinstance(horizon, int) or horizon < 0):
            raise bad_input("sampler", "horizon", horizon, "None or a non-negative number of samples")
        self.tag, self.dtype, self.device = tag, dtype, torch.device(device)
        self.stationary, self.horizon, self._squeeze = bool(stationary), horizon, squeeze
        self.plan = plan = _Plan(axes)
        self.n_axes = len(axes)
        self.t = 0  # samples returned
        self._computed = 0  # samples computed (a multiple of BLOCK)
        self._buf = None
        self._pos = 0
        B, kw = len(self.ids), dict(dtype=dtype, device=self.device)
        self._innov = NormalStream(seed, tag, plan.n_innov) if plan.n_innov else None
        z0 = NormalStream(seed, tag, plan.n_init).initial(self.ids, **kw) if plan.n_init else None
        phi = torch.tensor(plan.rec_phi, **kw)
        self._p1 = _powers(phi, _K1)
        self._psub = _powers(self._p1[_K1], _K2)
        self._sig = torch.tensor(plan.rec_sigma, **kw)
        self._wn = torch.tensor(plan.wn_sigma, **kw)
        self._qn = torch.tensor(plan.qn_scale, **kw)
        self._dr = torch.tensor(plan.dr_omega, dtype=torch.float64, device=self.device)
        self._xi = torch.zeros(B, plan.n_rec, **kw)  # recursion states in units of the innovation sd
        for r, c in enumerate(plan.rec_init):
            if c is not None and self.stationary:
                self._xi[:, r] = z0[:, c] / math.sqrt(1.0 - plan.rec_phi[r] ** 2)
        self._qn_prev = torch.zeros(B, len(plan.qn_init), **kw)  # u_{t-1} of each QN term
        self._rc = torch.zeros(B, len(plan.rc_init), **kw)  # value of each RC term
        for j, c in enumerate(plan.qn_init):
            self._qn_prev[:, j] = z0[:, c]
        for j, c in enumerate(plan.rc_init):
            torch.mul(z0[:, c], plan.rc_sigma[j], out=self._rc[:, j])
        self._native = None
        if self.device.type == "cpu" and dtype == torch.float64 and native_library() is not None:
            from .native.sampling import NativeSampler

            self._native = NativeSampler(plan, self.n_axes, BLOCK)

    @property
    def batch_size(self) -> int:
        return len(self.ids)

    def next(self, T: int) -> torch.Tensor:
        """The next `T` samples: (B, T, n_axes), or (B, T) from `Sum.sampler`, in dtype on device."""
        if isinstance(T, bool) or not isinstance(T, int) or T < 0:
            raise bad_input("sampler.next", "T", T, "a non-negative number of samples")
        pieces, need = [], T
        while need > 0:
            if self._buf is None or self._pos == self._buf.shape[1]:
                self._refill(need)
            take = min(need, self._buf.shape[1] - self._pos)
            pieces.append(self._buf[:, self._pos : self._pos + take])
            self._pos += take
            need -= take
        self.t += T
        if not pieces:
            out = torch.empty(len(self.ids), 0, self.n_axes, dtype=self.dtype, device=self.device)
        elif len(pieces) == 1:
            out = pieces[0] if pieces[0].shape[1] == self._buf.shape[1] else pieces[0].clone()
        else:
            out = torch.cat(pieces, 1)
        return out[..., 0] if self._squeeze else out

    def _refill(self, need: int):
        B, C = len(self.ids), max(self.plan.n_innov, 1)
        unit = _UNIT if self.device.type == "cpu" else _UNIT_DEVICE
        n_max = max(1, unit // (max(B, 1) * BLOCK * C))
        want = need
        if self.horizon is not None:
            want = max(need, self.horizon - self._computed)
        n = min(n_max, -(-want // BLOCK))
        rows = max(1, unit // (n * BLOCK * C))  # replicates per work unit
        length = n * BLOCK
        if self._native is not None:
            # the compiled sampler keeps no normals and works at any offset: the whole request is one unit
            # (its buffer is what `next` returns), nothing past the horizon is computed
            length, rows = max(length, -(-need // BLOCK) * BLOCK), B
            if self.horizon is not None:
                length = min(length, want)
        keep = length
        if self._native is None and self.horizon is not None and 0 < self.horizon - self._computed < length:
            # the scan computes whole blocks, but nothing past the horizon is read: it is not stored (on a GPU,
            # a block of a million replicates would be 100 GB)
            keep = self.horizon - self._computed
        shape = (B, keep, self.n_axes)
        if _ops_for(self.device) is _NUMPY_OPS:  # keeps torch's intra-op threads out of the CPU path
            buf = torch.from_numpy(np.zeros(shape, dtype=np.float64 if self.dtype == torch.float64 else np.float32))
        else:
            buf = torch.zeros(shape, dtype=self.dtype, device=self.device)
        for r0 in range(0, B, rows):
            self._compute(buf[r0 : r0 + rows], r0, self._computed, length)
        self._computed += length
        self._buf, self._pos = buf, 0

    def _compute_native(self, out: torch.Tensor, rows: slice, t0: int):
        """`_compute` by the compiled sampler: its own normals (`NormalStream` keys), sequential recursions,
        over torch's intra-op thread count (`NativeSampler.add`; the values do not depend on it)."""
        ids = self.ids[rows]
        nS = out.shape[1]
        keys = self._innov.block_keys(ids, t0, nS) if self._innov is not None else np.zeros((len(ids), 1), np.uint64)
        parts = [np.ascontiguousarray(a[rows].numpy()) for a in (self._xi, self._qn_prev, self._rc)]
        # (the kernels' pointer() checks that every array, the output buffer included, is C-contiguous)
        self._native.add(keys, t0, nS, *parts, out.numpy(), threads=torch.get_num_threads())
        self._xi[rows] = torch.from_numpy(parts[0])
        self._qn_prev[rows] = torch.from_numpy(parts[1])

    def _compute(self, out: torch.Tensor, r0: int, t0: int, n_scan: int | None = None):
        """Add samples [t0, t0 + nS) of replicates ids[r0:r0 + Bg] into `out` (Bg, nS, n_axes), zero on entry;
        advances their states (past n_scan >= nS samples, whole blocks, of which the first nS are kept). With
        several torch threads on CPU the work runs in numpy on views of the same memory (see `_Ops`)."""
        plan = self.plan
        Bg, nS = out.shape[0], out.shape[1]
        rows = slice(r0, r0 + Bg)
        if self._native is not None:
            self._compute_native(out, rows, t0)
            return
        n_scan = nS if n_scan is None else n_scan
        z = self._innov.normal(self.ids[rows], t0, n_scan, dtype=self.dtype, device=self.device) if plan.n_innov \
            else None
        ops = _ops_for(self.device)
        a = ops.wrap
        out, xi, qn_prev, rc = a(out), a(self._xi), a(self._qn_prev), a(self._rc)
        z = a(z) if z is not None else None
        mul, add = ops.mul, ops.add
        R = plan.n_rec
        if R:
            xi[rows] = _ar_scan(z, R, a(self._p1), a(self._psub), xi[rows], a(self._sig))
        z = z[:, :nS] if z is not None else None
        for kind, runs in plan.groups:
            for a0, a1, i0 in runs:
                i1 = i0 + a1 - a0
                oa = out[:, :, a0:a1]
                if kind == "rec":
                    add(oa, z[:, :, i0:i1], out=oa)
                elif kind == "wn":
                    c0 = plan.wn_ch[i0]
                    add(oa, mul(z[:, :, c0 : c0 + a1 - a0], a(self._wn[i0:i1])), out=oa)
                elif kind == "qn":
                    c0 = plan.qn_ch[i0]
                    u = z[:, :, c0 : c0 + a1 - a0]
                    d = ops.empty_like(oa)
                    ops.sub(u[:, :1], qn_prev[rows, None, i0:i1], out=d[:, :1])
                    ops.sub(u[:, 1:], u[:, :-1], out=d[:, 1:])
                    mul(d, a(self._qn[i0:i1]), out=d)
                    add(oa, d, out=oa)
                    qn_prev[rows, i0:i1] = u[:, -1]
                elif kind == "dr":
                    steps = a(torch.arange(t0 + 1, t0 + nS + 1, dtype=torch.float64, device=self.device))
                    add(oa, ops.cast(mul(steps[:, None], a(self._dr[i0:i1])), oa), out=oa)
                else:  # rc
                    add(oa, rc[rows, None, i0:i1], out=oa)
