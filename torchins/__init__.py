"""torchins: Monte-Carlo evaluation of inertial navigation systems and stochastic calibration of IMUs."""
from __future__ import annotations

import importlib

__version__ = "0.1.0"

# Public names resolved on first use, so that `import torchins` stays fast and light.
_LAZY = {
    # trajectories and the noise-free IMU
    "Trajectory": "trajectory",
    "imu_from_trajectory": "imu",
    "mechanize": "imu",
    "GRAVITY": "imu",
    # sensor error models
    "Process": "processes",
    "Sum": "processes",
    "SensorModel": "processes",
    "parse_model": "processes",
    "WN": "processes",
    "QN": "processes",
    "RW": "processes",
    "DR": "processes",
    "AR1": "processes",
    "RC": "processes",
    "ImuModel": "statespace",
    "sensor_model": "sensors",
    "sensor_models": "sensors",
    # aiding
    "Measurement": "aiding",
    "GNSS": "aiding",
    "Outage": "aiding",
    "NonHolonomic": "aiding",
    "Odometer": "aiding",
    "Heading": "aiding",
    "ZeroVelocity": "aiding",
    # Monte-Carlo evaluation
    "monte_carlo": "montecarlo",
    "RunOptions": "options",
    "Problem": "problem",
    "build_problem": "problem",
    "MonteCarloResult": "results",
    "InitialError": "ekf",
    "ImuNoise": "noise",
    "ModelNoise": "noise",
    "StaticNoise": "noise",
    "error_budget": "budget",
    "Budget": "budget",
    # calibration
    "wavelet_variance": "calibration",
    "allan_variance": "calibration",
    "gmwm": "calibration",
    "avlr": "calibration",
    "fit_mle": "calibration",
    # scenario files and studies
    "load_scenario": "scenario",
    "run_scenario": "study",
    "run_study": "study",
    "TorchinsError": "errors",
}
_MODULES = {"so3", "processes", "trajectory", "generators", "imu", "data", "rng", "metrics", "calibration",
            "aiding", "noise", "ekf", "montecarlo", "results", "cli", "errors", "plots",
            "statespace", "scenario", "study", "tuning", "config", "sensors", "options", "problem", "loop",
            "filters", "budget", "navigation_errors", "conventions"}

__all__ = sorted(_LAZY) + ["__version__"]


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    if name in _MODULES:
        return importlib.import_module(f".{name}", __name__)
    raise AttributeError(f"module 'torchins' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_LAZY) | _MODULES)
