"""Building a scenario: a file's data read into its schema (`torchins.scenario.schema`, `schema_filters`), then
into the objects the cells of a study take (trajectory, GNSS, noise sources, filter models, calibration
settings) with the checks that need them, and the study's digest (`torchins.scenario.digest`).
`run_monte_carlo` is the one place where a cell calls `torchins.monte_carlo`.
"""
from __future__ import annotations

__all__ = ["ScenarioFile", "build_scenario", "calibration_spec", "filter_specs", "gnss_of", "load_scenario",
           "run_monte_carlo"]

import dataclasses
import pathlib
from typing import TYPE_CHECKING, Callable, Sequence

from ..aiding import GNSS, Outage
from ..aiding.config import aiding_from_config
from ..config import Section, load_yaml
from ..datafiles import FileHashes
from ..ekf import InitialError
from ..errors import TorchinsError, describe
from ..montecarlo import monte_carlo
from ..options import RunOptions
from .digest import EARLIER_GENERATORS, random_generator, study_digest
from .files import resolve
from .schema import (
    GnssSection,
    InitialSection,
    InstancesSection,
    Settings,
    TrajectorySection,
    TruthSection,
    device_problem,
    dividing_rate,
)
from .schema_filters import CalibrationSection, FiltersSection, OutputsSection, Variant
from .sources import ScenarioCache, calibration_recording, trajectory, truth_sources
from .specs import CALIBRATED, CalibrationSpec, FilterSpec, Scenario
from .templates import apply_overrides, parse_imu_model, parse_sensor_model

if TYPE_CHECKING:
    from ..results import MonteCarloResult
    from ..statespace import ImuModel


@dataclasses.dataclass(frozen=True)
class ScenarioFile:
    """A scenario file's sections, read and checked (`hashes`: path -> SHA-256 of the files read so far)."""

    settings: Settings
    initial: InitialSection
    trajectory: TrajectorySection
    gnss: GnssSection
    instances: InstancesSection
    truth: TruthSection
    calibration: CalibrationSection | None
    filters: FiltersSection
    outputs: OutputsSection

    @classmethod
    def read(cls, root: Section, path: pathlib.Path, hashes: dict) -> "ScenarioFile":
        base = path.resolve().parent
        settings = Settings.read(root, path)
        initial = InitialSection.read(root.section("initial"), settings.conventions)
        traj = TrajectorySection.read(root.section("trajectory"), base, hashes)
        gnss = GnssSection.read(root.section("gnss"))
        instances = InstancesSection.read(root.section("instances"))
        truth = TruthSection.read(root.section("truth"))
        calibration = CalibrationSection.read(root.section("calibration"), settings.seed, truth.has_model)
        filters = FiltersSection.read(root.section("filters"), calibration, truth.has_model)
        outputs = OutputsSection.read(root.section("outputs"), filters)
        return cls(settings, initial, traj, gnss, instances, truth, calibration, filters, outputs)


# ------------------------------------------------------------------------------------------------ objects
def gnss_of(gs: GnssSection, traj) -> GNSS:
    """The `GNSS` of the gnss section (its values checked by `GNSS` itself), its fix plan checked against the
    trajectory (rate dividing the IMU rate, outage windows inside the flight)."""
    try:
        gnss = GNSS(**gs.fields)
        gnss.plan_times(traj.t, float(traj.freq))
    except TorchinsError as e:  # "GNSS: rate = ...": the file's "gnss" names it
        raise gs.at.error(None, str(e).removeprefix("GNSS: ")) from None
    numbers = {k: float(getattr(gnss, k)) for k in ("rate", "sigma_h", "sigma_v", "sigma_vel")}
    return dataclasses.replace(gnss, **numbers, baro=None if gnss.baro is None else float(gnss.baro),
                               outages=tuple(Outage(float(o.start), float(o.end)) for o in gnss.outages))


def _settings(v: Variant, freq: float) -> dict:
    """The fit settings of a calibrated filter, GMWM structures read at the IMU rate `freq` (Hz)."""
    if v.method != "gmwm":
        return dict(v.settings)
    return {s: parse_sensor_model(v.at, s, freq, structure=True) for s in ("gyro", "accel")} | v.settings


def calibration_spec(cs: CalibrationSection | None, base: pathlib.Path, freq: float,
                     hashes: dict) -> CalibrationSpec | None:
    """The `CalibrationSpec` of the calibration section (None without one), its real recording read."""
    if cs is None:
        return None
    sec, repeats = cs.at, cs.repeats
    variants = {label: (v.method, _settings(v, freq)) for label, v in cs.variants.items()}
    static = None
    if cs.static:
        static = calibration_recording(sec, base, hashes, freq)
        n_samples = len(static) // repeats if cs.duration is None else int(round(cs.duration * freq))
        if n_samples * repeats > len(static):
            raise sec.error("duration", f"{repeats} draw(s) of {n_samples / freq:g} s: expected at most the "
                                        f"recording's {static.duration:g} s in all (draws are consecutive windows)")
    else:
        n_samples = int(round(cs.duration * freq))
    if n_samples < 64:
        raise sec.error("duration", f"{n_samples} samples: expected at least 64 samples for a wavelet variance")
    gm = next((v[1] for v in variants.values() if v[0] == "gmwm"), {})
    av = next((v[1] for v in variants.values() if v[0] == "avlr"), {})
    return CalibrationSpec(methods=cs.methods, n_samples=n_samples, static=static, gmwm=gm, avlr=av, seed=cs.seed,
                           max_tau_c=cs.max_tau_c, variants=variants, repeats=repeats)


def filter_specs(fs: FiltersSection, calib: CalibrationSpec | None, freq: float) -> dict:
    """Filter name -> `FilterSpec`, fixed models read at the IMU rate `freq` (Hz)."""
    out = {}
    for name, kind in fs.kinds.items():
        if kind in CALIBRATED:
            out[name] = FilterSpec(name, kind, options=calib.variants[name][1])
        elif kind == "truth":
            out[name] = FilterSpec(name, "truth")
        else:
            out[name] = FilterSpec(name, "model", parse_imu_model(fs.at.section(name), freq))
    return out


# ------------------------------------------------------------------------------------------------ scenarios
def build_scenario(data: dict, path: str | pathlib.Path, cache: ScenarioCache | None = None) -> Scenario:
    """Validate the data of a scenario file read from `path` (relative paths resolve against its folder) and
    build its objects. cache: a `ScenarioCache` to reuse file digests and recorded flights of earlier builds."""
    path = pathlib.Path(path)
    root = Section(data, str(path))
    base = path.resolve().parent
    hashes = FileHashes(cache.digests if cache is not None else None)
    f = ScenarioFile.read(root, path, hashes)
    s = f.settings
    traj = trajectory(f.trajectory, hashes, cache)
    freq = float(traj.freq)
    output_rate = dividing_rate(root, "output_rate", s.output_rate, freq)
    gnss = gnss_of(f.gnss, traj)
    truth = truth_sources(f.truth, base, traj, f.instances.instances, hashes, f.initial.truth)
    calib = calibration_spec(f.calibration, base, freq, hashes)
    filters = filter_specs(f.filters, calib, freq)
    ini = f.initial
    inst = f.instances
    return Scenario(
        name=s.name, trajectory=traj, gnss=gnss, truth_models=[t[0] for t in truth], noise=[t[1] for t in truth],
        truth_text=[t[2] for t in truth], instances=inst.instances, selected=inst.selected, axis=inst.axis,
        unit=inst.unit, calibration=calib, filters=filters,
        initial=InitialError(position=ini.position, velocity=ini.velocity, attitude=ini.attitude),
        sensor_p0=ini.sensors, truth_start=ini.truth, conventions=s.conventions, n_runs=s.n_runs, seed=s.seed,
        output_rate=output_rate, device=s.device, dtype=s.dtype, chunk_size=s.chunk_size, threads=s.threads,
        shared_gain=s.shared_gain, outputs=f.outputs.as_dict(), source=str(path), config=data,
        digest=study_digest(data, hashes, random_generator(s.device)), aiding=s.aiding,
        measurements=tuple(aiding_from_config(s.aiding, f"{path}: aiding")),
        earlier_digests=tuple(study_digest(data, hashes, g) for g in EARLIER_GENERATORS),
    )


def load_scenario(config: str | pathlib.Path, n_runs: int | None = None, seed: int | None = None,
                  device: str | None = None, overrides: Sequence[str] = (), instances: int | Sequence[int] | None = None,
                  cache: ScenarioCache | None = None) -> Scenario:
    """Read and validate a scenario or study file (or a built-in name) before any work starts.

    Args:
        config: a YAML file, or the name of a built-in scenario (`builtin_scenarios()`).
        n_runs, seed, device: replace the file's values.
        overrides: `key.path=value` strings applied to the file's data first (values parsed as YAML).
        instances: run only that many instances of a sweep, spread evenly over it (or a list of indices); same
            as `instances.select`.
        cache: see `build_scenario`.

    Returns:
        `Scenario`: the validated study, its trajectory, truth, filters and settings.

    Raises:
        TorchinsError: naming the file, the key and what was expected.

    Example:
        >>> sc = load_scenario("quickstart", n_runs=10, overrides=["gnss.outages=[[60, 90]]"])
        >>> sc.n_runs, sc.gnss.outages[0].start
        (10, 60.0)
    """
    path = resolve(config)
    raw = load_yaml(path)
    data = apply_overrides(raw.data, overrides, str(path))
    if n_runs is not None:
        data["n_runs"] = n_runs
    if seed is not None:
        data["seed"] = seed
    if device is not None:
        problem = device_problem(str(device))
        if problem is not None:  # named as what the caller gave, not as the file's key
            raise TorchinsError(f"device (the --device option, device= in Python): {problem}")
        data["device"] = str(device)
    if instances is not None:
        if not isinstance(data.get("instances"), dict):
            raise TorchinsError(f"{path}: instances = {describe(instances)} given, but the file has no instances "
                                "section to select from")
        data["instances"] = dict(data["instances"], select=instances)
    return build_scenario(data, path, cache)


# ------------------------------------------------------------------------------------------------ Monte-Carlo
def run_monte_carlo(sc: Scenario, instance: int, model: "ImuModel", progress: Callable | None = None
                    ) -> "MonteCarloResult":
    """The Monte-Carlo run of a cell: instance `instance`'s noise, filter `model` (an `ImuModel`), and the
    scenario's GNSS, initial errors and execution settings -> `MonteCarloResult` (diverged runs recorded)."""
    opt = RunOptions(device=sc.device, dtype=sc.dtype, chunk_size=sc.chunk_size, threads=sc.threads,
                     progress=progress if progress is not None else False, shared_gain=sc.shared_gain,
                     divergence="record")
    return monte_carlo(sc.trajectory, truth=sc.noise[instance], filter_model=model, aiding=[sc.gnss, *sc.measurements],
                       n_runs=sc.n_runs, seed=sc.seed, output_rate=sc.output_rate, p0=sc.initial,
                       sensor_p0=sc.sensor_p0, options=opt)
