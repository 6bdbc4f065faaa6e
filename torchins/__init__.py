"""torchins: Monte-Carlo evaluation of inertial navigation systems and stochastic calibration of IMUs."""
from __future__ import annotations

import importlib

__version__ = "0.1.0"

# Public names resolved on first use, so that `import torchins` stays fast and light.
_LAZY = {
    "Trajectory": "trajectory",
    "imu_from_trajectory": "imu",
    "mechanize": "imu",
    "GRAVITY": "imu",
    "SensorModel": "processes",
    "parse_model": "processes",
    "GNSS": "aiding",
    "Outage": "aiding",
    "monte_carlo": "montecarlo",
    "RunOptions": "options",
    "Problem": "problem",
    "build_problem": "problem",
    "MonteCarloResult": "results",
    "TorchinsError": "errors",
    "ImuModel": "statespace",
    "InitialError": "ekf",
    "ImuNoise": "noise",
    "ModelNoise": "noise",
    "StaticNoise": "noise",
    "WN": "processes",
    "QN": "processes",
    "RW": "processes",
    "DR": "processes",
    "AR1": "processes",
    "RC": "processes",
    "run_scenario": "scenario",
    "sensor_model": "sensors",
    "sensor_models": "sensors",
}
_MODULES = {"so3", "processes", "trajectory", "generators", "imu", "data", "rng", "metrics", "calibration",
            "aiding", "noise", "ekf", "montecarlo", "results", "cli", "errors", "plots",
            "statespace", "scenario", "study", "tuning", "config", "sensors", "options", "problem", "loop",
            "filters"}


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    if name in _MODULES:
        return importlib.import_module(f".{name}", __name__)
    raise AttributeError(f"module 'torchins' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_LAZY) | _MODULES)
