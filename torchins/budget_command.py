"""`torchins budget CONFIG`: the error budget of one filter of a scenario file, its figures and tables."""
from __future__ import annotations

import math
import pathlib

from .budget import Budget, error_budget
from .budget_report import write_budget
from .errors import TorchinsError

__all__ = ["budget_command", "scenario_inputs"]


def scenario_inputs(config, overrides=(), filter_name: str | None = None, instance: int | None = None) -> tuple:
    """(`error_budget` keyword arguments, filter name) of a scenario file or built-in name: its trajectory, GNSS,
    initial uncertainty and conventions, the true model of `instance` (default: the first selected) and the
    filter `filter_name` (default: the first; "truth" also names the instance's true model when no filter has
    that name). Calibrated filters need their fit first, so they are refused here."""
    from .scenario import load_scenario

    sc = load_scenario(config, overrides=overrides)
    i = sc.selected[0] if instance is None else instance
    if not 0 <= i < len(sc.truth_models):
        raise TorchinsError(f"{config}: instance {i}: expected 0..{len(sc.truth_models) - 1}")
    truth = sc.truth_models[i]
    if truth is None:
        raise TorchinsError(f"{config}: truth: the error budget needs a noise model, but the truth is static "
                            "recordings")
    name = next(iter(sc.filters)) if filter_name is None else filter_name
    spec = sc.filters.get(name)
    if spec is None and name != "truth":
        raise TorchinsError(f"{config}: filter {name!r}: expected one of {', '.join(map(repr, sc.filters))} or 'truth'")
    if spec is not None and spec.calibrated:
        fixed = [f for f, s in sc.filters.items() if not s.calibrated]
        raise TorchinsError(f"{config}: filter {name!r} is calibrated ({spec.kind}), its model is only known after "
                            f"its fit: expected a fixed filter ({', '.join(map(repr, fixed + ['truth']))})")
    model = truth if spec is None or spec.kind == "truth" else spec.model
    return dict(trajectory=sc.trajectory, truth=truth, filter_model=model, gnss=sc.gnss, p0=sc.initial,
                sensor_p0=sc.sensor_p0, truth_start=sc.truth_start, output_rate=sc.output_rate), name


def budget_command(config_path, out_dir, overrides=(), filter_name: str | None = None,
                   instance: int | None = None) -> tuple[Budget, list[pathlib.Path]]:
    """Compute the error budget of a scenario's filter (see `scenario_inputs`) and write its figures, table and
    arrays into `out_dir` (`torchins.budget_report.write_budget`): windows before, in and after the first outage,
    or the whole flight without one. Returns the budget and the paths written."""
    kw, _ = scenario_inputs(config_path, overrides, filter_name, instance)
    budget = error_budget(**kw)
    windows = None
    if not budget.outages:
        t = budget.times
        windows = {"flight": (float(t[0]), math.nextafter(float(t[-1]), math.inf))}
    return budget, write_budget(budget, out_dir, windows)
