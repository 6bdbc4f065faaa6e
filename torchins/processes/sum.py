"""Sums of processes (`Sum`, the error model of one channel) and 3-axis sensor models (`SensorModel`)."""
from __future__ import annotations

__all__ = ["SensorModel", "Sum", "as_sum"]

from dataclasses import dataclass
from typing import TYPE_CHECKING, Iterable, Sequence

import torch

from ..errors import bad_input
from .base import PROCESS_TYPES, Process, _scales

if TYPE_CHECKING:
    from .sampling import ProcessStream


class Sum:
    """A sum of independent processes: the error model of one sensor channel."""

    def __init__(self, terms: Iterable[Process]):
        terms = tuple(terms)
        for t in terms:
            if not isinstance(t, Process):
                raise bad_input("Sum", "term", t, f"a process ({', '.join(PROCESS_TYPES)})")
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
        from .sampling import ProcessStream

        return ProcessStream([self], ids, seed, tag, dtype, device, stationary, horizon, squeeze=True)

    def sample(self, ids, T: int, seed: int, tag: str = "sample", dtype=torch.float64, device="cpu",
               stationary: bool = True) -> torch.Tensor:
        """One-shot realisations (B, T); `ids` is a number of series (ids 0..n-1) or a list of replicate ids."""
        from .sampling import ids_or_count

        return self.sampler(ids_or_count(ids), seed, tag, dtype, device, stationary, horizon=T).next(T)


def as_sum(model: Sum | Process | str) -> Sum:
    """`model` as a `Sum`: a `Sum` itself, one `Process` as a one-term sum, or a model string (`parse_model`)."""
    if isinstance(model, Sum):
        return model
    if isinstance(model, Process):
        return Sum([model])
    if isinstance(model, str):
        from .parse import parse_model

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
        (False: x_{-1} = 0, as every term whose `zero_start` is True); RW and DR start at 0, RC is drawn once,
        QN is always the stationary MA(1).
        horizon: the number of samples that will be asked for, a hint that lets the stream work ahead in
        larger blocks (never past it). Replicate i's values are the same, bit for bit, whatever the batch
        composition, the chunk lengths passed to `next` and `horizon`.
        """
        from .sampling import ProcessStream

        return ProcessStream(list(self.axes), ids, seed, tag, dtype, device, stationary, horizon, squeeze=False)

    def sample(self, ids, T: int, seed: int, tag: str = "sample", dtype=torch.float64, device="cpu",
               stationary: bool = True) -> torch.Tensor:
        """One-shot realisations (B, T, 3); `ids` is a number of series (ids 0..n-1) or a list of ids."""
        from .sampling import ids_or_count

        return self.sampler(ids_or_count(ids), seed, tag, dtype, device, stationary, horizon=T).next(T)

