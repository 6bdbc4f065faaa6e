"""Stochastic calibration of inertial sensors (the paper's section III).

static recording -> `wavelet_variance` / `allan_variance` -> `gmwm` (+ `rank_models`, `select_model`) or
`avlr` / `avlr_auto`; or the recording itself -> `fit_mle` (exact Kalman-filter likelihood) -> a
`torchins.processes` model for the noise generator and the filter. `plugins` runs any of them, or a
user's calibrator, through one protocol.
"""
from .avlr import AVLRResult, avlr, avlr_auto, turn_on_bias
from .gmwm import BootstrapResult, GMWMResult, gmwm, gmwm_bootstrap, objective_at
from .likelihood import log_likelihood
from .mle import MLEResult, fit_mle
from .plugins import CalibrationOutput, Recording, calibrators, register_calibrator, resolve_calibrator, run_calibrator
from .selection import ModelRanking, rank_models, select_model, submodels, wic
from .variance import AllanVariance, WaveletVariance, allan_variance, load_av_json, load_wv_json, wavelet_variance

__all__ = ["AVLRResult", "AllanVariance", "BootstrapResult", "CalibrationOutput", "GMWMResult", "MLEResult",
           "ModelRanking", "Recording", "WaveletVariance", "allan_variance", "avlr", "avlr_auto", "calibrate_command",
           "calibrators", "fit_mle", "gmwm", "gmwm_bootstrap", "load_av_json", "load_wv_json", "log_likelihood",
           "objective_at", "plot_av", "plot_wv", "rank_models", "register_calibrator", "resolve_calibrator",
           "run_calibrator", "select_model", "submodels", "turn_on_bias", "wavelet_variance", "wic"]


def __getattr__(name):
    # matplotlib and file I/O load only when plots or the command are used
    if name in ("plot_wv", "plot_av"):
        from . import plot
        return getattr(plot, name)
    if name == "calibrate_command":
        from .command import calibrate_command
        return calibrate_command
    raise AttributeError(f"module 'torchins.calibration' has no attribute {name!r}")
