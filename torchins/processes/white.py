"""White noise (WN) and quantisation noise (QN)."""
from __future__ import annotations

__all__ = ["QN", "WN"]

import math

import torch

from .base import _POS, Difference, Process, StateBlock, StateRow, White, _like_inputs, _positive, _t


class WN(Process):
    """White noise: per-sample variance sigma2 (unit^2). IEEE-952 N (angle/velocity random walk): N^2 = sigma2/f."""

    name, param_names, n_states = "WN", ("sigma2",), 0
    bounds, transforms, wv_amplitude = {"sigma2": _POS}, {"sigma2": "log"}, "sigma2"

    def state_block(self, p):
        return StateBlock(white=p("sigma2"))

    def sampler_term(self):
        return White(math.sqrt(self._float("sigma2", "sampling")))

    def resampled(self, r):
        return WN(sigma2=self.sigma2 * r)

    def _haar_wv(self, tau):
        return self._p("sigma2", "computing its wavelet variance") / tau

    def ieee952(self, freq):
        """Random-walk coefficient N (unit/sqrt(Hz), e.g. rad/s/sqrt(Hz) = rad/sqrt(s)) at rate `freq` (Hz)."""
        _positive("WN.ieee952", "freq", freq)
        return _like_inputs(torch.sqrt(self._p("sigma2", "converting it") / _t(freq)), self.sigma2, freq)

    @classmethod
    def from_ieee(cls, N, freq) -> "WN":
        """WN with N^2 / tau_s Allan variance: sigma2 = N^2 f."""
        _positive("WN.from_ieee", "freq", freq)
        _positive("WN.from_ieee", "N", N, allow_zero=True)
        return cls(_like_inputs(_t(N) ** 2 * _t(freq), N, freq))




class QN(Process):
    """Quantisation noise (MA(1) of the module docstring), q2 in unit^2. IEEE-952 Q (unit*s): Q^2 = q2/f^2."""

    name, param_names, n_states = "QN", ("q2",), 1
    bounds, transforms, wv_amplitude, zero_start = {"q2": _POS}, {"q2": "log"}, "q2", False

    def state_block(self, p):
        # sqrt(q2) u_k is white noise of sample k and the next state z_{k+1} = sqrt(q2) u_k (c = -1)
        q2 = p("q2")
        return StateBlock(white=q2, rows=(StateRow(phi=p.zero, q=q2, c=-p.one, p0=q2, cross=q2),))

    def sampler_term(self):
        return Difference(math.sqrt(self._float("q2", "sampling")))

    def resampled(self, r):
        return QN(q2=self.q2 * r * r)

    def _haar_wv(self, tau):
        return 6.0 * self._p("q2", "computing its wavelet variance") / tau**2

    def ieee952(self, freq):
        """Quantisation coefficient Q (unit*s, e.g. rad for a gyro) at rate `freq` (Hz)."""
        _positive("QN.ieee952", "freq", freq)
        return _like_inputs(torch.sqrt(self._p("q2", "converting it")) / _t(freq), self.q2, freq)

    @classmethod
    def from_ieee(cls, Q, freq) -> "QN":
        """QN with 3 Q^2 / tau_s^2 Allan variance: q2 = (Q f)^2."""
        _positive("QN.from_ieee", "freq", freq)
        _positive("QN.from_ieee", "Q", Q, allow_zero=True)
        return cls(_like_inputs((_t(Q) * _t(freq)) ** 2, Q, freq))


