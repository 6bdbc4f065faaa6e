"""Augmented sensor-error state of an IMU model, with exact discrete transitions at the IMU rate.

Timing. IMU sample k (k = 0, 1, ...) propagates navigation epoch k to epoch k + 1 and is corrupted by the error
e_k of each of its six channels (gyro x, y, z, accel x, y, z). The filter state at epoch k holds the
sensor-error states x_k *that corrupt sample k*, so for every channel c

    e_{c,k}   = sum_{j in c} c_j x_{j,k} + w_{c,k}           w_{c,k} white, variance `white[c]`
    x_{j,k+1} = phi_j x_{j,k} + drift_j + eta_{j,k}           eta_{j,k} white, variance `q[j]`,
                                                              Cov(eta_{j,k}, w_{c,k}) = `cross[j]`

with eta and w independent of everything at epoch k. Each process of `torchins.processes` maps onto this form
exactly through its `state_block` (the truth generators use the same per-sample recursions); the built-ins:

    WN(sigma2)        no state; sigma2 is added to white[c]
    AR1(phi, sigma2)  x_k = AR1 value at sample k:        phi, q = sigma2, x_0 ~ N(0, sigma2 / (1 - phi^2))
    RW(gamma2)        x_k = RW value at sample k:         phi = 1, q = gamma2, x_0 = e_0 ~ N(0, gamma2)
    RC(sigma2)        x_k = the constant:                 phi = 1, q = 0, x_0 ~ N(0, sigma2)
    DR(omega)         x_k = (k + 1) omega, deterministic: phi = 1, drift = omega, x_0 = omega with variance 0
                      (the filter compensates the known drift exactly; its state never gets a gain)
    QN(q2)            e_k = sqrt(q2) (u_k - u_{k-1}) is MA(1): the state holds z_k = sqrt(q2) u_{k-1}
                      (c_j = -1, phi = 0, x_0 ~ N(0, q2)); sqrt(q2) u_k is both white noise of sample k
                      (q2 added to white[c]) and the next state, hence q = cross = q2

Everything is built with torch operations from the process parameters, so quantities derived from a
`StateSpace` differentiate with respect to parameters given as tensors requiring grad.
"""
from __future__ import annotations

__all__ = ["AXES", "CHANNELS", "ImuModel", "SENSORS", "StateSpace", "as_imu_model", "as_sensor_model",
           "build_state_space", "error_autocovariance"]

from dataclasses import dataclass, fields, replace

import torch

from .errors import TorchinsError, bad_input
from .processes import SensorModel, Sum, TensorParams

SENSORS = ("gyro", "accel")
AXES = ("x", "y", "z")
CHANNELS = tuple(f"{s}.{a}" for s in SENSORS for a in AXES)  # channel c = 3 * sensor + axis


def as_sensor_model(model, where: str, field: str) -> SensorModel:
    """Accept a `SensorModel`, a `Sum`, a process, a model string or 3 of them (one per axis)."""
    if isinstance(model, SensorModel):
        return model
    try:
        return SensorModel(model)
    except TorchinsError as e:
        raise TorchinsError(f"{where}: {field}: {e}") from None


@dataclass(frozen=True)
class ImuModel:
    """Error models of a 6-channel IMU: `gyro` (rad/s per sample) and `accel` (m/s^2 per sample)."""

    gyro: SensorModel
    accel: SensorModel

    def __init__(self, gyro, accel):
        object.__setattr__(self, "gyro", as_sensor_model(gyro, "ImuModel", "gyro"))
        object.__setattr__(self, "accel", as_sensor_model(accel, "ImuModel", "accel"))

    def channels(self) -> list[Sum]:
        """The six channel models in channel order (gyro x, y, z, accel x, y, z)."""
        return list(self.gyro.axes) + list(self.accel.axes)

    def __repr__(self):
        return f"ImuModel(gyro={self.gyro!r}, accel={self.accel!r})"


def as_imu_model(model, where: str, field: str) -> ImuModel:
    """An `ImuModel`, or a `(gyro, accel)` pair of anything `SensorModel` accepts."""
    if isinstance(model, ImuModel):
        return model
    if isinstance(model, (tuple, list)) and len(model) == 2:
        return ImuModel(*model)
    raise bad_input(where, field, model, "an ImuModel or a (gyro, accel) pair of sensor models")


@dataclass(frozen=True)
class StateSpace:
    """Sensor-error states of an `ImuModel` in the form of the module docstring.

    S = number of states. Tensors (dtype and device of construction):
    phi, q, cross, c, drift, x0, p0: (S,); white: (6,) per channel; channel: (S,) long, channel of each state;
    `labels[j]` names state j, e.g. "gyro.x.AR1[1]" (second AR1 of the gyro x axis); `processes[j]` is the
    process that owns it (a state of a process with several is labelled "gyro.x.NAME[i].r").
    Units are those of the channel: rad/s (gyro) and m/s^2 (accel); variances in their squares. x0, p0: mean
    and variance of each sensor-error state at the start (the `sensor_p0` of `torchins.monte_carlo`; its `p0`
    is the navigation states' initial uncertainty).
    """

    phi: torch.Tensor
    q: torch.Tensor
    cross: torch.Tensor
    c: torch.Tensor
    drift: torch.Tensor
    x0: torch.Tensor
    p0: torch.Tensor
    white: torch.Tensor
    channel: torch.Tensor
    labels: tuple
    has_cross: bool
    has_drift: bool
    processes: tuple = ()

    @property
    def n(self) -> int:
        return len(self.labels)

    def to(self, device) -> "StateSpace":
        """The same state space with its tensors on `device`."""
        return replace(self, **{f.name: getattr(self, f.name).to(device) for f in fields(self)
                                if isinstance(getattr(self, f.name), torch.Tensor)})

    def selection(self) -> torch.Tensor:
        """C (6, S): row c holds c_j for the states of channel c, so that e_k = C x_k + w_k."""
        C = torch.zeros(6, self.n, dtype=self.c.dtype, device=self.c.device)
        if self.n:
            C = C.index_put((self.channel, torch.arange(self.n, device=self.c.device)), self.c)
        return C


def build_state_space(model, dtype=torch.float64, device="cpu") -> StateSpace:
    """`StateSpace` of an `ImuModel` (or `(gyro, accel)` pair); see the module docstring for the mapping."""
    model = as_imu_model(model, "build_state_space", "model")
    zero = torch.zeros((), dtype=dtype, device=device)
    cols = {k: [] for k in ("phi", "q", "cross", "c", "drift", "x0", "p0")}
    white, channel, labels, kinds = [], [], [], []
    has_cross = has_drift = False
    for ch, name in enumerate(CHANNELS):
        w = zero
        count: dict[str, int] = {}
        for term in model.channels()[ch]:
            block = term.state_block(TensorParams(term, f"filter model {name} {term.name}", dtype, device))
            if block.white is not None:
                w = w + block.white
            if len(block.rows) != term.n_states:
                raise bad_input(f"{term.name}.state_block", "rows", len(block.rows), f"n_states = {term.n_states}")
            i = count.get(term.name, 0)
            count[term.name] = i + 1
            for r, row in enumerate(block.rows):
                has_cross |= row.cross is not None
                has_drift |= row.drift is not None
                for k in cols:
                    v = getattr(row, k)
                    cols[k].append(zero if v is None else v)
                # one label per state; a process with several states numbers them after its index
                labels.append(f"{name}.{term.name}[{i}]" + (f".{r}" if term.n_states > 1 else ""))
                channel.append(ch)
                kinds.append(term)
        white.append(w)

    def stack(vs):
        return torch.stack(vs) if vs else torch.zeros(0, dtype=dtype, device=device)

    return StateSpace(
        **{k: stack(v) for k, v in cols.items()},
        white=torch.stack(white),
        channel=torch.tensor(channel, dtype=torch.long, device=device),
        labels=tuple(labels),
        has_cross=has_cross,
        has_drift=has_drift,
        processes=tuple(kinds),
    )


def error_autocovariance(ss: StateSpace, channel: int, n_samples: int) -> torch.Tensor:
    """Exact covariance `(n_samples, n_samples)` of one channel's error e_0..e_{n-1} implied by the state space.

    Propagates the joint law of (x_k, e_k) forward; used to check that the state space reproduces each
    process's own autocovariance (and its timing) exactly.
    """
    idx = (ss.channel == channel).nonzero().flatten()
    phi, q, cr, c = ss.phi[idx], ss.q[idx], ss.cross[idx], ss.c[idx]
    w = ss.white[channel]
    m = len(idx)
    n = n_samples
    # Stack y = (e_0..e_{n-1}, x_n); propagate Cov(e_0..e_{k-1}, x_k) and Cov(x_k) recursively.
    Px = torch.diag(ss.p0[idx])  # Cov(x_k)
    Cex = torch.zeros(0, m, dtype=phi.dtype, device=phi.device)  # Cov(e_i, x_k) for i < k
    Cee = torch.zeros(0, 0, dtype=phi.dtype, device=phi.device)
    for _ in range(n):
        # e_k = c.x_k + w_k ; x_{k+1} = phi x_k + eta_k with Cov(eta, w) = cross
        ce_prev = Cex @ c  # Cov(e_i, e_k), i < k
        ve = c @ Px @ c + w
        cex_k = c @ Px * phi + cr  # Cov(e_k, x_{k+1})
        Cee = torch.cat((torch.cat((Cee, ce_prev[:, None]), 1), torch.cat((ce_prev, ve[None]))[None]), 0)
        Cex = torch.cat((Cex * phi, cex_k[None]), 0)
        Px = phi[:, None] * Px * phi[None, :] + torch.diag(q)
    return Cee
