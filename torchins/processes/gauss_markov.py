"""First-order autoregression (AR1, discrete Gauss-Markov) and its cancellation-free Haar WV."""
from __future__ import annotations

__all__ = ["AR1"]

import math
from typing import Sequence

import torch

from .base import _POS, Process, Recursion, StateBlock, StateRow, _like_inputs, _positive, _t


def _horner(coeffs: Sequence[float], x: torch.Tensor) -> torch.Tensor:
    """sum_k coeffs[k] x^k."""
    acc = torch.full_like(x, coeffs[-1])
    for c in reversed(coeffs[:-1]):
        acc = acc * x + c
    return acc


# f(y) = 2y - 3 + 4 exp(-y) - exp(-2y) = sum_{n>=3} (-1)^(n+1) (2^n - 4) y^n / n!, O(y^3) at 0
_F_SERIES = [(-1) ** (n + 1) * (2.0**n - 4.0) / math.factorial(n) for n in range(3, 31)]
# sinh(a) - a = a^3 sum_{k>=0} a^(2k) / (2k+3)!
_SINH_SERIES = [1.0 / math.factorial(2 * k + 3) for k in range(11)]


def _f_cubic(y: torch.Tensor) -> torch.Tensor:
    """2y - 3 + 4 exp(-y) - exp(-2y) for y >= 0 without cancellation (series below 1)."""
    small = y < 1.0
    ys = torch.where(small, y, torch.full_like(y, 0.5))
    yl = torch.where(small, torch.full_like(y, 2.0), y)
    series = ys**3 * _horner(_F_SERIES, ys)
    direct = 2.0 * yl - 3.0 + 4.0 * torch.exp(-yl) - torch.exp(-2.0 * yl)
    return torch.where(small, series, direct)


def _ar1_haar_wv(phi: torch.Tensor, sigma2: torch.Tensor, L: torch.Tensor) -> torch.Tensor:
    """Haar WV of AR1(phi, sigma2) at scale tau = 2L (tensors broadcast together; float64; differentiable).

    WV = sigma2 N / (2 L^2 (1-phi)^2 (1-phi^2)),  N = L (1-phi^2) - 3 phi + 4 phi^(L+1) - phi^(2L+1).
    N has a triple root at phi = 1, so for phi > 1/2 it is rewritten with a = -log(phi) as
    N = phi [2L (sinh a - a) + f(La)], the denominator as 8 phi^2 sinh^2(a/2) sinh(a), every part free of
    cancellation; the AR1 then tends smoothly to the random walk's WV as phi -> 1. Both branches are fed
    safe inputs (the unused one a dummy) so gradients stay finite.
    """
    lo = phi <= 0.5
    pd = torch.where(lo, phi, torch.full_like(phi, 0.25))
    num = L * (1.0 - pd**2) - 3.0 * pd + 4.0 * pd ** (L + 1.0) - pd ** (2.0 * L + 1.0)
    direct = num / (2.0 * L**2 * (1.0 - pd) ** 2 * (1.0 - pd**2))
    ph = torch.where(lo, torch.full_like(phi, 0.75), phi)
    a = -torch.log(ph)
    sinh_minus_a = a**3 * _horner(_SINH_SERIES, a * a)  # a <= log 2 here
    stable = (2.0 * L * sinh_minus_a + _f_cubic(L * a)) / (16.0 * L**2 * torch.sinh(a / 2.0) ** 2 * torch.sinh(a) * ph)
    return sigma2 * torch.where(lo, direct, stable)



ar1_haar_wv = _ar1_haar_wv  # public name, for processes built on the AR1 form (docs/extending.md)


class AR1(Process):
    """First-order autoregression (discrete Gauss-Markov): phi in [0, 1), innovation variance sigma2 (unit^2).

    Continuous form (paper eq. 11) at rate f: phi = exp(-1/(tau_c f)), sigma2 = q tau_c / 2 (1 - exp(-2/(tau_c f)))
    with correlation time tau_c (s) and driving white-noise PSD q (unit^2/s); stationary variance q tau_c / 2.
    """

    name, param_names, n_states = "AR1", ("phi", "sigma2"), 1
    bounds, transforms = {"phi": (0.0, 1.0, False, True), "sigma2": _POS}, {"phi": "logit", "sigma2": "log"}
    wv_amplitude, wv_shape = "sigma2", ("phi",)

    def state_block(self, p):
        phi, s2 = p("phi"), p("sigma2")
        return StateBlock(rows=(StateRow(phi=phi, q=s2, c=p.one, p0=s2 / (1 - phi * phi)),))

    def sampler_term(self):
        phi = self._float("phi", "sampling")
        return Recursion(phi, math.sqrt(self._float("sigma2", "sampling")), init_div=math.sqrt(1.0 - phi**2))

    def resampled(self, r):
        phi = self.phi ** (1.0 / r)  # correlation time kept
        # low-frequency PSD kept: sigma2 / (1 - phi)^2 per sample is the long-run variance rate
        sigma2 = self.sigma2 * ((1.0 - phi) / (1.0 - self.phi)) ** 2 * r
        return AR1(phi=phi, sigma2=sigma2)

    @classmethod
    def unit_wv(cls, shape, tau):
        return _ar1_haar_wv(shape[0], torch.ones((), dtype=tau.dtype), tau / 2.0)

    @classmethod
    def random_shapes(cls, gen, size, max_scale):
        # correlation times log-uniform from 0.25 sample to 4x the largest scale, phi increasing
        lo, hi = math.log(0.25), math.log(4.0 * max_scale)
        log_tc = lo + (hi - lo) * torch.rand(size, generator=gen, dtype=torch.float64)
        return (torch.exp(-torch.exp(-log_tc)).sort(-1).values.clamp(1e-9, 1 - 1e-12),)

    @classmethod
    def shape_coordinate(cls, u):
        return torch.log(-1.0 / torch.log(torch.sigmoid(u)))  # log correlation time

    @classmethod
    def from_fit(cls, amplitude, shape, sign):
        return cls(phi=min(shape[0], math.nextafter(1.0, 0.0)), sigma2=amplitude)

    def _haar_wv(self, tau):
        what = "computing its wavelet variance"
        return _ar1_haar_wv(self._p("phi", what), self._p("sigma2", what), tau / 2.0)

    @property
    def variance(self):
        """Stationary variance sigma2 / (1 - phi^2) (unit^2)."""
        phi, s2 = self._p("phi", "computing its variance"), self._p("sigma2", "computing its variance")
        return _like_inputs(s2 / (1.0 - phi**2), self.phi, self.sigma2)

    def tau_c(self, freq):
        """Correlation time -1 / (f log phi) (s) at rate `freq` (Hz); 0 for phi = 0."""
        _positive("AR1.tau_c", "freq", freq)
        return _like_inputs(-1.0 / (_t(freq) * torch.log(self._p("phi", "converting it"))), self.phi, freq)

    def psd(self, freq):
        """PSD q = 2 variance / tau_c (unit^2/s) of the continuous driving noise (inf for phi = 0)."""
        _positive("AR1.psd", "freq", freq)
        phi, s2 = self._p("phi", "converting it"), self._p("sigma2", "converting it")
        tau = -1.0 / (_t(freq) * torch.log(phi))
        return _like_inputs(2.0 * s2 / ((1.0 - phi**2) * tau), self.phi, self.sigma2, freq)

    @classmethod
    def _phi_from_tau(cls, where: str, tau_c, freq) -> tuple[torch.Tensor, torch.Tensor]:
        _positive(where, "tau_c", tau_c)
        _positive(where, "freq", freq)
        x = 1.0 / (_t(tau_c) * _t(freq))
        return torch.exp(-x), -torch.expm1(-2.0 * x)  # phi, 1 - phi^2

    @classmethod
    def from_tau_variance(cls, tau_c, variance, freq) -> "AR1":
        """AR1 with correlation time `tau_c` (s) and stationary variance `variance` (unit^2) at `freq` (Hz)."""
        _positive("AR1.from_tau_variance", "variance", variance, allow_zero=True)
        phi, one_m = cls._phi_from_tau("AR1.from_tau_variance", tau_c, freq)
        return cls(_like_inputs(phi, tau_c, freq), _like_inputs(_t(variance) * one_m, tau_c, variance, freq))

    @classmethod
    def from_tau_psd(cls, tau_c, q, freq) -> "AR1":
        """AR1 from correlation time `tau_c` (s) and driving PSD `q` (unit^2/s) at `freq` (Hz), paper eq. (11)."""
        _positive("AR1.from_tau_psd", "q", q, allow_zero=True)
        phi, one_m = cls._phi_from_tau("AR1.from_tau_psd", tau_c, freq)
        sigma2 = _t(q) * _t(tau_c) / 2.0 * one_m
        return cls(_like_inputs(phi, tau_c, freq), _like_inputs(sigma2, tau_c, q, freq))


