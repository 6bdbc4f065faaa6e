"""Up-front size estimates: the memory and time a run needs, checked against the machine before any work.

A run whose estimate exceeds the memory this machine has available (`available_memory`), or whose time exceeds
`TIME_LIMIT_S`, is refused with a message giving the estimate and the keys that set it, unless forced
(`torchins run --force`, `run_scenario(..., force=True)`, or `with allow_large(): ...`). The estimates are
deliberately rough (within a factor of about 2): they exist to catch a typo (`n_runs: 2000000`, a duration in
ms), not to plan a run.

Memory per cell: the trajectory and its references (`TRAJECTORY_BYTES` per IMU sample), the outputs of every
replicate at every output epoch (position, velocity, attitude, the 6 x 6 covariance, the sensor states and their
variances, float64, held about `OUTPUT_COPIES` times while the statistics are computed) and the calibration
recording. Time: replicate-steps at `STEPS_PER_S` (the compiled CPU filter) or `TORCH_STEPS_PER_S`.
"""
from __future__ import annotations

__all__ = ["CALIBRATION_BYTES", "Estimate", "OUTPUT_COPIES", "STEPS_PER_S", "TIME_LIMIT_S", "TORCH_STEPS_PER_S",
           "TRAJECTORY_BYTES", "allow_large", "available_memory", "check_run", "check_trajectory", "estimate"]

import contextlib
import contextvars
import dataclasses
import os

from .errors import TorchinsError

TRAJECTORY_BYTES = 512  # per IMU sample: trajectory, noise-free IMU, references, their float copies
OUTPUT_COPIES = 4  # outputs of the kernels, the result tensors, the NEES terms and the kept selection
CALIBRATION_BYTES = 6 * 8 * 6  # per calibration sample: 6 channels, float64, ~6 arrays (variances, scratch)
STEPS_PER_S = 2e6  # replicate-steps/s of the compiled filter on one core (24 states); slower ones are rarer
TORCH_STEPS_PER_S = 1.5e5
TIME_LIMIT_S = 7 * 86400.0

_FORCED = contextvars.ContextVar("torchins_sizing_forced", default=False)


@contextlib.contextmanager
def allow_large(force: bool = True):
    """Within the block, estimates beyond the machine do not refuse the run (when `force`)."""
    token = _FORCED.set(bool(force) or _FORCED.get())
    try:
        yield
    finally:
        _FORCED.reset(token)


def available_memory() -> int | None:
    """Bytes of memory available to a new allocation here (Linux MemAvailable, else the physical memory), or
    None when unknown."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def _bytes(n: float) -> str:
    for unit, size in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6)):
        if n >= size:
            return f"{n / size:.3g} {unit}"
    return f"{n / 1e3:.3g} kB"


def _duration(s: float) -> str:
    for unit, size in (("years", 365.25 * 86400), ("days", 86400), ("h", 3600), ("min", 60)):
        if s >= size:
            return f"{s / size:.3g} {unit}"
    return f"{s:.3g} s"


def _refuse(what: str, need: str, limit: str, keys: str) -> None:
    if _FORCED.get():
        return
    raise TorchinsError(f"{what} needs about {need}, beyond {limit}: expected smaller {keys} (or --force / "
                        "force=True to run it anyway)")


def check_trajectory(n_samples: float, where: str) -> None:
    """Refuse, before it is built, a trajectory of `n_samples` IMU samples that cannot fit in memory."""
    have = available_memory()
    need = float(n_samples) * TRAJECTORY_BYTES
    if have is not None and need > have:
        _refuse(f"{where}: a trajectory of {n_samples:.3g} IMU samples", _bytes(need),
                f"the {_bytes(have)} of memory available here", "duration or freq")


@dataclasses.dataclass(frozen=True)
class Estimate:
    """memory_bytes: peak of one cell; seconds: all the cells to run (one process); replicate_steps: theirs."""

    memory_bytes: float
    seconds: float
    replicate_steps: float

    def __str__(self):
        return f"about {_bytes(self.memory_bytes)} per cell and {_duration(self.seconds)} in all"


def estimate(sc, n_cells: int | None = None) -> Estimate:
    """Estimate (module docstring) of running `n_cells` (default: all) cells of the validated study `sc`."""
    from .aiding import integer_ratio
    from .statespace import build_state_space

    K = len(sc.trajectory)
    E = K // integer_ratio("estimate", "output_rate", sc.output_rate, float(sc.trajectory.freq)) + 1
    S = 0
    for spec in sc.filters.values():
        model = spec.model if spec.kind == "model" else (sc.truth_models[0] if spec.kind == "truth" else None)
        # a fitted model has the states of its structure: up to that of the truth, bounded generously
        S = max(S, build_state_space(model).n if model is not None else 30)
    per_output = (3 + 3 + 9 + 36 + 2 * S) * 8
    memory = K * TRAJECTORY_BYTES + OUTPUT_COPIES * sc.n_runs * E * per_output
    if sc.calibration is not None and sc.calibration.n_samples:
        memory += sc.calibration.n_samples * CALIBRATION_BYTES
    cells = len(sc.cells()) if n_cells is None else n_cells
    steps = float(sc.n_runs) * (K - 1) * cells
    native = sc.device == "cpu" and str(sc.dtype) == "torch.float64" and not sc.shared_gain
    rate = STEPS_PER_S if native or sc.shared_gain else TORCH_STEPS_PER_S
    return Estimate(memory_bytes=float(memory), seconds=steps / rate, replicate_steps=steps)


def check_run(sc, n_cells: int | None = None) -> Estimate:
    """The `estimate` of the run, refused (TorchinsError) beyond the machine's memory or `TIME_LIMIT_S` unless
    forced."""
    est = estimate(sc, n_cells)
    have = available_memory()
    if have is not None and est.memory_bytes > have:
        _refuse(f"{sc.source}: one cell of {sc.n_runs} runs x {len(sc.trajectory)} samples",
                _bytes(est.memory_bytes), f"the {_bytes(have)} of memory available here",
                "n_runs, trajectory.duration or output_rate")
    if est.seconds > TIME_LIMIT_S:
        _refuse(f"{sc.source}: {est.replicate_steps:.3g} replicate-steps", _duration(est.seconds),
                f"the limit of {_duration(TIME_LIMIT_S)} for one run", "n_runs, trajectory.duration or instances")
    return est
