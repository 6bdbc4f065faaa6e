"""Monte-Carlo results and their file format.

A result is saved as one `.npz` file (numpy's zip of `.npy` arrays, no pickles) holding the arrays below in
float64 / int64 and an entry `metadata`: a 0-d unicode array containing JSON. It reads without torchins:

    z = numpy.load("run.npz"); meta = json.loads(str(z["metadata"])); err = z["position_error"]

Arrays (N runs, E output epochs, S sensor-error states):
    times (E,) s; run_ids (N,); position_error (N, E, 3) m, p_hat - p (NED); velocity_error (N, E, 3) m/s;
    orientation_error (N, E, 3) rad, Log(R_hat^T R) (body frame); covariance (N, E, 6, 6) of
    [position_error, orientation_error]; sensor_states (N, E, S) estimated sensor-error states (channel units);
    sensor_variances (N, E, S) their variances. metadata["state_labels"] names the S states.
"""
from __future__ import annotations

__all__ = ["ARRAYS", "FORMAT", "MonteCarloResult"]

import json
import os
import pathlib
from dataclasses import dataclass, field

import numpy as np
import torch

from .errors import TorchinsError
from .files import read_npz, write_npz

FORMAT = "torchins.MonteCarloResult/1"
ARRAYS = ("times", "run_ids", "position_error", "velocity_error", "orientation_error", "covariance",
          "sensor_states", "sensor_variances")


@dataclass
class MonteCarloResult:
    """Outputs of `torchins.monte_carlo` (torch tensors, shapes and units in the module docstring)."""

    times: torch.Tensor
    run_ids: torch.Tensor
    position_error: torch.Tensor
    velocity_error: torch.Tensor
    orientation_error: torch.Tensor
    covariance: torch.Tensor
    sensor_states: torch.Tensor
    sensor_variances: torch.Tensor
    state_labels: tuple = ()
    metadata: dict = field(default_factory=dict)

    @property
    def n_runs(self) -> int:
        return int(self.position_error.shape[0])

    @property
    def n_epochs(self) -> int:
        return int(self.times.shape[0])

    def __repr__(self):
        span = f"[{float(self.times[0]):g}, {float(self.times[-1]):g}] s" if self.n_epochs else "[]"
        return (f"MonteCarloResult(n_runs={self.n_runs}, n_epochs={self.n_epochs}, t={span}, "
                f"states={len(self.state_labels)})")

    def select(self, runs) -> "MonteCarloResult":
        """The result restricted to runs at positions `runs` (index, slice or boolean mask over N)."""
        kw = {k: getattr(self, k)[runs] for k in ARRAYS if k != "times"}
        return MonteCarloResult(times=self.times, state_labels=self.state_labels, metadata=dict(self.metadata), **kw)

    def summary_table(self, windows=None, attitude=None, level: float = 0.95, angle_unit: str = "deg",
                      path=None, filter: str = "", instance="") -> list[dict]:
        """Tidy summary (`torchins.navigation_errors.summary_rows`): one dict per window, quantity (NED,
        horizontal, vertical position; velocity; attitude) and statistic (mean, RMS, p50 / p95, CEP50 / CEP95)
        with value, lo, hi (its `level` Monte-Carlo interval), unit and definition. windows: {name: boolean
        mask (E,) or (start, end) s} (None: all epochs); attitude: the reference attitude (E, 3, 3) for
        roll / pitch / yaw errors besides the body-axis ones. With `path`, also written there as CSV."""
        from .navigation_errors import summary_rows, write_csv

        rows = summary_rows(self, windows, attitude, level, angle_unit, filter, instance)
        if path is not None:
            write_csv(rows, path)
        return rows

    def save(self, path: str | os.PathLike) -> pathlib.Path:
        """Write the `.npz` file described in the module docstring (`.npz` appended to a `path` not ending in
        it) atomically (`torchins.files`: a reader sees the old file or the whole new one); return its path."""
        path = pathlib.Path(path)
        if path.suffix != ".npz":
            path = path.with_suffix(path.suffix + ".npz")
        meta = dict(self.metadata, format=FORMAT, state_labels=list(self.state_labels))
        arrays = {k: getattr(self, k).detach().cpu().numpy() for k in ARRAYS}
        return write_npz(path, dict(metadata=np.array(json.dumps(meta)), **arrays))

    @classmethod
    def load(cls, path: str | os.PathLike) -> "MonteCarloResult":
        path = pathlib.Path(path)
        z = read_npz(path, "MonteCarloResult.load")
        missing = [k for k in ARRAYS + ("metadata",) if k not in z]
        if missing:
            raise TorchinsError(f"{path}: missing entries {missing}: expected a file written by MonteCarloResult.save")
        meta = json.loads(str(z["metadata"]))
        if meta.get("format") != FORMAT:
            raise TorchinsError(f"{path}: format = {meta.get('format')!r}: expected {FORMAT!r}")
        arrays = {k: torch.from_numpy(z[k]) for k in ARRAYS}  # read_npz has read every array into memory
        labels = tuple(meta.pop("state_labels", ()))
        meta.pop("format", None)
        return cls(state_labels=labels, metadata=meta, **arrays)
