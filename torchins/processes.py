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
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar, Iterable, Sequence

import torch

from .errors import TorchinsError, bad_input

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
                raise TorchinsError(f"{self.name}: unknown parameter {k!r}; expected one of {self.param_names}")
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
        return all((a[k] is None and b[k] is None) or (a[k] is not None and b[k] is not None and float(a[k]) == float(b[k])) for k in a)

    def __hash__(self):
        return hash((self.name,) + tuple(None if v is None else float(v) for v in self.params.values()))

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


_POS = (0.0, math.inf, False, True)  # [0, inf)


class WN(Process):
    name, param_names, n_states = "WN", ("sigma2",), 0
    bounds = {"sigma2": _POS}


class QN(Process):
    name, param_names, n_states = "QN", ("q2",), 1
    bounds = {"q2": _POS}


class RW(Process):
    name, param_names, n_states = "RW", ("gamma2",), 1
    bounds = {"gamma2": _POS}


class DR(Process):
    name, param_names, n_states = "DR", ("omega",), 1
    bounds = {"omega": (-math.inf, math.inf, True, True)}


class AR1(Process):
    name, param_names, n_states = "AR1", ("phi", "sigma2"), 1
    bounds = {"phi": (0.0, 1.0, False, True), "sigma2": _POS}


class RC(Process):
    name, param_names, n_states = "RC", ("sigma2",), 1
    bounds = {"sigma2": _POS}


PROCESS_TYPES: dict[str, type[Process]] = {c.name: c for c in (WN, QN, RW, DR, AR1, RC)}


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
    """Error models of a 3-axis sensor: `axes` holds one `Sum` per axis (x, y, z of the body frame)."""

    axes: tuple

    def __init__(self, model: "Sum | Process | str | Sequence"):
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
