"""Scenario and study files: one YAML file describes a whole evaluation, validated before any work starts.

A file describes a trajectory, GNSS, the true IMU noise and the candidate filter models. Filter models are
given directly, or produced by stochastic calibration (GMWM, AVLR) of a static recording: a synthetic one
sampled from the true model, or a real one. With an `instances` section the true model is a template swept
over parameter values (the paper's sections V-VI); every (instance, filter) pair is one independent cell of
the study (`torchins.study`).

Every key of every section, with its type, default, unit and meaning, is in the reference generated from the
schema, docs/scenario_reference.md (`reference_markdown()`, the tables of `torchins.scenario.reference`;
`torchins reference` prints it). A short file:

    name: quickstart
    trajectory: {generator: figure_eight, duration: 120, freq: 100}
    gnss: {rate: 1, sigma_h: 1.0, sigma_v: 2.0, outages: [[60, 90]]}
    truth: {gyro: "WN(sigma2=1e-12) + GM(tau_c=100, variance=5e-8)", accel: "WN(sigma2=2.5e-9)"}
    filters: {true model: truth, white noise: {gyro: "WN(sigma2=1e-12)", accel: "WN(sigma2=2.5e-9)"}}
    n_runs: 200

`load_scenario` returns a validated `Scenario`; `torchins.study.run_scenario` runs it as a study (`run_study`),
writes the report, and returns the summary text. An `aiding` section ({nhc: ..., odometer: ..., heading: ...,
zupt: ...}) is kept as given in `Scenario.aiding`.

Modules: `schema` and `schema_filters` (one frozen dataclass per section, checked), `templates` (overrides,
placeholders, the continuous GM form, model strings), `sources` (trajectory, noise sources, recordings; the
`ScenarioCache`), `build` (the `Scenario` and its Monte-Carlo call), `digest` (the study digest), `specs`
(`Scenario`, `FilterSpec`, `CalibrationSpec`), `files` (built-in scenario files), `reference` (the documentation
of every key).
"""
from ..datafiles import data_file
from ..recording_pool import RecordingPool
from .build import ScenarioFile, build_scenario, load_scenario, run_monte_carlo
from .digest import UNHASHED, random_generator, study_digest
from .files import builtin_scenarios
from .reference import reference_markdown
from .schema import GENERATORS, TOP_KEYS
from .schema_filters import AVLR_RULES
from .sources import ScenarioCache
from .specs import METHOD_LABELS, METHODS, CalibrationSpec, FilterSpec, Scenario, slug_of
from .templates import apply_overrides, continuous_gm

# the names these had when the scenario was one module
_data_file, _continuous, _slug = data_file, continuous_gm, slug_of

__all__ = ["AVLR_RULES", "GENERATORS", "METHODS", "METHOD_LABELS", "TOP_KEYS", "UNHASHED", "CalibrationSpec",
           "FilterSpec", "RecordingPool", "Scenario", "ScenarioCache", "ScenarioFile", "apply_overrides",
           "build_scenario", "builtin_scenarios", "load_scenario", "random_generator", "reference_markdown", "run_monte_carlo",
           "slug_of", "study_digest"]
