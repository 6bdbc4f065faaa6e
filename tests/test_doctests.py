"""The examples in the docstrings of the main public functions run and show what they say."""
from __future__ import annotations

import doctest
import importlib

import pytest

#: modules whose docstring examples are run (each example is small: the whole file takes seconds)
MODULES = ("torchins.montecarlo", "torchins.options", "torchins.problem", "torchins.budget", "torchins.aiding.gnss",
           "torchins.aiding.heading", "torchins.aiding.vehicle", "torchins.calibration.variance",
           "torchins.calibration.gmwm", "torchins.calibration.avlr", "torchins.calibration.mle",
           "torchins.navigation_errors", "torchins.scenario.build", "torchins.study.runner", "torchins.study.run")

#: functions and classes whose docstring must carry an example
WITH_EXAMPLES = ("montecarlo.monte_carlo", "options.RunOptions", "problem.build_problem", "budget.error_budget",
                 "aiding.gnss.GNSS", "aiding.heading.Heading", "aiding.vehicle.NonHolonomic", "aiding.vehicle.Odometer",
                 "aiding.vehicle.ZeroVelocity", "calibration.variance.wavelet_variance",
                 "calibration.variance.allan_variance", "calibration.gmwm.gmwm", "calibration.avlr.avlr",
                 "calibration.mle.fit_mle", "navigation_errors.components", "navigation_errors.summary_rows",
                 "navigation_errors.epoch_statistics", "navigation_errors.window_statistics",
                 "scenario.build.load_scenario", "study.runner.run_study", "study.run.run_scenario")


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples_run(name):
    result = doctest.testmod(importlib.import_module(name), optionflags=doctest.ELLIPSIS, report=False)
    assert result.attempted > 0, f"{name} has no examples"
    assert result.failed == 0, f"{result.failed} of {result.attempted} examples of {name} failed (run pytest " \
                               f"--doctest-modules on its file to see them)"


@pytest.mark.parametrize("qualname", WITH_EXAMPLES)
def test_main_functions_document_arguments_results_and_an_example(qualname):
    module, name = qualname.rsplit(".", 1)
    doc = getattr(importlib.import_module(f"torchins.{module}"), name).__doc__
    assert ">>> " in doc, f"{qualname}: no example"
    assert "Args:" in doc, f"{qualname}: no Args section"
    assert "Returns:" in doc or isinstance(getattr(importlib.import_module(f"torchins.{module}"), name), type), \
        f"{qualname}: no Returns section"
