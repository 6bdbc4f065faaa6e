"""Learnable filter sensor models (experimental): bounded parameterisation of an `ImuModel`.

Every parameter of the filter's sensor model is held as an unconstrained real `u`, by its process's
``transforms`` (`torchins.processes.Process`); for the built-ins:

    variance-like amplitudes (WN sigma2, AR1 variance or sigma2, RW gamma2, QN q2, RC sigma2):  value = exp(u)
    AR1 phi in (0, 1):                                                                          value = sigmoid(u)
    DR omega (signed, per sample):                                                              value = u

so any step of an optimiser gives a valid model. An AR1 is learned, by default (``ar1="variance"``), as phi
and its stationary variance sigma2 / (1 - phi^2) (unit^2): the level of the flat region of its wavelet
variance and its correlation time then move independently, whereas with (phi, sigma2) (``ar1="sigma2"``) a
change of phi alone also rescales the variance by orders of magnitude near phi = 1, a badly conditioned search.
Parameters are named after the filter's state labels,
``"<sensor>.<axis>.<TYPE>[<k>].<param>"``, e.g. ``"gyro.x.AR1[1].phi"`` (the second AR1 of the gyro x axis,
``"gyro.x.AR1[1].variance"`` its stationary variance);
with ``tie_axes=True`` the three axes of a sensor share one value, named with axis ``xyz``
(``"gyro.xyz.AR1[1].phi"``). `learn` / `freeze` select parameters by shell-style patterns (``*`` and ``?``;
brackets match literally), e.g. ``freeze=["accel.*", "*.WN[0].sigma2"]``.
"""
from __future__ import annotations

__all__ = ["AMPLITUDE_FLOOR", "LearnableModel", "matches", "model_yaml", "project", "to_natural", "to_unconstrained"]

import fnmatch
import math
from typing import Iterable, Sequence

import numpy as np
import torch

from ..errors import TorchinsError, bad_input
from ..processes import AR1, SensorModel, Sum
from ..statespace import AXES, SENSORS, ImuModel, as_imu_model

# logit range: phi in [sigmoid(-40), sigmoid(30)] = [4e-18, 1 - 9e-14]; beyond 30 sigmoid rounds to 1 in float64
_U_MIN, _U_MAX = -40.0, 30.0
AMPLITUDE_FLOOR = 1e-12
"""Amplitudes below this fraction of the channel's largest amplitude start there (a log at -inf never moves)."""


def _escape(pattern: str) -> str:
    """Shell pattern with literal brackets, so that ``"gyro.x.AR1[0].phi"`` matches itself."""
    return pattern.replace("[", "\0").replace("]", "[]]").replace("\0", "[[]")


def matches(name: str, patterns: Iterable[str]) -> bool:
    """True when `name` matches one of the shell-style `patterns` (``*``, ``?``; brackets literal)."""
    return any(fnmatch.fnmatchcase(name, _escape(p)) for p in patterns)


def to_unconstrained(kind: str, value: float) -> float:
    """u of a natural parameter value for transform `kind` ("log", "logit", "identity")."""
    if kind == "log":
        return math.log(value)
    if kind == "logit":
        p = min(max(value, 1e-12), 1.0 - 1e-12)
        return min(max(math.log(p / (1.0 - p)), _U_MIN), _U_MAX)
    return float(value)


def to_natural(kind: str, u: torch.Tensor) -> torch.Tensor:
    """Natural value (0-dim tensor, differentiable) of the unconstrained `u` for transform `kind`."""
    if kind == "log":
        return torch.exp(u)
    if kind == "logit":
        return torch.sigmoid(u.clamp(_U_MIN, _U_MAX))
    return u


def _channels(model: ImuModel) -> list[Sum]:
    return model.channels()


def _signature(s: Sum) -> tuple:
    return tuple(t.name for t in s)


class LearnableModel(torch.nn.Module):
    """An `ImuModel` whose parameters are learnable (experimental; see the module docstring).

    model: a fully set `ImuModel` (or (gyro, accel) pair): the structure and the starting values.
    learn: patterns of the parameters to learn (default all); freeze: patterns removed from them.
    tie_axes: the three axes of each sensor share their parameters (they must have the same structure);
        tied parameters start at the mean of the axes' unconstrained values (geometric mean of amplitudes).
    ar1: "variance" (learn phi and the stationary variance) or "sigma2" (phi and the innovation variance).

    Attributes: `theta` (P,) the learnable unconstrained values (a `torch.nn.Parameter`, float64);
    `names` (P,) their names; `fixed` the frozen unconstrained values (a buffer), `fixed_names`.
    `imu_model()` builds the differentiable `ImuModel` (0-dim tensor parameters) for the filter;
    `export()` the same model with float parameters (ordinary `torchins.processes` objects).
    """

    def __init__(self, model, learn: Sequence[str] = ("*",), freeze: Sequence[str] = (), tie_axes: bool = False,
                 ar1: str = "variance"):
        super().__init__()
        if ar1 not in ("variance", "sigma2"):
            raise bad_input("LearnableModel", "ar1", ar1, "'variance' (phi, stationary variance) or 'sigma2'")
        model = as_imu_model(model, "LearnableModel", "model")
        for pats, field in ((learn, "learn"), (freeze, "freeze")):
            if isinstance(pats, str) or not all(isinstance(p, str) for p in pats):
                raise bad_input("LearnableModel", field, pats, "a list of name patterns, e.g. ['gyro.*']")
        chans = _channels(model)
        for c, s in enumerate(chans):
            if not s.is_set:
                raise bad_input("LearnableModel", f"model {SENSORS[c // 3]}.{AXES[c % 3]}", repr(s),
                                "every parameter set (fit or give starting values first)")
        if tie_axes:
            for k, sensor in enumerate(SENSORS):
                sigs = {_signature(chans[3 * k + a]) for a in range(3)}
                if len(sigs) != 1:
                    raise bad_input("LearnableModel", f"model.{sensor}", repr(getattr(model, sensor)),
                                    "the same processes on the three axes when tie_axes=True")
        self.tie_axes = bool(tie_axes)
        self._layout = []  # per channel, per term: (process type, [(param, transform, slot name)])
        start: dict[str, list[float]] = {}
        kinds: dict[str, str] = {}
        for c, s in enumerate(chans):
            sensor, axis = SENSORS[c // 3], AXES[c % 3]
            floor = AMPLITUDE_FLOOR * max([float(getattr(t, p)) for t in s for p in t.param_names
                                           if t.transforms[p] == "log"] + [0.0])
            count: dict[str, int] = {}
            terms = []
            for t in s:
                i = count.get(t.name, 0)
                count[t.name] = i + 1
                slots = []
                for p in t.param_names:
                    kind = t.transforms[p]
                    v = float(getattr(t, p))
                    if kind == "log":
                        v = max(v, floor)
                    if isinstance(t, AR1) and p == "sigma2" and ar1 == "variance":  # the `ar1` option
                        u = to_unconstrained("logit", float(t.phi))  # phi as the model will hold it
                        one_minus = 1.0 / (1.0 + math.exp(u))
                        p, v = "variance", v / (one_minus * (2.0 - one_minus))
                        if v <= 0:
                            raise bad_input("LearnableModel", f"{sensor}.{axis}.{t.name}[{i}].{p}", v,
                                            "a positive value (a channel whose amplitudes are all 0 cannot be "
                                            "tuned on a log scale; freeze it or give a start)")
                    name = f"{sensor}.{'xyz' if tie_axes else axis}.{t.name}[{i}].{p}"
                    start.setdefault(name, []).append(to_unconstrained(kind, v))
                    slots.append((p, kind, name))
                    kinds[name] = kind
                terms.append((type(t), slots))
            self._layout.append(terms)
        all_names = list(start)
        learned = [n for n in all_names if matches(n, learn) and not matches(n, freeze)]
        fixed = [n for n in all_names if n not in learned]
        u0 = {n: float(np.mean(v)) for n, v in start.items()}
        self.names = tuple(learned)
        self.fixed_names = tuple(fixed)
        self.theta = torch.nn.Parameter(torch.tensor([u0[n] for n in learned], dtype=torch.float64))
        self.register_buffer("fixed", torch.tensor([u0[n] for n in fixed], dtype=torch.float64))
        self._kinds = kinds
        self._where = {n: ("theta", i) for i, n in enumerate(learned)}
        self._where.update({n: ("fixed", i) for i, n in enumerate(fixed)})

    # ------------------------------------------------------------------------------------------ values
    def _u(self, name: str) -> torch.Tensor:
        src, i = self._where[name]
        return (self.theta if src == "theta" else self.fixed)[i]

    def _build(self, as_float: bool) -> ImuModel:
        sums = []
        for terms in self._layout:
            procs = []
            for cls, slots in terms:
                vals = {p: to_natural(kind, self._u(name)) for p, kind, name in slots}
                if "variance" in vals:  # AR1 by (phi, stationary variance): sigma2 = variance (1 - phi) (1 + phi)
                    u_phi = self._u(slots[0][2]).clamp(_U_MIN, _U_MAX)
                    vals["sigma2"] = vals.pop("variance") * torch.sigmoid(-u_phi) * (1.0 + vals["phi"])
                procs.append(cls(**({k: float(v) for k, v in vals.items()} if as_float else vals)))
            sums.append(Sum(procs))
        return ImuModel(gyro=SensorModel(sums[:3]), accel=SensorModel(sums[3:]))

    def imu_model(self) -> ImuModel:
        """The model with 0-dim tensor parameters that carry the autograd graph back to `theta`."""
        return self._build(as_float=False)

    def export(self) -> ImuModel:
        """The current model with plain float parameters (no graph)."""
        with torch.no_grad():
            return self._build(as_float=True)

    def values(self) -> dict:
        """{name: natural value (float)} of every parameter, learned ones first."""
        with torch.no_grad():
            return {n: float(to_natural(self._kinds[n], self._u(n))) for n in self.names + self.fixed_names}

    def set_theta(self, theta) -> None:
        """Overwrite the learnable unconstrained values (P,) in place."""
        t = torch.as_tensor(theta, dtype=torch.float64)
        if t.shape != self.theta.shape:
            raise bad_input("LearnableModel.set_theta", "theta.shape", tuple(t.shape), f"{tuple(self.theta.shape)}")
        with torch.no_grad():
            self.theta.copy_(t)

    def __repr__(self):
        return f"LearnableModel({len(self.names)} learned, {len(self.fixed_names)} frozen: {self.export()!r})"

    # ------------------------------------------------------------------------------------- construction
    @classmethod
    def from_model(cls, model, structure=None, learn: Sequence[str] = ("*",), freeze: Sequence[str] = (),
                   tie_axes: bool = False, ar1: str = "variance", max_scale: int = 2**16) -> "LearnableModel":
        """Start from any fitted model (AVLR, GMWM, ...), optionally in another `structure`.

        structure: an `ImuModel` or (gyro, accel) pair of model strings, e.g. ``("WN + 2*AR1", "WN")``; channels
        whose structure differs from `model`'s get the values that best match `model`'s theoretical Haar WV
        at scales 2..max_scale samples (`project`); None keeps `model`'s own structure.
        """
        start = as_imu_model(model, "LearnableModel.from_model", "model")
        if structure is not None:
            start = project(start, structure, max_scale=max_scale)
        return cls(start, learn=learn, freeze=freeze, tie_axes=tie_axes, ar1=ar1)


def project(model, structure, max_scale: int = 2**16, n_starts: int = 100, seed: int = 0,
            min_share: float = 0.01) -> ImuModel:
    """`structure` with values taken from `model` (experimental).

    Per channel: the same term types in the same order copy `model`'s values; otherwise the structure's terms
    are fitted by GMWM to `model`'s theoretical Haar WV at scales tau = 2, 4, ..., max_scale samples with
    relative weights 1 / nu^2 (a moment-matching projection), then two rules make every term a useful start:

    - correlation times are capped at max_scale / 4 samples (innovation variance kept), so that each AR1's WV
      peak lies within the fitted scales (a random walk is otherwise matched exactly by an AR1 with phi = 1);
    - an AR1 left unused by the fit (below `min_share` of the WV at every scale) is revived by splitting the
      channel's strongest AR1 into two of half its innovation variance, the revived one a decade faster.

    E.g. WN + RW from AVLR becomes WN + AR1(tau) + AR1(tau / 10) with tau = max_scale / 4 samples. Random
    constants (RC) are invisible to the WV: set them in `structure`, or they are taken in order from `model`.
    """
    from ..calibration import gmwm
    from ..calibration.variance import WaveletVariance
    from ..processes import AR1

    model = as_imu_model(model, "project", "model")
    target = as_imu_model(structure, "project", "structure")
    if isinstance(max_scale, bool) or not isinstance(max_scale, int) or max_scale < 8:
        raise bad_input("project", "max_scale", max_scale, "an integer >= 8 (samples)")
    J = int(math.floor(math.log2(max_scale)))
    tau = torch.tensor([2**j for j in range(1, J + 1)], dtype=torch.int64)
    tau_f = tau.to(torch.float64)
    phi_cap = math.exp(-4.0 / 2**J)
    out = []
    for c, (src, dst) in enumerate(zip(model.channels(), target.channels())):
        where = f"project: {SENSORS[c // 3]}.{AXES[c % 3]}"
        if _signature(src) == _signature(dst):
            out.append(src)
            continue
        # terms the WV does not see (random constants) are taken over, not fitted
        rcs = [t for t in src if t.wv_amplitude is None]
        visible = Sum([t for t in dst if t.wv_amplitude is not None])
        fitted = []
        if len(visible):
            nu = src.haar_wv(tau_f)
            if not bool((nu > 0).all()):
                raise TorchinsError(f"{where}: the model {src!r} has a zero wavelet variance: expected a model "
                                    f"with noise to project onto {visible!r}")
            wv = WaveletVariance(tau=tau, scales=tau_f, variance=nu, ci_low=0.5 * nu, ci_high=2.0 * nu,
                                 n_coef=tau, dof=torch.ones(J, dtype=torch.float64), freq=1.0, n=2 * max_scale)
            fitted = list(gmwm(wv, visible, weights=(1.0 / nu**2).numpy(), n_starts=n_starts, seed=seed,
                               start=visible if visible.is_set else None).models[0])
            fitted = [AR1(phi=min(float(t.phi), phi_cap), sigma2=t.sigma2) if isinstance(t, AR1) else t
                      for t in fitted]
            fitted = _revive(fitted, nu, tau_f, min_share)
        terms = []
        for t in dst:
            if t.wv_amplitude is None:
                k = next((i for i, r in enumerate(rcs) if r.name == t.name), None)
                if t.is_set:
                    terms.append(t)
                elif k is not None:
                    terms.append(rcs.pop(k))
                else:
                    raise TorchinsError(f"{where}: {t.name} in the structure has no value and {src!r} has no "
                                        f"{t.name} to take it from: expected {t.name}(...) with values in the "
                                        "structure")
            else:
                k = next(i for i, f in enumerate(fitted) if f.name == t.name)
                terms.append(fitted.pop(k))
        out.append(Sum(terms))
    return ImuModel(gyro=SensorModel(out[:3]), accel=SensorModel(out[3:]))


def _revive(terms: list, nu: torch.Tensor, tau: torch.Tensor, min_share: float) -> list:
    """Split the strongest AR1 to replace AR1s contributing less than min_share of nu at every scale."""
    from ..processes import AR1

    def share(t):
        return float((t.haar_wv(tau) / nu).max())

    terms = list(terms)
    while True:
        ars = [i for i, t in enumerate(terms) if isinstance(t, AR1)]
        dead = [i for i in ars if share(terms[i]) < min_share]
        live = [i for i in ars if i not in dead]
        if not dead or not live:
            slots = iter(sorted((terms[i] for i in ars), key=lambda t: float(t.phi)))
            return [next(slots) if isinstance(t, AR1) else t for t in terms]  # AR1s in increasing phi
        s = max(live, key=lambda i: share(terms[i]))
        strong = terms[s]
        tau_c = -1.0 / math.log(float(strong.phi)) if float(strong.phi) > 0 else 0.0
        half = float(strong.sigma2) / 2.0
        terms[s] = AR1(phi=strong.phi, sigma2=half)
        terms[dead[0]] = AR1(phi=math.exp(-10.0 / tau_c) if tau_c > 0 else 0.0, sigma2=half)
def model_yaml(model: ImuModel) -> dict:
    """{"gyro": model string, "accel": model string}: the form of a scenario file's filter entry."""
    model = as_imu_model(model, "model_yaml", "model")
    return {"gyro": model.gyro.to_string(), "accel": model.accel.to_string()}
