"""A measurement defined outside torchins for the tests: velocity in the body frame, h = R^T v (m/s), on a
fixed-rate grid. Its Jacobian depends on the attitude and comes from the protocol's autodiff default."""
import numpy as np
import torch

from torchins.aiding import Measurement, MeasurementPlan


class BodyVelocity(Measurement):
    """R^T v (m/s) at `rate` Hz with white noise of standard deviation `sigma` (m/s) per axis."""

    name = "body-velocity"

    def __init__(self, rate: float = 5.0, sigma: float = 0.05):
        self.rate, self.sigma = rate, sigma

    def rows(self):
        return ("vx", "vy", "vz")

    def sigmas(self):
        return (self.sigma,) * 3

    def plan(self, reference):
        m = int(round(reference.freq / self.rate))
        epochs = np.arange(0, len(reference.t), m)
        return MeasurementPlan(epochs=epochs, index=epochs // m, rows=self.rows())

    def truth(self, reference, epochs):
        ep = torch.as_tensor(epochs)
        return self.h(reference.p[ep], reference.v[ep], reference.R[ep])

    def h(self, p, v, R):
        return (R.mT @ v[..., None])[..., 0]
