"""Scenario and study files: one YAML file describes a whole evaluation, validated before any work starts.

A file describes a trajectory, GNSS, the true IMU noise and the candidate filter models. Filter models are
given directly, or produced by stochastic calibration (GMWM, AVLR) of a static recording: a synthetic one
sampled from the true model, or a real one. With an `instances` section the true model is a template swept
over parameter values (the paper's sections V-VI); every (instance, filter) pair is one independent cell of
the study (`torchins.study`). Every key but `truth` has a default (in a calibration section: but `methods`, the
`duration` of a synthetic recording and, for GMWM, the structures); units are SI; model strings are discrete,
per sample at the IMU rate (`torchins.processes`), and may write a Gauss-Markov process in continuous form
`GM(tau_c=100, variance=1e-8)` (correlation time s, stationary variance unit^2).

    name: quickstart                      # default: the file's name; output folder torchins-out/<name>
    trajectory:                           # a built-in generator ...
      generator: figure_eight             #   figure_eight | fixed_wing_survey | car_drive | static
      duration: 120                       #   s
      freq: 100                           #   IMU rate, Hz
    # trajectory: {data: uav_flight_600s, smooth: true, start: 0, duration: 600}
    #   ... or a recorded flight: `data` names a file of the data folder, `file` is a CSV path (relative to
    #   this file); smooth: true | false | {cutoff: [5, 5, 2], attitude_cutoff: 10} (Hz); freq resamples;
    #   columns t,north,east,down or t,lat,lon,height (WGS-84, to NED at `origin: [lat, lon, height]`,
    #   default the first sample), attitudes roll,pitch,yaw or qw..qz; angles: rad | deg (undeclared: rad,
    #   refused if evidently degrees); resample: true | Hz for irregular time stamps (torchins.trajectory_csv)
    gnss: {rate: 1, sigma_h: 1.0, sigma_v: 2.0, velocity: false, sigma_vel: 0.1, baro: null,
           outages: [[60, 90]]}           # outage windows [t_start, t_end) in s
    instances:                            # optional sweep: one true model per instance
      parameters:                         #   each a list, or {logspace: [lo, hi], count: n} (decades),
        tau_c: {logspace: [-2, 4], count: 12}   # or {linspace: [lo, hi], count: n}; lists zip together
      axis: tau_c                         #   parameter labelling the figures (default: the first)
      unit: s
      select: null                        #   run only these instance indices (or a count, spread evenly)
    truth:                                # true IMU errors: model strings ({name} = instance parameter) ...
      gyro: "WN(sigma2=1e-12) + GM(tau_c={tau_c}, variance=5e-8)"
      accel: "WN(sigma2=2.5e-9)"
    # truth: {gyro: "sensor:navchip", accel: "sensor:navchip"}   # ... or built-in sensor models (torchins.sensors)
    # truth: {static: [adis16405_imu2, adis16405_imu3], remove_mean: true}   # ... or real recordings
    # truth: {gyro: {static: rec.npz}, accel: "WN(sigma2=1e-4)"}             # ... or one sensor of one
    # a recording: a data-set name, a path (.npz, .csv, .mat) or {file: rec.csv, units: {gyro: deg/s,
    #   accel: g}, columns: {gyro: [wx, wy, wz], ...}, time_unit: ms, freq: 100} (torchins.recordings)
    calibration:                          # filters fitted to a static recording
      methods: [gmwm, avlr]               #   gmwm | avlr | both; filters named GMWM and AVLR; or variants
                                          #   {method: avlr, name: AVLR-long, rule: long} (own settings)
      repeats: 1                          #   independent calibration recordings per instance (K draws)
      duration: 10800                     #   s of synthetic recording sampled from the truth, or
      # static: adis16405_imu1            #   a real recording (then duration, if given, keeps its start)
      gmwm: {gyro: "WN + AR1", accel: "WN", n_starts: 200, weights: ci, robust: false}
                                          #   weights: ci | diag; robust: robust wavelet variance
      avlr: {gyro: auto, accel: auto}     #   auto (white noise + random walk regions found automatically)
                                          #   or regions {wn: [tau_lo, tau_hi], rw: [...], ...} in s;
                                          #   rule: short | long (auto's white-noise line: shortest or longest
                                          #   -1/2 region); turn_on_bias: true adds RC(recording variance - WN)
      seed: 0                             #   default: the top-level seed
      max_tau_c: recording                #   bound fitted AR1 correlation times (s, or the recording's
                                          #   length); default null: the fits as they are
    filters:                              # more named filter models: {gyro: ..., accel: ...} or `truth`
      true model: truth
    conventions: realistic                # initial-condition preset: realistic | paper (torchins.conventions)
    initial:                              # each key defaults to the preset's value
      position: 1.0                       #   sigmas of the initial navigation error (m, m/s, rad); 0 allowed:
      velocity: 0.1                       #   the filter then starts at the true state with P0 = 0
      attitude: 0.01
      sensors: stationary                 #   filter's initial sensor-state variances: stationary | zero |
                                          #   {gyro: {AR1: zero, RW: 1e-12}, accel: stationary} (unit^2)
      truth: stationary                   #   truth Gauss-Markov states: stationary law | zero (x_{-1} = 0)
    n_runs: 200
    seed: 0
    output_rate: 1                        # Hz
    outputs:
      compare: [AVLR, GMWM]               # relative error A / B in the report, or a list of pairs (default:
                                          #   every calibrated filter vs GMWM, else the first two filters)
      windows: {converge: 60, after: 60}  # s: summary windows are "before" (from converge s after the start to
                                          #   the first outage), "outage" and "after" (that long after each)
      level: 0.7                          # coverage level, in (0, 1)
      alpha: 0.05                         # NEES bounds level 1 - alpha, alpha in (0, 1)
      runs: false                         # also keep every cell's full Monte-Carlo result (large)
    device: cpu
    dtype: float64
    chunk_size: 512                       # replicates per batch (memory only; results do not depend on it)
    threads: 1                            # intra-op torch threads per batch (null: torch's choice)
    shared_gain: false                    # covariance-analysis mode (see torchins.monte_carlo): one reference
                                          #   covariance and gain per step for all runs; much faster

`load_scenario` returns a validated `Scenario`; `torchins.study.run_scenario` runs it as a study (`run_study`),
writes the report, and returns the summary text. An `aiding` section ({nhc: ..., odometer: ..., heading: ...,
zupt: ...}) is kept as given in `Scenario.aiding`.

Modules: `schema` and `schema_filters` (one frozen dataclass per section, checked), `templates` (overrides,
placeholders, the continuous GM form, model strings), `sources` (trajectory, noise sources, recordings; the
`ScenarioCache`), `build` (the `Scenario` and its Monte-Carlo call), `digest` (the study digest), `specs`
(`Scenario`, `FilterSpec`, `CalibrationSpec`), `files` (built-in scenario files).
"""
from ..datafiles import data_file
from ..recording_pool import RecordingPool
from .build import ScenarioFile, build_scenario, load_scenario, run_monte_carlo
from .digest import UNHASHED, random_generator, study_digest
from .files import builtin_scenarios
from .schema import GENERATORS, TOP_KEYS
from .schema_filters import AVLR_RULES
from .sources import ScenarioCache
from .specs import METHOD_LABELS, METHODS, CalibrationSpec, FilterSpec, Scenario, slug_of
from .templates import apply_overrides, continuous_gm

# the names these had when the scenario was one module
_data_file, _continuous, _slug = data_file, continuous_gm, slug_of

__all__ = ["AVLR_RULES", "GENERATORS", "METHODS", "METHOD_LABELS", "TOP_KEYS", "UNHASHED", "CalibrationSpec",
           "FilterSpec", "RecordingPool", "Scenario", "ScenarioCache", "ScenarioFile", "apply_overrides",
           "build_scenario", "builtin_scenarios", "load_scenario", "random_generator", "run_monte_carlo",
           "slug_of", "study_digest"]
