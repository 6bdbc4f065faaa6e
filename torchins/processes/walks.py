"""Processes that integrate: random walk (RW), deterministic drift (DR) and random constant (RC)."""
from __future__ import annotations

__all__ = ["DR", "RC", "RW"]

import math

import torch

from .base import _POS, Constant, Process, Ramp, Recursion, StateBlock, StateRow, _check, _like_inputs, _positive, _t


class RW(Process):
    """Random walk, innovation variance gamma2 (unit^2) per sample. IEEE-952 K (rate random walk): K^2 = gamma2 f."""

    name, param_names, n_states = "RW", ("gamma2",), 1
    bounds, transforms, wv_amplitude = {"gamma2": _POS}, {"gamma2": "log"}, "gamma2"

    def state_block(self, p):
        g2 = p("gamma2")
        return StateBlock(rows=(StateRow(phi=p.one, q=g2, c=p.one, p0=g2),))

    def sampler_term(self):
        return Recursion(1.0, math.sqrt(self._float("gamma2", "sampling")))

    def resampled(self, r):
        return RW(gamma2=self.gamma2 / r)

    def _haar_wv(self, tau):
        return self._p("gamma2", "computing its wavelet variance") * (tau**2 + 2.0) / (12.0 * tau)

    def ieee952(self, freq):
        """Rate random-walk coefficient K (unit*sqrt(Hz), e.g. rad/s/sqrt(s)) at rate `freq` (Hz)."""
        _positive("RW.ieee952", "freq", freq)
        return _like_inputs(torch.sqrt(self._p("gamma2", "converting it") * _t(freq)), self.gamma2, freq)

    @classmethod
    def from_ieee(cls, K, freq) -> "RW":
        """RW with K^2 tau_s / 3 Allan variance at long clusters: gamma2 = K^2 / f."""
        _positive("RW.from_ieee", "freq", freq)
        _positive("RW.from_ieee", "K", K, allow_zero=True)
        return cls(_like_inputs(_t(K) ** 2 / _t(freq), K, freq))




class DR(Process):
    """Deterministic drift, omega (unit) per sample. IEEE-952 rate ramp R (unit/s): R = omega f."""

    name, param_names, n_states = "DR", ("omega",), 1
    bounds, transforms = {"omega": (-math.inf, math.inf, True, True)}, {"omega": "identity"}
    wv_amplitude, wv_signed = "omega", True  # the WV sees omega^2

    def state_block(self, p):
        # the filter compensates the known drift exactly; its state never gets a gain
        om = p("omega")
        return StateBlock(rows=(StateRow(phi=p.one, q=p.zero, c=p.one, p0=p.zero, drift=om, x0=om),))

    def sampler_term(self):
        return Ramp(self._float("omega", "sampling"))

    def resampled(self, r):
        return DR(omega=self.omega / r)

    def amplitude(self) -> float:
        return float(self.omega) ** 2

    @classmethod
    def from_fit(cls, amplitude, shape, sign):
        return cls(omega=math.copysign(math.sqrt(amplitude), sign))

    def _haar_wv(self, tau):
        return self._p("omega", "computing its wavelet variance") ** 2 * tau**2 / 16.0

    def ieee952(self, freq):
        """Rate-ramp coefficient R (unit/s, e.g. rad/s^2) at rate `freq` (Hz)."""
        _positive("DR.ieee952", "freq", freq)
        return _like_inputs(self._p("omega", "converting it") * _t(freq), self.omega, freq)

    @classmethod
    def from_ieee(cls, R, freq) -> "DR":
        """DR with R^2 tau_s^2 / 2 Allan variance: omega = R / f."""
        _positive("DR.from_ieee", "freq", freq)
        _check("DR.from_ieee", "R", R, -math.inf, math.inf, True, True)
        return cls(_like_inputs(_t(R) / _t(freq), R, freq))




class RC(Process):
    """Random constant (turn-on bias) of variance sigma2 (unit^2); invisible to the wavelet variance."""

    name, param_names, n_states = "RC", ("sigma2",), 1
    bounds, transforms, zero_start = {"sigma2": _POS}, {"sigma2": "log"}, False

    def state_block(self, p):
        return StateBlock(rows=(StateRow(phi=p.one, q=p.zero, c=p.one, p0=p("sigma2")),))

    def sampler_term(self):
        return Constant(math.sqrt(self._float("sigma2", "sampling")))

    def resampled(self, r):
        return self

    def _haar_wv(self, tau):
        return self._p("sigma2", "computing its wavelet variance") * torch.zeros_like(tau)

