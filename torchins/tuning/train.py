"""Training loop for `LearnableModel`s (experimental): Adam on the unconstrained parameters, train / validation
replicates with disjoint seeds, gradient clipping, skipped non-finite steps, early stopping, learning curves, and
the held-out comparison of the tuned model with the starting and true models."""
from __future__ import annotations

__all__ = ["HELDOUT_STATS", "TrainResult", "apply_gradients", "heldout_comparison", "heldout_table",
           "plot_learning_curve", "train"]

import math
import sys
import time
from dataclasses import dataclass, replace
from typing import Callable, Sequence

import torch

from ..errors import bad_input
from ..files import write_figure
from ..study.uncertainty import Estimate, mean_interval, ratio_interval
from .engine import TuningProblem, run_losses
from .losses import as_losses, gaussian_nll, objective_value
from .params import LearnableModel


@dataclass
class TrainResult:
    """Outcome of `train`.

    model: the `LearnableModel`, left at its best validation objective; losses: the terms with the scales
    used; history: one dict per iteration (0 = the starting model) with iteration, train / val (dicts of loss
    values), train_objective / val_objective, grad_norm, skipped (bool), lr, seconds, theta (list);
    best_iteration, best_objective; stopped_early; n_skipped: steps skipped for non-finite values.
    """

    model: LearnableModel
    losses: tuple
    history: list
    best_iteration: int
    best_objective: float
    stopped_early: bool
    n_skipped: int

    def summary(self) -> str:
        h0, hb = self.history[0], self.history[self.best_iteration]
        lines = [f"iterations: {len(self.history) - 1} (best {self.best_iteration}"
                 f"{', stopped early' if self.stopped_early else ''}, {self.n_skipped} skipped steps)",
                 f"validation objective: {h0['val_objective']:.6g} -> {hb['val_objective']:.6g}"]
        for x in self.losses:
            lines.append(f"  {x.name}: {h0['val'][x.name]:.6g} -> {hb['val'][x.name]:.6g}")
        return "\n".join(lines)


def apply_gradients(model: LearnableModel, optimizer: torch.optim.Optimizer, clip: float | None) -> tuple[bool, float]:
    """Clip the gradient norm to `clip` and step; a non-finite gradient is discarded (no step).

    Returns (stepped, gradient norm before clipping).
    """
    g = model.theta.grad
    if g is None:
        return False, 0.0
    norm = float(g.norm())
    if not math.isfinite(norm):
        optimizer.zero_grad(set_to_none=True)
        return False, norm
    if clip is not None:
        torch.nn.utils.clip_grad_norm_([model.theta], clip)
    optimizer.step()
    optimizer.zero_grad(set_to_none=True)
    return True, norm


def _progress(entry: dict, total: int) -> None:
    from ..progress import format_seconds

    it = entry["iteration"]
    tr = "-" if entry["train_objective"] is None else f"{entry['train_objective']:.5g}"
    # iteration 0 is the starting model's validation; the ETA assumes the iterations left cost as the past ones
    eta = entry["seconds"] * (total - it) / it if it > 0 else float("nan")
    sys.stderr.write(f"tune: iteration {it}/{total}  train {tr}  val {entry['val_objective']:.5g}"
                     f"{'  (skipped)' if entry['skipped'] else ''}  {entry['seconds']:.0f} s | ETA "
                     f"{format_seconds(eta)} (at most; early stopping ends sooner)\n")
    sys.stderr.flush()


def train(model: LearnableModel, problem: TuningProblem, losses: Sequence = ("nll",),
          val_problem: TuningProblem | None = None, train_runs: int = 32, val_runs: int = 32, train_seed: int = 1,
          val_seed: int = 2, iterations: int = 20, lr: float = 0.1, lr_decay: float = 1.0,
          clip: float | None = 1.0, patience: int = 5,
          min_delta: float = 0.0, start: float = 0.0, window: float | None = None, checkpoint: int | None = 100,
          resample: bool = True, progress: bool | Callable | None = None) -> TrainResult:
    """Fit `model`'s learnable parameters to minimise the objective of `losses` (experimental).

    problem / val_problem: the flights and truth noise of the training and validation replicates (the same
    problem by default; give the validation one its own static recordings for real-noise tuning). Replicates:
    training ids `it * train_runs ...` with `train_seed` (fresh ones every iteration when `resample`, else the
    same `train_runs`), validation ids 0..val_runs-1 with `val_seed`; the seeds must differ.
    Iteration: one gradient of the training objective (`run_losses` with `start`, `window`, `checkpoint`),
    its norm clipped to `clip`, one Adam step of size `lr` on the unconstrained parameters (multiplied by
    `lr_decay` after every iteration: near the optimum a constant step only oscillates); then the
    validation objective. A non-finite gradient is skipped; a step that makes the validation objective
    non-finite is undone and the step size halved. Stops after `patience` iterations without a validation
    improvement larger than `min_delta`, and leaves the model at its best validation objective.
    mse terms without a scale are scaled by their validation value for the starting model.
    progress: True prints one line per iteration on stderr; a callable gets each history entry.
    """
    losses = as_losses(losses)
    val_problem = problem if val_problem is None else val_problem
    for name, v, lo in (("train_runs", train_runs, 1), ("val_runs", val_runs, 1), ("iterations", iterations, 0),
                        ("patience", patience, 1)):
        if isinstance(v, bool) or not isinstance(v, int) or v < lo:
            raise bad_input("train", name, v, f"an integer >= {lo}")
    if train_seed == val_seed:
        raise bad_input("train", "val_seed", val_seed,
                        f"a seed other than train_seed = {train_seed} (disjoint replicates)")
    if not (isinstance(lr, (int, float)) and lr > 0):
        raise bad_input("train", "lr", lr, "a step size > 0")
    if not (isinstance(lr_decay, (int, float)) and 0 < lr_decay <= 1):
        raise bad_input("train", "lr_decay", lr_decay, "a factor in (0, 1]")
    if clip is not None and not (isinstance(clip, (int, float)) and clip > 0):
        raise bad_input("train", "clip", clip, "None or a gradient norm > 0")
    if len(model.names) == 0:
        raise bad_input("train", "model", model, "a model with at least one learnable parameter")
    report = (lambda e: _progress(e, iterations)) if progress is True else (progress or None)
    kw = dict(start=start, window=window, checkpoint=checkpoint)

    def validate():
        return run_losses(val_problem, model, range(val_runs), val_seed, losses, start=start)

    t0 = time.perf_counter()
    v0 = validate()
    losses = tuple(replace(x, scale=v0.values[x.name]) if x.kind == "mse" and x.scale is None
                   and v0.values[x.name] > 0 else x for x in losses)
    val_obj = objective_value(v0.values, losses)
    history = [dict(iteration=0, train=None, train_objective=None, val=v0.values, val_objective=val_obj,
                    grad_norm=None, skipped=False, lr=lr, seconds=time.perf_counter() - t0,
                    theta=model.theta.detach().tolist())]
    if report:
        report(history[0])
    best_obj = val_obj if math.isfinite(val_obj) else math.inf
    best_it, best_theta = 0, model.theta.detach().clone()
    opt = torch.optim.Adam([model.theta], lr=lr)
    stale, n_skipped, stopped = 0, 0, False
    for it in range(1, iterations + 1):
        before = model.theta.detach().clone()
        ids = range((it - 1) * train_runs, it * train_runs) if resample else range(train_runs)
        opt.zero_grad(set_to_none=True)
        tr = run_losses(problem, model, ids, train_seed, losses, backward=True, **kw)
        if not math.isfinite(tr.objective):
            opt.zero_grad(set_to_none=True)
            stepped, norm = False, float("nan")
        else:
            stepped, norm = apply_gradients(model, opt, clip)
        v = validate() if stepped else None
        if v is not None and not math.isfinite(v.objective):
            model.set_theta(before)  # the step left the filter diverging: undo it, go more carefully
            for gr in opt.param_groups:
                gr["lr"] *= 0.5
            stepped, v = False, None
        if not stepped:
            n_skipped += 1
            v_values, v_obj = history[-1]["val"], history[-1]["val_objective"]
        else:
            v_values, v_obj = v.values, objective_value(v.values, losses)
        history.append(dict(iteration=it, train=tr.values, train_objective=tr.objective, val=v_values,
                            val_objective=v_obj, grad_norm=norm, skipped=not stepped,
                            lr=opt.param_groups[0]["lr"], seconds=time.perf_counter() - t0,
                            theta=model.theta.detach().tolist()))
        if report:
            report(history[-1])
        for gr in opt.param_groups:
            gr["lr"] *= lr_decay
        if stepped and v_obj < best_obj - min_delta:
            best_obj, best_it, best_theta, stale = v_obj, it, model.theta.detach().clone(), 0
        else:
            stale += 1
            if stale >= patience:
                stopped = it < iterations
                break
    model.set_theta(best_theta)
    return TrainResult(model=model, losses=losses, history=history, best_iteration=best_it,
                       best_objective=best_obj, stopped_early=stopped, n_skipped=n_skipped)


def plot_learning_curve(history: list, path, title: str = "tuning") -> None:
    """Training and validation objective per iteration (PNG at `path`); the best iteration is marked."""
    import pathlib

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    its = [h["iteration"] for h in history]
    val = [h["val_objective"] for h in history]
    tr = [(h["iteration"], h["train_objective"]) for h in history if h["train_objective"] is not None]
    fig, ax = plt.subplots(figsize=(6, 3.6), constrained_layout=True)
    if tr:
        ax.plot(*zip(*tr), "o-", color="0.6", ms=3, label="train (fresh replicates)")
    ax.plot(its, val, "o-", color="C0", ms=3, label="validation")
    b = min(range(len(val)), key=lambda i: val[i] if math.isfinite(val[i]) else math.inf)
    ax.plot([its[b]], [val[b]], "*", color="C3", ms=12, label=f"best (iteration {its[b]})")
    ax.set_xlabel("iteration")
    ax.set_ylabel("objective")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    pathlib.Path(path).parent.mkdir(parents=True, exist_ok=True)
    write_figure(path, fig, dpi=120)
    plt.close(fig)


# ------------------------------------------------------------------------------------- held-out comparison
HELDOUT_STATS = {
    "nll": ("nll [nats/epoch]", "difference"),
    "position": ("position error [m]", "ratio"),
    "attitude": ("attitude error [deg]", "ratio"),
    "nees": ("mean NEES (6 dof)", "ratio"),
    "coverage": ("coverage", "difference"),
}
"""Per-run statistics of `heldout_comparison`: {key: (column title, how it is compared with the starting model)}."""


def _per_run_stats(rec: dict, level: float) -> tuple[dict, str]:
    """Per-run (B,) statistics of collected records (`run_losses(..., collect=True)`) and the window name.

    nll: mean over all recorded epochs of the Gaussian nll of [position, orientation error] (the nll loss, per
    run); over the window (the outage epochs, or all recorded epochs when the flight has no outage): position:
    mean |p_hat - p| (m); attitude: mean |Log(R_hat^T R)| (deg); nees: mean e^T Sigma^-1 e (6 for a consistent
    filter); coverage: fraction of epochs with NEES <= chi2_6(level)."""
    from scipy.stats import chi2

    ep, eo, cov = rec["position_error"], rec["orientation_error"], rec["covariance"]  # (B, E, 3), (B, E, 6, 6)
    B, E = ep.shape[:2]
    e = torch.cat([ep, eo], -1)  # (B, E, 6)
    nll = gaussian_nll(e.reshape(B * E, 6), cov.reshape(B * E, 6, 6)).reshape(B, E)
    L = torch.linalg.cholesky(cov)
    z = torch.linalg.solve_triangular(L, e[..., None], upper=False)[..., 0]
    nees = (z * z).sum(-1)  # (B, E)
    mask = rec["in_outage"].to(torch.bool)
    window = "outage" if bool(mask.any()) else "all"
    if window == "all":
        mask = torch.ones(E, dtype=torch.bool)

    def mean(v):
        return v[:, mask].mean(1).numpy()

    return {"nll": nll.mean(1).numpy(), "position": mean(ep.norm(dim=-1)),
            "attitude": mean(torch.rad2deg(eo.norm(dim=-1))), "nees": mean(nees),
            "coverage": mean((nees <= chi2.ppf(level, 6)).to(nees.dtype))}, window


def heldout_comparison(problem: TuningProblem, models: dict, losses, ids, seed: int, start: float = 0.0,
                       level: float = 0.95) -> dict:
    """Compare filter models on the same held-out replicates `ids` with `seed` (common random numbers), on the
    output epochs from `start` (s) on.

    models: {label: model} (a `LearnableModel`, `ImuModel` or `StateSpace`), the first one the reference that
    the others are compared with; losses: the tuning terms (their objective is reported, a point value).
    Returns {"ids": (first, last), "seed", "runs", "window" ("outage" or "all"), "level", "start", "rows": [{"model",
    "objective", "losses", "stats": {key: Estimate}, "vs": {key: Estimate}}]} with the statistics of
    `HELDOUT_STATS` as means over runs with their `level` Monte-Carlo intervals and, against the reference,
    paired ratios (delta method) or differences of the per-run values.
    """
    ids = [int(i) for i in ids]
    losses = as_losses(losses)
    per_run, rows, window = {}, [], "all"
    for label, model in models.items():
        with torch.no_grad():
            out = run_losses(problem, model, ids, seed, losses, start=start, collect=True)
        per_run[label], window = _per_run_stats(out.records, level)
        rows.append({"model": label, "objective": out.objective, "losses": dict(out.values),
                     "stats": {k: mean_interval(v, level) for k, v in per_run[label].items()}})
    ref = per_run[next(iter(models))]
    for row in rows:
        mine = per_run[row["model"]]
        row["vs"] = {k: ratio_interval(mine[k], ref[k], level) if how == "ratio" else
                     mean_interval(mine[k] - ref[k], level) for k, (_, how) in HELDOUT_STATS.items()}
    return {"ids": (ids[0], ids[-1]), "seed": int(seed), "runs": len(ids), "window": window, "level": level,
            "start": float(start), "rows": rows}


def _fmt(x: Estimate) -> str:
    return f"{x.value:.4g} [{x.low:.3g}, {x.high:.3g}]" if math.isfinite(x.low) else f"{x.value:.4g}"


def heldout_table(comparison: dict) -> str:
    """`heldout_comparison`'s result as a markdown table with a line saying what its numbers are."""
    rows = comparison["rows"]
    ref = rows[0]["model"]
    cols = ["model", "objective"]
    for title, how in HELDOUT_STATS.values():
        cols += [title, f"{'/' if how == 'ratio' else '-'} {ref}"]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for row in rows:
        cells = [row["model"], f"{row['objective']:.5g}"]
        for key in HELDOUT_STATS:
            cells += [_fmt(row["stats"][key]), "" if row["model"] == ref else _fmt(row["vs"][key])]
        lines.append("| " + " | ".join(cells) + " |")
    c = comparison
    where = "in the GNSS outages" if c["window"] == "outage" else "over the flight (no outage)"
    since = f" from t = {c['start']:g} s on" if c["start"] > 0 else ""
    pct = f"{100 * c['level']:g}%"
    note = (f"Held-out replicates {c['ids'][0]}..{c['ids'][1]} (seed {c['seed']}, {c['runs']} runs, the same for "
            f"every model). Errors {where}{since}: position |p_hat - p|, attitude |Log(R_hat^T R)|, NEES of the 6 "
            f"position and attitude errors (6 when consistent), coverage: fraction of epochs with NEES <= "
            f"chi2_6({c['level']:g}) (ideal {c['level']:g}); nll over every output epoch{since}. Means over runs with {pct} "
            f"Monte-Carlo intervals; '/ {ref}' and '- {ref}': paired ratio and difference against {ref} on the "
            f"same replicates. objective: the tuning objective (no interval).")
    return note + "\n\n" + "\n".join(lines) + "\n"
