"""Stochastic processes for inertial sensor errors, in the discrete per-sample parameterisation.

Each process is defined at the sensor rate (sample index t = 0, 1, ...), as in simts:

    WN(sigma2)       x_t = e_t,                       e_t ~ N(0, sigma2)
    QN(q2)           x_t = sqrt(q2) (u_t - u_{t-1}),  u_t ~ N(0, 1)   (second-order model of quantisation)
    RW(gamma2)       x_t = x_{t-1} + e_t,  x_{-1} = 0, e_t ~ N(0, gamma2)
    DR(omega)        x_t = x_{t-1} + omega, x_{-1} = 0  (deterministic drift, omega per sample)
    AR1(phi, sigma2) x_t = phi x_{t-1} + e_t,         e_t ~ N(0, sigma2), x_{-1} from the stationary law
    RC(sigma2)       x_t = x_{-1} ~ N(0, sigma2)      (random constant, turn-on bias)

Parameters are Python floats, 0-dim tensors (possibly requiring grad: every formula is written in torch so a
loss differentiates through it) or None (unset, to be fitted). A `Sum` of processes is a sensor error model for
one channel; a `SensorModel` holds one `Sum` per axis.

Theoretical wavelet and Allan variances. `haar_wv(tau)` is the Haar MODWT wavelet variance at scales `tau`
(samples, even, usually 2^j): the variance of W = (sum of the latest tau/2 samples - sum of the previous tau/2)
/ tau. `allan_variance(m)` is the Allan variance at cluster size m samples, AV(m) = 2 WV(2m). Both are in the
process unit squared and differentiate with respect to tensor parameters.

Sampling. `SensorModel.sampler(ids, seed, tag)` (and `Sum.sampler`) stream realisations in time chunks;
replicate i is a function of (seed, tag, i) only (`torchins.processes.sampling`).

Modules: `base` (the `Process` protocol every process implements: state-space block, sampler primitive, closed
forms, parameter transforms; validation), `white` (WN, QN), `walks` (RW, DR, RC), `gauss_markov` (AR1), `sum`
(`Sum`, `SensorModel`), `parse` (model strings), `sampling` (the sampling engine). A new process is one
subclass of `Process` (docs/extending.md).
"""
from .base import (
                   PROCESS_TYPES,
                   Constant,
                   Difference,
                   Process,
                   Ramp,
                   Recursion,
                   StateBlock,
                   StateRow,
                   TensorParams,
                   White,
)
from .gauss_markov import AR1, ar1_haar_wv
from .parse import parse_model
from .sampling import BLOCK, ProcessStream, check_ids
from .sum import SensorModel, Sum, as_sum
from .walks import DR, RC, RW
from .white import QN, WN

# the built-ins in their usual order, as messages list them
for _c in (WN, QN, RW, DR, AR1, RC):
    PROCESS_TYPES[_c.name] = PROCESS_TYPES.pop(_c.name)
del _c

__all__ = ["PROCESS_TYPES", "Process", "WN", "QN", "RW", "DR", "AR1", "RC", "Sum", "SensorModel", "as_sum",
           "parse_model", "ProcessStream", "BLOCK", "check_ids", "StateBlock", "StateRow", "TensorParams",
           "Recursion", "White", "Difference", "Ramp", "Constant", "ar1_haar_wv"]
