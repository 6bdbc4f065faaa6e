"""The process protocol: what every elementary noise process supplies to the rest of torchins.

A process is defined in the discrete, per-sample parameterisation at the sensor rate (sample index t = 0, 1,
...; see the package docstring). Its class declares

- ``name``, ``param_names``, ``bounds`` (validated on construction), ``transforms`` (per parameter, the map to
  an unconstrained real used by optimisers: "log" for amplitudes, "logit" for values in (0, 1), "identity");
- ``n_states`` and `state_block`: its rows of the filter's augmented state in the exact discrete form of
  `torchins.statespace` (transition phi, process noise q, its cross-covariance with the channel's white noise,
  measurement coefficient c, drift, initial mean and variance), plus any white noise it adds to its channel;
- `sampler_term`: how the truth generator draws it, as one of the sampler's linear primitives (`Recursion`,
  `White`, `Difference`, `Ramp`, `Constant`), and ``zero_start``: whether its value starts at 0 under the
  "zero" truth start (`torchins.noise.ModelNoise`, `torchins.conventions`) instead of being drawn;
- `_haar_wv`: its closed-form Haar wavelet variance (the Allan variance follows, AV(m) = 2 WV(2m));
- how GMWM fits it: ``wv_amplitude`` (the parameter its WV is proportional to, None when the WV does not see
  it), ``wv_shape`` (the parameters that shape the WV), `unit_wv`, `random_shapes`, `from_fit`;
- `resampled`: the same continuous process at another sampling rate.

Subclasses that set ``name`` register themselves in `PROCESS_TYPES`, so model strings (`parse_model`) and
dictionaries (`Process.from_dict`) know them; ``class X(Process, register=False)`` opts out.
"""
from __future__ import annotations

__all__ = ["Constant", "Difference", "PROCESS_TYPES", "Process", "Ramp", "Recursion", "SAMPLER_PRIMITIVES",
           "StateBlock", "StateRow", "TRANSFORMS", "TensorParams", "Value", "White"]

import abc
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar

import torch

from ..errors import TorchinsError, bad_input, one_of

if TYPE_CHECKING:
    from .sum import Sum

Value = "float | torch.Tensor | None"
TRANSFORMS = ("log", "logit", "identity")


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
        what = ("even integers >= 2 (scales in samples, e.g. 2**j)" if even
                else "integers >= 1 (cluster sizes in samples)")
        raise bad_input(where, field, t[bad][:3].tolist(), what)
    return t




# ------------------------------------------------------------------------------------ filter state rows
@dataclass(frozen=True)
class StateRow:
    """One augmented filter state of a process, in the form of `torchins.statespace` (0-dim tensors):
    x_{k+1} = phi x_k + drift + eta_k with Var(eta) = q and Cov(eta, w) = cross (w the channel's white noise);
    the channel's error gets c x_k; x_0 has mean x0 and variance p0. None: structurally zero (no drift, no
    cross-covariance, x0 = 0)."""

    phi: torch.Tensor
    q: torch.Tensor
    c: torch.Tensor
    p0: torch.Tensor
    cross: torch.Tensor | None = None
    drift: torch.Tensor | None = None
    x0: torch.Tensor | None = None


@dataclass(frozen=True)
class StateBlock:
    """What a process adds to its channel: `white` variance (0-dim tensor, None for none) and its state rows."""

    white: torch.Tensor | None = None
    rows: tuple = ()


class TensorParams:
    """A process's parameters as 0-dim tensors of the filter's dtype and device: ``p("phi")``; ``p.zero``,
    ``p.one``. An unset parameter raises a `TorchinsError` naming `where` and the parameter."""

    def __init__(self, process: "Process", where: str, dtype: torch.dtype, device: str | torch.device) -> None:
        self.process, self.where, self.dtype, self.device = process, where, dtype, device
        self.zero = torch.zeros((), dtype=dtype, device=device)
        self.one = torch.ones((), dtype=dtype, device=device)

    def __call__(self, name: str) -> torch.Tensor:
        v = getattr(self.process, name)
        if v is None:
            raise TorchinsError(f"{self.where}: parameter {name} is unset: the filter needs every parameter's value")
        return torch.as_tensor(v, dtype=self.dtype, device=self.device).reshape(())


# ------------------------------------------------------------------------------------- sampler primitives
@dataclass(frozen=True)
class Recursion:
    """x_t = phi x_{t-1} + sigma e_t (e_t standard normal). x_{-1} = 0, or, when `init_div` is given, x_{-1} =
    sigma z / init_div with z standard normal (e.g. init_div = sqrt(1 - phi^2): the stationary law)."""

    phi: float
    sigma: float
    init_div: float | None = None
    kind: ClassVar[str] = "rec"


@dataclass(frozen=True)
class White:
    """x_t = sigma e_t."""

    sigma: float
    kind: ClassVar[str] = "wn"


@dataclass(frozen=True)
class Difference:
    """x_t = scale (u_t - u_{t-1}), u standard normal, u_{-1} drawn: a stationary MA(1)."""

    scale: float
    kind: ClassVar[str] = "qn"


@dataclass(frozen=True)
class Ramp:
    """x_t = (t + 1) omega (deterministic)."""

    omega: float
    kind: ClassVar[str] = "dr"


@dataclass(frozen=True)
class Constant:
    """x_t = sigma z, z standard normal drawn once."""

    sigma: float
    kind: ClassVar[str] = "rc"


SAMPLER_PRIMITIVES = (Recursion, White, Difference, Ramp, Constant)
PROCESS_TYPES: dict = {}  # name -> process class, filled as classes are defined


# ------------------------------------------------------------------------------------------------- protocol
class Process(abc.ABC):
    """Base class of the elementary processes (the protocol of the module docstring)."""

    name: ClassVar[str]
    param_names: ClassVar[tuple[str, ...]]
    # (lower, upper, lower open, upper open) per parameter
    bounds: ClassVar[dict[str, tuple[float, float, bool, bool]]]
    # per parameter: "log", "logit" or "identity" (the unconstrained value optimisers move)
    transforms: ClassVar[dict[str, str]]
    # number of augmented states this process needs in an error-state filter (= len(state_block(...).rows))
    n_states: ClassVar[int]
    # under the "zero" truth start its value starts at 0 (else it is drawn whatever the start)
    zero_start: ClassVar[bool] = True
    # GMWM: the parameter its WV is proportional to (None: the WV does not see it), the parameters shaping
    # it, and whether the WV sees the amplitude's square only (its sign then comes from the series' slope)
    wv_amplitude: ClassVar[str | None] = None
    wv_shape: ClassVar[tuple[str, ...]] = ()
    wv_signed: ClassVar[bool] = False

    def __init_subclass__(cls, register: bool = True, **kwargs):
        super().__init_subclass__(**kwargs)
        if "name" not in cls.__dict__:
            return
        for k in cls.param_names:
            if cls.transforms.get(k) not in TRANSFORMS or k not in cls.bounds:
                raise TypeError(f"{cls.__name__}: parameter {k!r} needs bounds and a transform in {TRANSFORMS}")
        if register:
            if cls.name in PROCESS_TYPES and PROCESS_TYPES[cls.name].__qualname__ != cls.__qualname__:
                raise TypeError(f"{cls.__name__}: process name {cls.name!r} is taken by {PROCESS_TYPES[cls.name]}")
            PROCESS_TYPES[cls.name] = cls

    def __init__(self, *args: float | torch.Tensor | None, **kwargs: float | torch.Tensor | None) -> None:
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

    # -- the protocol --------------------------------------------------------------------------------------
    @abc.abstractmethod
    def _haar_wv(self, tau: torch.Tensor) -> torch.Tensor:
        """Haar WV (unit^2) at validated float64 scales `tau` (samples), differentiable in tensor parameters."""

    @abc.abstractmethod
    def state_block(self, p: TensorParams) -> StateBlock:
        """The white variance and `n_states` state rows this process adds to its channel (`StateBlock`),
        built with torch operations from ``p(name)`` so that they differentiate with respect to parameters."""

    @abc.abstractmethod
    def sampler_term(self) -> "Recursion | White | Difference | Ramp | Constant":
        """The sampler primitive that draws this process (float parameters, every one set)."""

    @abc.abstractmethod
    def resampled(self, r: float) -> "Process":
        """The same continuous process sampled `r` times faster (new rate / old rate), every parameter set."""

    @classmethod
    def unit_wv(cls, shape: tuple, tau: torch.Tensor) -> torch.Tensor:
        """WV at scales `tau (J,)` for a unit amplitude and shape parameters `shape` (one tensor per
        ``wv_shape`` entry, broadcastable against `tau`); differentiable in them. Default: no shape."""
        return cls(**{cls.wv_amplitude: 1.0}).haar_wv(tau)

    @classmethod
    def random_shapes(cls, gen: torch.Generator, size: tuple, max_scale: float) -> tuple:
        """Random starting shapes for GMWM: one tensor `size` per ``wv_shape`` entry (the last axis runs over
        the terms of this class, sorted like `from_fit` orders them); `max_scale` the largest scale (samples)."""
        raise NotImplementedError(f"{cls.name} has shape parameters {cls.wv_shape}: define random_shapes")

    @classmethod
    def shape_coordinate(cls, u: torch.Tensor) -> torch.Tensor:
        """Coordinates in which two GMWM starts count as distinct (differences > 0.5), from the unconstrained
        shape values `u`; default: `u` itself."""
        return u

    @classmethod
    def from_fit(cls, amplitude: float, shape: tuple, sign: float) -> "Process":
        """The process of a fitted WV amplitude and shape values (floats); `sign` is the series' slope sign."""
        return cls(**{cls.wv_amplitude: amplitude}, **dict(zip(cls.wv_shape, shape)))

    def amplitude(self) -> float:
        """The value of the WV amplitude (`from_fit` inverse)."""
        return float(getattr(self, self.wv_amplitude))

    # -- value semantics -----------------------------------------------------------------------------------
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
        from .sum import Sum

        return Sum([self]) + other

    def __radd__(self, other):
        if other == 0:  # allows sum([...])
            from .sum import Sum

            return Sum([self])
        return NotImplemented

    def __rmul__(self, k: int) -> "Sum":
        if isinstance(k, bool) or not isinstance(k, int) or k < 1:
            raise bad_input(self.name, "multiplier", k, "a positive integer (number of copies)")
        from .sum import Sum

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

    # -- serialisation -------------------------------------------------------------------------------------
    def to_dict(self) -> dict:
        """`{"type": "AR1", "phi": 0.99, "sigma2": 1e-9}` with plain floats (None when unset)."""
        return {"type": self.name, **{k: _plain(v) for k, v in self.params.items()}}

    @classmethod
    def from_dict(cls, d: dict) -> "Process":
        """Inverse of `to_dict`; `Process.from_dict` dispatches on `d["type"]`."""
        if not isinstance(d, dict) or "type" not in d:
            raise bad_input("Process.from_dict", "d", d,
                            "a dict with a 'type' key, e.g. {'type': 'WN', 'sigma2': 1e-6}")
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
