"""Stochastic calibration of inertial sensors: empirical wavelet and Allan variances, GMWM, AVLR."""
from .variance import (AllanVariance, WaveletVariance, allan_variance, load_av_json, load_wv_json,
                       wavelet_variance)
