"""The structure of a model as GMWM fits it: term kinds, the layout of the unconstrained parameters theta and
the model's WV and its Jacobian in theta, all read from each process's protocol (`torchins.processes.Process`:
``wv_amplitude``, ``wv_shape``, ``transforms``, `unit_wv`, `random_shapes`, `shape_coordinate`, `from_fit`).
"""
from __future__ import annotations

__all__ = ["Structure"]

import math
from dataclasses import dataclass

import torch

from ..errors import bad_input
from ..processes import PROCESS_TYPES, Sum, as_sum

_WHERE = "gmwm"


def _fittable() -> list[str]:
    """Names of the processes the WV identifies (those with a WV amplitude)."""
    return [n for n, c in PROCESS_TYPES.items() if c.wv_amplitude is not None]


def _to_natural(kind: str, u: torch.Tensor) -> torch.Tensor:
    """Natural values of unconstrained `u` by transform `kind` (`Process.transforms`)."""
    return torch.sigmoid(u) if kind == "logit" else torch.exp(u) if kind == "log" else u


def _unconstrained(kind: str, x: torch.Tensor) -> torch.Tensor:
    return torch.logit(x) if kind == "logit" else torch.log(x) if kind == "log" else x


def _unconstrained_float(kind: str, v: float) -> float:
    if kind == "logit":
        p = min(max(v, 1e-12), 1 - 1e-15)
        return math.log(p / (1 - p))
    return math.log(max(v, 1e-300)) if kind == "log" else v


def _d_natural(kind: str, x: torch.Tensor) -> torch.Tensor:
    """d natural / d unconstrained at natural values `x`."""
    return x * (1 - x) if kind == "logit" else x if kind == "log" else torch.ones_like(x)


# --------------------------------------------------------------------------------------------- structure

@dataclass(frozen=True)
class Structure:
    """Term kinds of a model, e.g. ("WN", "AR1", "AR1"); theta = [log amplitudes (K), the unconstrained shape
    parameters of the terms that have some (term order; for AR1 logit phi)]. Each term's WV comes from its
    process's protocol (`Process.unit_wv`, ``wv_amplitude``, ``wv_shape``, ``transforms``)."""

    kinds: tuple

    @classmethod
    def of(cls, model) -> "Structure":
        s = as_sum(model)
        if len(s) == 0:
            raise bad_input(_WHERE, "model", model, "at least one process, e.g. 'WN + AR1'")
        for t in s:
            if t.wv_amplitude is None:
                raise bad_input(_WHERE, "model", t.name, f"processes the WV identifies: {', '.join(_fittable())} "
                                "(a random constant RC leaves no trace in the wavelet variance)")
            if PROCESS_TYPES.get(t.name) is not type(t):
                raise bad_input(_WHERE, "model", t.name, "a registered process (defined without register=False)")
        return cls(tuple(t.name for t in s))

    @property
    def classes(self) -> tuple:
        return tuple(PROCESS_TYPES[k] for k in self.kinds)

    @property
    def ar(self) -> list[int]:
        """Indices of the terms with shape parameters (the AR1 terms among the built-ins)."""
        return [i for i, c in enumerate(self.classes) if c.wv_shape]

    @property
    def columns(self) -> list[tuple[int, str]]:
        """(term index, transform) of each shape column of theta, after the K amplitudes."""
        return [(i, c.transforms[k]) for i, c in enumerate(self.classes) for k in c.wv_shape]

    def _shaped_classes(self) -> list[tuple[type, list[int], list[int]]]:
        """(class, its terms, their shape columns) of each class with shape parameters, in order of appearance."""
        out: dict = {}
        col = 0
        for i, c in enumerate(self.classes):
            if c.wv_shape:
                terms, cols = out.setdefault(c, ([], []))
                terms.append(i)
                cols.extend(range(col, col + len(c.wv_shape)))
                col += len(c.wv_shape)
        return [(c, t, cl) for c, (t, cl) in out.items()]

    @property
    def n_params(self) -> int:
        return len(self.kinds) + len(self.columns)

    def label(self) -> str:
        out, i = [], 0
        while i < len(self.kinds):
            j = i
            while j < len(self.kinds) and self.kinds[j] == self.kinds[i]:
                j += 1
            out.append(self.kinds[i] if j - i == 1 else f"{j - i}*{self.kinds[i]}")
            i = j
        return " + ".join(out)

    def basis(self, shape: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
        """Unit-amplitude WVs `(..., K, J)` of the terms for natural shape values `shape (..., n_shape)` (AR1:
        phi), scales `tau (J,)`."""
        rows, a = [], 0
        for c in self.classes:
            n = len(c.wv_shape)
            if n:
                rows.append(c.unit_wv(tuple(shape[..., a + j:a + j + 1] for j in range(n)), tau))
                a += n
            else:
                rows.append(c.unit_wv((), tau).expand(shape.shape[:-1] + tau.shape))
        return torch.stack(rows, -2)

    def split(self, theta: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """theta `(..., P)` -> amplitudes `(..., K)`, natural shape values `(..., n_shape)`."""
        K = len(self.kinds)
        u, kinds = theta[..., K:], [k for _, k in self.columns]
        if len(set(kinds)) <= 1:
            return torch.exp(theta[..., :K]), _to_natural(kinds[0] if kinds else "logit", u)
        return torch.exp(theta[..., :K]), torch.stack([_to_natural(k, u[..., j]) for j, k in enumerate(kinds)], -1)

    def coordinates(self, u: torch.Tensor) -> torch.Tensor:
        """Coordinates `(..., n_shape)` in which starts with unconstrained shapes `u` are compared."""
        groups = self._shaped_classes()
        if len(groups) == 1:
            return groups[0][0].shape_coordinate(u)
        owner = [self.classes[i] for i, _ in self.columns]
        return torch.stack([owner[j].shape_coordinate(u[..., j]) for j in range(u.shape[-1])], -1)

    def wv(self, theta: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
        amp, phi = self.split(theta)
        return (amp.unsqueeze(-1) * self.basis(phi, tau)).sum(-2)

    def wv_jacobian(self, theta: torch.Tensor, tau: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """nu(theta) `(..., J)` and d nu / d theta `(..., J, P)`.

        d/d log amp is the term's own WV; d WV / d shape comes from one reverse pass over a copy of the shape
        values per scale (each WV value depends on its own term's shape at that scale only, so the gradient of
        the sum is the elementwise derivative).
        """
        amp, shp = self.split(theta)
        term_wv = {}
        with torch.enable_grad():
            pe = shp.detach().unsqueeze(-1).expand(shp.shape + tau.shape).clone().requires_grad_(True)
            total = 0.0
            for c, terms, cols in self._shaped_classes():
                n = len(c.wv_shape)
                if cols == list(range(cols[0], cols[0] + len(cols))) and n == 1:
                    args = (pe[..., cols[0]:cols[-1] + 1, :],)
                else:
                    args = tuple(pe[..., cols[j::n], :] for j in range(n))
                w = c.unit_wv(args, tau)  # (..., terms of c, J)
                total = total + w.sum()
                term_wv.update({i: w[..., r, :] for r, i in enumerate(terms)})
            d = torch.autograd.grad(total, pe)[0] if term_wv else None
        rows = [term_wv[i].detach() if i in term_wv else c.unit_wv((), tau).expand(shp.shape[:-1] + tau.shape)
                for i, c in enumerate(self.classes)]
        comp = amp.unsqueeze(-1) * torch.stack(rows, -2)  # (..., K, J): d nu / d log amp_k
        if d is None:
            return comp.sum(-2), comp.transpose(-1, -2)
        owners, kinds = [i for i, _ in self.columns], [k for _, k in self.columns]
        if len(set(kinds)) == 1:
            dnat = _d_natural(kinds[0], shp)
        else:
            dnat = torch.stack([_d_natural(k, shp[..., j]) for j, k in enumerate(kinds)], -1)
        dshape = amp[..., owners].unsqueeze(-1) * d * dnat.unsqueeze(-1)
        return comp.sum(-2), torch.cat([comp, dshape], -2).transpose(-1, -2)

    def to_sum(self, theta: torch.Tensor, dr_sign: float = 1.0) -> Sum:
        """Model with float parameters; the terms of each class with shape parameters (AR1) sorted by their
        first one (increasing phi), gathered where that class first appears."""
        amp, shp = (v.detach().tolist() for v in self.split(theta))
        terms, col = [], 0
        for c, A in zip(self.classes, amp):
            n = len(c.wv_shape)
            terms.append(c.from_fit(A, tuple(shp[col:col + n]), dr_sign))
            col += n
        for c, _, _ in self._shaped_classes():
            idx = [i for i, t in enumerate(terms) if type(t) is c]
            group = sorted((terms[i] for i in idx), key=lambda p, k=c.wv_shape[0]: getattr(p, k))
            rest = [t for i, t in enumerate(terms) if i not in idx]
            terms = rest[:idx[0]] + group + rest[idx[0]:]
        return Sum(terms)

    def theta_of(self, model: Sum) -> torch.Tensor | None:
        """Unconstrained parameters of a fully set model of this structure (None if some are unset)."""
        if not model.is_set:
            return None
        amp, shape = [], []
        for t in model:
            shape += [_unconstrained_float(t.transforms[k], float(getattr(t, k))) for k in t.wv_shape]
            amp.append(math.log(max(t.amplitude(), 1e-300)))
        return torch.tensor(amp + shape, dtype=torch.float64)
