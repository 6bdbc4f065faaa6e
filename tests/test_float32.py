"""float32 filter on a long flight: the covariance stays symmetric positive definite, and the estimates stay
within a small fraction of the filter's own uncertainty of the float64 ones."""
import torch

from torchins.aiding import GNSS
from torchins.generators import fixed_wing_survey
from torchins.montecarlo import monte_carlo
from torchins.options import RunOptions
from torchins.processes import AR1, WN
from torchins.statespace import ImuModel

F = 10.0  # a 600 s flight at 10 Hz: 6000 steps keep the test short; rounding accumulates per step all the same
MODEL = ImuModel(gyro=WN(1e-6) + AR1(0.99, 1e-9) + AR1(0.99995, 1e-12),
                 accel=WN(1e-4) + AR1(0.999, 1e-8) + AR1(0.99998, 1e-10) + AR1(0.9, 1e-7))


def test_float32_covariance_stays_positive_definite_over_600_s():
    traj = fixed_wing_survey(duration=600.0, freq=F)
    gnss = GNSS(rate=1.0, outages=[(300.0, 360.0)])
    kw = dict(truth=MODEL, filter_model=MODEL, aiding=gnss, n_runs=4, seed=2)
    r32 = monte_carlo(traj, options=RunOptions(dtype=torch.float32, backend="torch"), **kw)
    r64 = monte_carlo(traj, options=RunOptions(backend="torch"), **kw)
    P = r32.covariance.double()
    assert bool(torch.isfinite(P).all()) and torch.equal(P, P.mT)
    ev = torch.linalg.eigvalsh(P)
    assert bool((ev[..., 0] > 0).all())
    assert bool((r32.sensor_variances > 0).all())
    # position and attitude estimates: float32 rounding stays far inside the filter's 1-sigma
    sd = torch.diagonal(r64.covariance, dim1=-2, dim2=-1).sqrt()
    dp = (r32.position_error.double() - r64.position_error).abs()
    dq = (r32.orientation_error.double() - r64.orientation_error).abs()
    assert float((dp / sd[..., :3]).max()) < 0.1 and float((dq / sd[..., 3:]).max()) < 0.1
