"""Divergence of Monte-Carlo replicates, detected per replicate and reported as a result.

A replicate has diverged at the first output epoch where its filter no longer estimates anything meaningful:

- a non-finite error or covariance entry ("non-finite");
- a covariance of the reported errors that is not positive semi-definite (an eigenvalue below -1e-9 times the
  largest), so that its NEES does not exist ("not positive definite"); a singular one, e.g. a state the filter
  knows exactly (P0 = 0), is fine: `torchins.metrics.nees` uses its pseudo-inverse;
- an attitude error beyond `ATTITUDE_LIMIT` rad, where the error-state filter's small-angle linearisation no
  longer holds, or a position error beyond `POSITION_LIMIT` m ("exploding").

Statistics of a study cell are computed over the replicates that did not diverge; the cell records how many did
and when (`torchins.study.store`), and the report flags it.
"""
from __future__ import annotations

__all__ = ["ATTITUDE_LIMIT", "Divergence", "POSITION_LIMIT", "REASONS", "detect", "report_section", "summarise_kept"]

import dataclasses
import math

import numpy as np
import torch

ATTITUDE_LIMIT = 1.0  # rad: far outside the small-angle regime of the error state
POSITION_LIMIT = 1e7  # m: beyond the size of the local navigation frame
REASONS = ("non-finite", "not positive definite", "exploding")


@dataclasses.dataclass(frozen=True)
class Divergence:
    """Per replicate (N,): `diverged` bool; `epoch` int, the first output epoch index where it diverged (-1
    when it did not); `time` float s of that epoch (NaN when it did not); `reason` index into `REASONS` (-1)."""

    diverged: np.ndarray
    epoch: np.ndarray
    time: np.ndarray
    reason: np.ndarray

    @property
    def count(self) -> int:
        return int(self.diverged.sum())

    def summary(self, run_ids=None, limit: int = 20) -> dict:
        """JSON-ready description: count, of, first time, per-reason counts and the first `limit` replicates
        (run id, time s, reason), in order of divergence time."""
        idx = np.flatnonzero(self.diverged)
        idx = idx[np.argsort(self.time[idx], kind="stable")]
        ids = np.arange(len(self.diverged)) if run_ids is None else np.asarray(run_ids)
        return {
            "count": self.count, "of": len(self.diverged),
            "first_time": float(self.time[idx[0]]) if len(idx) else None,
            "reasons": {r: int((self.reason == k).sum()) for k, r in enumerate(REASONS) if (self.reason == k).any()},
            "replicates": [{"run": int(ids[i]), "time": float(self.time[i]), "reason": REASONS[int(self.reason[i])]}
                           for i in idx[:limit]],
        }


def detect(result) -> Divergence:
    """Divergence of each replicate of a `MonteCarloResult` (module docstring); never raises on bad values."""
    pos = result.position_error.detach()
    att = result.orientation_error.detach()
    cov = result.covariance.detach()
    N, E = pos.shape[:2]
    finite = (torch.isfinite(pos).all(-1) & torch.isfinite(att).all(-1)
              & torch.isfinite(result.velocity_error.detach()).all(-1) & torch.isfinite(cov).flatten(-2).all(-1))
    safe = torch.where(finite[..., None, None], cov, torch.eye(6, dtype=cov.dtype, device=cov.device))
    pd = torch.linalg.cholesky_ex(safe)[1] == 0
    if not bool(pd.all()):  # singular but positive semi-definite is still a covariance
        idx = (~pd).nonzero(as_tuple=True)
        lam = torch.linalg.eigvalsh(safe[idx])
        pd = pd.index_put(idx, lam.min(-1).values >= -1e-9 * lam.abs().max(-1).values)
    big = (torch.linalg.vector_norm(torch.nan_to_num(att, nan=0.0), dim=-1) > ATTITUDE_LIMIT) | (
        torch.linalg.vector_norm(torch.nan_to_num(pos, nan=0.0), dim=-1) > POSITION_LIMIT)
    bad = torch.stack([~finite, finite & ~pd, finite & pd & big])  # (3, N, E), one reason per epoch
    any_bad = bad.any(0).cpu().numpy()  # (N, E)
    diverged = any_bad.any(1)
    epoch = np.where(diverged, any_bad.argmax(1), -1)
    times = result.times.detach().cpu().numpy().astype(np.float64)
    time = np.where(diverged, times[np.clip(epoch, 0, max(E - 1, 0))] if E else math.nan, math.nan)
    b = bad.cpu().numpy()
    reason = np.where(diverged, b[:, np.arange(N), np.clip(epoch, 0, max(E - 1, 0))].argmax(0), -1)
    return Divergence(diverged=diverged, epoch=epoch, time=time, reason=reason)


def summarise_kept(result, summarise, *args, **kwargs) -> tuple[dict, Divergence]:
    """`summarise(result, *args, **kwargs)` over the replicates that did not diverge, plus the arrays
    `n_diverged` (0-d) and `diverged_at` (N,) s (NaN for kept replicates); with every replicate diverged, the
    statistics are NaN (shapes kept). Returns (arrays, Divergence)."""
    div = detect(result)
    keep = ~div.diverged
    if keep.any():
        arrays = summarise(result if keep.all() else result.select(torch.as_tensor(keep)), *args, **kwargs)
    else:
        # shapes from a stand-in replicate with well-defined values; every statistic then set to NaN
        one = result.select(slice(0, 1))
        one.position_error = torch.zeros_like(one.position_error)
        one.orientation_error = torch.zeros_like(one.orientation_error)
        one.velocity_error = torch.zeros_like(one.velocity_error)
        one.covariance = torch.eye(6, dtype=one.covariance.dtype).expand_as(one.covariance).clone()
        arrays = summarise(one, *args, **kwargs)
        for k, v in arrays.items():
            if k not in ("times", "t_rel", "level", "alpha"):
                arrays[k] = np.full(np.shape(v), np.nan)
        arrays["n_runs"] = np.array(0)
    arrays["n_diverged"] = np.array(div.count)
    arrays["diverged_at"] = div.time
    return arrays, div


def report_section(doc, cells: dict) -> None:
    """Add to a study report (`torchins.study.report.Doc`) the table of cells with diverged replicates, from
    their metadata {cell: meta}; nothing when none diverged."""
    rows = []
    for cell, m in cells.items():
        d = m.get("divergence")
        if isinstance(d, dict) and d.get("count"):
            why = ", ".join(f"{k} {v}" for k, v in (d.get("reasons") or {}).items())
            rows.append([cell, f"{d['count']} of {d.get('of')}", f"{d.get('first_time', math.nan):.6g}", why])
    if rows:
        doc.h(2, "Diverged replicates")
        doc.p("These cells' statistics leave out the replicates that diverged (non-finite or exploding errors, "
              f"attitude error above {ATTITUDE_LIMIT:g} rad, a covariance no longer positive definite): they "
              "describe only the replicates that kept a meaningful estimate.")
        doc.table(["cell", "diverged", "first at [s]", "why"], rows)
