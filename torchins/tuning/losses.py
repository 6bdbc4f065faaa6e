"""Navigation losses of filter runs, and the observer that accumulates them along the time loop (experimental).

    nll         Gaussian negative log-likelihood of the true [position_error, orientation_error] (6,) under the
                filter's covariance, 0.5 (e^T Sigma^-1 e + log det Sigma + 6 log 2 pi), nats per output epoch
                and run; ``where="outage"`` keeps the epochs inside GNSS outages only.
    mse         mean squared error per output epoch and run of the orientation error |Log(R_hat^T R)|^2 (rad^2)
                or the position error |p_hat - p|^2 (m^2), inside outages by default.
    innovation  negative log-likelihood of the aiding innovations nu ~ N(0, H P H^T + R) at every fix, nats per
                fix and run: needs no ground truth.

The objective is sum_k weight_k value_k / scale_k. `LossObserver` is what the time loop shows its states to: the
prior state at each fix (innovation terms) and the state at each output epoch (nll, mse), and it keeps the sums
over replicates as one differentiable vector, so that a loop cut into checkpointed segments returns each
segment's share as an output of the segment.
"""
from __future__ import annotations

__all__ = ["LOSS_KINDS", "Loss", "LossObserver", "as_losses", "epoch_errors", "gaussian_nll", "objective_value"]

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np
import torch

from .. import so3
from ..ekf import FilterState, output_covariance
from ..errors import bad_input, from_fields

LOSS_KINDS = ("nll", "mse", "innovation")
_LOG_2PI = math.log(2.0 * math.pi)


@dataclass(frozen=True)
class Loss:
    """One term of the objective (see the module docstring).

    kind: "nll", "mse" or "innovation"; where: "all" or "outage" (output epochs counted; nll default "all",
    mse default "outage"; innovation uses every fix); quantity: "orientation" or "position" (mse only);
    weight: its factor in the objective; scale: its divisor (None: 1, except that `train` sets mse terms to
    their value for the starting model on the validation replicates, which makes terms comparable).
    """

    kind: str
    where: str | None = None
    quantity: str = "orientation"
    weight: float = 1.0
    scale: float | None = None

    def __post_init__(self):
        if self.kind not in LOSS_KINDS:
            raise bad_input("Loss", "kind", self.kind, f"one of {', '.join(LOSS_KINDS)}")
        where = self.where if self.where is not None else ("outage" if self.kind == "mse" else "all")
        if where not in ("all", "outage") or (self.kind == "innovation" and where != "all"):
            raise bad_input("Loss", "where", self.where, "'all' or 'outage' ('all' for innovation)")
        object.__setattr__(self, "where", where)
        if self.quantity not in ("orientation", "position"):
            raise bad_input("Loss", "quantity", self.quantity, "'orientation' or 'position'")
        for k in ("weight", "scale"):
            v = getattr(self, k)
            if v is None and k == "scale":
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise bad_input("Loss", k, v, "a finite number > 0")

    @property
    def name(self) -> str:
        """"nll", "nll@outage", "mse:orientation@outage", "innovation"."""
        base = f"mse:{self.quantity}" if self.kind == "mse" else self.kind
        return base if self.where == "all" and self.kind != "mse" else f"{base}@{self.where}"

    @classmethod
    def parse(cls, spec) -> "Loss":
        """A `Loss`, a dict of its fields, or a name such as "nll", "nll@outage", "mse:position@all"."""
        if isinstance(spec, Loss):
            return spec
        if isinstance(spec, dict):
            return from_fields(cls, spec)
        if not isinstance(spec, str):
            raise bad_input("Loss", "spec", spec, "a loss name like 'nll', 'mse:orientation@outage', 'innovation'")
        head, _, where = spec.partition("@")
        kind, _, quantity = head.partition(":")
        return cls(kind=kind.strip(), where=where.strip() or None, quantity=quantity.strip() or "orientation")


def as_losses(losses) -> tuple[Loss, ...]:
    """The distinct `Loss` terms of one name, `Loss`, dict, or a sequence of those."""
    if isinstance(losses, (str, Loss, dict)):
        losses = [losses]
    out = tuple(Loss.parse(x) for x in losses)
    if not out:
        raise bad_input("losses", "losses", losses, "at least one loss")
    if len({x.name for x in out}) != len(out):
        raise bad_input("losses", "losses", [x.name for x in out], "distinct terms")
    return out


def objective_value(values: dict, losses: Sequence[Loss]) -> float:
    """sum_k weight_k value_k / scale_k from a {name: value} dict."""
    return float(sum(x.weight * values[x.name] / (x.scale or 1.0) for x in losses))


def gaussian_nll(e: torch.Tensor, Sigma: torch.Tensor) -> torch.Tensor:
    """0.5 (e^T Sigma^-1 e + log det Sigma + d log 2 pi) (B,) for e (B, d), Sigma (B, d, d) (Cholesky; nan when
    Sigma is not positive definite, for that replicate only)."""
    L, info = torch.linalg.cholesky_ex(Sigma)
    L = torch.where((info > 0)[:, None, None], torch.full_like(L, math.nan), L)
    z = torch.linalg.solve_triangular(L, e[:, :, None], upper=False)[:, :, 0]
    d = e.shape[-1]
    return 0.5 * ((z * z).sum(-1) + 2.0 * torch.log(torch.diagonal(L, dim1=1, dim2=2)).sum(-1) + d * _LOG_2PI)


def epoch_errors(st: FilterState, p_ref: torch.Tensor, R_ref: torch.Tensor):
    """(position error p_hat - p (B, 3) m, orientation error Log(R_hat^T R) (B, 3) rad, their covariance
    (B, 6, 6)) of filter state `st` against the true position p_ref (3,) and attitude R_ref (3, 3)."""
    return st.p - p_ref, so3.log(st.R.mT @ R_ref), output_covariance(st.nav_covariance())


class LossObserver:
    """Accumulates the loss terms of B replicates from the states the time loop shows it.

    losses: the `Loss` terms; p_ref (K, 3) m, R_ref (K, 3, 3): the true position and attitude at the IMU epochs;
    output_epochs: the epochs of the nll and mse terms; in_outage (K,) bool: epochs inside an aiding outage;
    k_start: no term before this epoch; collect: also keep the errors and covariances of the output epochs.

    The filter calls `fix(filt, i, k, innovation, covariance)` after each measurement update and
    `output(filt, state, k, e)` at each output epoch (after its updates); `acc` (n_losses,) holds the sums over
    replicates since `reset()`. Set `recording` False while a checkpointed segment is recomputed, so that its
    records are not kept twice.
    """

    def __init__(self, losses: Sequence[Loss], p_ref: torch.Tensor, R_ref: torch.Tensor, output_epochs,
                 in_outage: np.ndarray, k_start: int = 0, collect: bool = False):
        self.losses = as_losses(losses)
        self.p_ref, self.R_ref = p_ref, R_ref
        self.output_epochs = np.asarray(output_epochs, dtype=np.int64)
        self._is_output = set(int(k) for k in self.output_epochs)
        self.in_outage, self.k_start = np.asarray(in_outage, dtype=bool), int(k_start)
        self._innovation = [i for i, x in enumerate(self.losses) if x.kind == "innovation"]
        self.records = {"k": [], "position_error": [], "orientation_error": [], "covariance": []} if collect else None
        self.recording = True
        self.reset()

    def reset(self) -> torch.Tensor:
        """Start new sums (a fresh zero vector, (n_losses,)); returns it."""
        self.acc = self.p_ref.new_zeros(len(self.losses))
        return self.acc

    def counts(self, fix_epochs) -> dict:
        """Number of terms per run of each loss from `k_start` on, given the epochs (J_i,) of each measurement's
        fixes; raises when a loss would have none."""
        outs = self.output_epochs[self.output_epochs >= self.k_start]
        n_fixes = sum(int((np.asarray(f) >= self.k_start).sum()) for f in fix_epochs)
        n = {}
        for x in self.losses:
            if x.kind == "innovation":
                n[x.name] = n_fixes
            else:
                n[x.name] = int(self.in_outage[outs].sum()) if x.where == "outage" else len(outs)
            if n[x.name] == 0:
                raise bad_input("run_losses", f"losses[{x.name}]", 0,
                                "at least one epoch for each loss after `start` (an outage for '@outage' terms)")
        return n

    def _add(self, terms: dict) -> None:
        if terms:
            idx = torch.tensor(list(terms), device=self.acc.device)
            self.acc = self.acc.index_add(0, idx, torch.stack(list(terms.values())))

    def fix(self, filt, i: int, k: int, innovation: torch.Tensor, covariance: torch.Tensor) -> None:
        """Measurement i updated the state at epoch k: innovation (B, m), its covariance H P H^T + R
        (B or 1, m, m) from the state before the update."""
        if k < self.k_start or not self._innovation:
            return
        v = gaussian_nll(innovation, covariance.expand(innovation.shape[0], -1, -1)).sum()
        self._add({j: v for j in self._innovation})

    def output(self, filt, state: FilterState, k: int, e: int | None = None) -> None:
        """Output epoch k (output number e): the nll and mse terms, and the records."""
        if k < self.k_start or k not in self._is_output:
            return
        ep, eo, Sig = epoch_errors(state, self.p_ref[k], self.R_ref[k])
        if self.records is not None and self.recording:
            for key, val in (("k", k), ("position_error", ep.detach()), ("orientation_error", eo.detach()),
                             ("covariance", Sig.detach())):
                self.records[key].append(val)
        terms, nll = {}, None
        for i, x in enumerate(self.losses):
            if x.kind == "innovation" or (x.where == "outage" and not self.in_outage[k]):
                continue
            if x.kind == "nll":
                if nll is None:
                    nll = gaussian_nll(torch.cat([ep, eo], -1), Sig).sum()
                terms[i] = nll
            else:
                e = eo if x.quantity == "orientation" else ep
                terms[i] = (e * e).sum()
        self._add(terms)

    def stacked_records(self, t: np.ndarray) -> dict | None:
        """The records as times (E,) s, in_outage (E,), position_error (B, E, 3) m, orientation_error
        (B, E, 3) rad, covariance (B, E, 6, 6); t (K,) the epochs' times. None without `collect`."""
        if self.records is None:
            return None
        ks = np.asarray(self.records["k"], dtype=np.int64)
        rec = {key: torch.stack(val, 1) if val else None for key, val in self.records.items() if key != "k"}
        rec["times"] = torch.as_tensor(t[ks])
        rec["in_outage"] = torch.as_tensor(self.in_outage[ks])
        return rec
