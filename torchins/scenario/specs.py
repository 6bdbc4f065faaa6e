"""What a validated scenario is made of: the `Scenario` (every object the cells of a study need), its filters
(`FilterSpec`) and its calibration (`CalibrationSpec`), and the cells it plans."""
from __future__ import annotations

__all__ = ["CALIBRATED", "CalibrationSpec", "FilterSpec", "METHODS", "METHOD_LABELS", "PLUGIN", "PLUGIN_LABELS",
           "Scenario", "slug_of"]

import dataclasses
import re
from typing import Any

import torch

from ..rng import derive_seed

METHODS = ("gmwm", "avlr")
METHOD_LABELS = {"gmwm": "GMWM", "avlr": "AVLR"}
# a calibrated filter whose method runs through the calibrator protocol (`torchins.calibration.plugins`)
PLUGIN = "plugin"
PLUGIN_LABELS = {"mle": "MLE"}
CALIBRATED = METHODS + (PLUGIN,)


@dataclasses.dataclass(frozen=True)
class CalibrationSpec:
    """How calibrated filters get their data and fits.

    methods: the built-in methods used, among ("gmwm", "avlr") (calibrators of the plug-in protocol are
    variants of method "plugin"). n_samples: samples of the synthetic recording (or of
    each window of the `static` one). static: a `torchins.data.StaticRecording` (real calibration data) or None.
    gmwm: {"gyro": structure, "accel": structure, "n_starts", "weights", "robust"}; avlr: {"gyro": "auto" or
    regions, "accel": ..., "rule": "short" | "long", "turn_on_bias": bool} (the sections' settings).
    variants: filter label -> (method, settings): one calibrated filter each (the sections' settings with the
    entry's own). max_tau_c: bound (s, or "recording" for the recording's length) on fitted AR1 correlation
    times, or None. repeats: independent calibration recordings per instance (synthetic: seeds `seed_of(d)`;
    real: consecutive windows of n_samples); every method of a draw fits the same recording.
    """

    methods: tuple
    n_samples: int | None
    static: Any
    gmwm: dict
    avlr: dict
    seed: int
    max_tau_c: float | str | None = None
    variants: dict = dataclasses.field(default_factory=dict)
    repeats: int = 1

    def seed_of(self, draw: int) -> int:
        """Seed of calibration draw `draw` (0: `seed` itself, so one draw is the study of a single recording)."""
        return self.seed if draw == 0 else derive_seed(self.seed, "calibration-draw", draw)


@dataclasses.dataclass(frozen=True)
class FilterSpec:
    """A filter of the study: `kind` "model" (fixed `model`), "truth" (the instance's true model),
    "gmwm" or "avlr" (fitted per instance and calibration draw, with the method's settings `options`), or
    "plugin" (likewise, `options` = {"calibrator": registered name or "package.module:function", "options":
    its keyword arguments})."""

    name: str
    kind: str
    model: Any = None
    options: Any = None

    @property
    def calibrated(self) -> bool:
        return self.kind in CALIBRATED


@dataclasses.dataclass
class Scenario:
    """A validated scenario or study: every object the cells need, built from the file.

    truth_models: per instance, the true `ImuModel` (None when the truth is static recordings).
    noise: per instance, the Monte-Carlo noise source. instances: per instance, its parameter values;
    [{}] without a sweep. selected: indices of the instances to run. config: the file's data after overrides;
    digest: hash of what determines the results (config with file contents in place of paths).
    aiding: the file's `aiding` section (NHC, odometer, heading, ZUPT settings) as given, or None;
    measurements: the aiding sources it describes (`torchins.aiding.Measurement`s), run after the GNSS ones.
    """

    name: str
    trajectory: Any
    gnss: Any
    truth_models: list
    noise: list
    truth_text: list
    instances: list
    selected: list
    axis: str | None
    unit: str
    calibration: CalibrationSpec | None
    filters: dict
    initial: Any
    sensor_p0: Any
    truth_start: str
    conventions: str
    n_runs: int
    seed: int
    output_rate: float
    device: str
    dtype: torch.dtype
    chunk_size: int
    threads: int | None
    shared_gain: bool
    outputs: dict
    source: str
    config: dict
    digest: str
    aiding: dict | None = None
    measurements: tuple = ()
    earlier_digests: tuple = ()  # this study's digests under the random generators of earlier versions

    @property
    def is_sweep(self) -> bool:
        return self.axis is not None

    @property
    def repeats(self) -> int:
        return self.calibration.repeats if self.calibration is not None else 1

    def cells(self) -> list[tuple[int, str, int | None]]:
        """(instance index, filter name, calibration draw or None) of every cell to run: instance-major, then
        draw by draw (the calibrated filters of one draw share its recording), the fixed filters last."""
        fitted = [f for f in self.filters if self.filters[f].calibrated]
        fixed = [f for f in self.filters if not self.filters[f].calibrated]
        out = []
        for i in self.selected:
            out += [(i, f, d) for d in range(self.repeats) for f in fitted]
            out += [(i, f, None) for f in fixed]
        return out

    def cell_id(self, instance: int, filter_name: str, draw: int | None = None) -> str:
        slug = slug_of(filter_name)
        if draw is not None and self.repeats > 1:
            slug = f"d{draw:02d}-{slug}"
        return f"i{instance:03d}-{slug}" if self.is_sweep else slug


def slug_of(name: str) -> str:
    """`name` as a file-name component: runs of other characters than letters, digits and _ . - become _."""
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("_") or "model"

