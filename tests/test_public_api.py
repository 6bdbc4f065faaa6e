"""The public API: every `__all__` names what its module defines, and the main modules' public functions and
classes carry a docstring and type hints on every parameter and return."""
from __future__ import annotations

import importlib
import inspect
import pkgutil
import re

import pytest
import torch

import torchins

#: modules whose public functions and classes must carry docstrings and complete type hints
MAIN = ("montecarlo", "options", "problem", "aiding", "processes", "budget", "navigation_errors", "calibration",
        "scenario", "study", "metrics")

#: (qualified name, what is missing) -> why it is accepted
EXCEPTIONS: dict[tuple[str, str], str] = {}

#: packages without `__all__` -> why
NO_ALL = {"torchins.native": "the compiled back-end: internal, reached through RunOptions(backend=...) and "
                             "torchins.filters"}


def public_modules():
    """Every importable torchins module whose own name does not start with `_` (packages included)."""
    names = ["torchins"]
    for info in pkgutil.walk_packages(torchins.__path__, "torchins."):
        if not info.name.rsplit(".", 1)[-1].startswith("_"):
            names.append(info.name)
    return names


@pytest.mark.parametrize("name", public_modules())
def test_every_public_module_declares_all_and_its_names_exist(name):
    if any(name == p or name.startswith(p + ".") for p in NO_ALL):
        pytest.skip(NO_ALL[name.split(".")[0] + "." + name.split(".")[1]])
    module = importlib.import_module(name)
    assert hasattr(module, "__all__"), f"{name} has no __all__"
    assert len(set(module.__all__)) == len(module.__all__), f"{name}.__all__ repeats a name"
    missing = [n for n in module.__all__ if not hasattr(module, n)]
    assert not missing, f"{name}.__all__ names missing attributes: {missing}"


def test_top_level_names_import_and_match_their_modules():
    for name in torchins.__all__:
        obj = getattr(torchins, name)
        if name == "__version__":
            continue
        module = importlib.import_module(f"torchins.{torchins._LAZY[name]}")
        assert name in module.__all__, f"torchins.{name} is not in torchins.{torchins._LAZY[name]}.__all__"
        assert getattr(module, name) is obj


def test_user_facing_names_are_top_level():
    for name in ("RunOptions", "NonHolonomic", "Odometer", "Heading", "ZeroVelocity", "error_budget", "Measurement",
                 "Process", "monte_carlo", "build_problem", "gmwm", "avlr", "fit_mle", "wavelet_variance",
                 "allan_variance", "load_scenario", "run_study", "run_scenario"):
        assert name in torchins.__all__


def missing_parts(obj) -> list[str]:
    """What `obj` (a function or class) lacks: "docstring", "hint:<parameter>", "return hint"."""
    out = [] if inspect.getdoc(obj) else ["docstring"]
    fn = obj.__init__ if inspect.isclass(obj) else obj
    if inspect.isclass(obj) and fn is object.__init__:
        return out
    try:
        sig = inspect.signature(fn)
    except (TypeError, ValueError):  # a builtin without a signature
        return out
    out += [f"hint:{n}" for n, p in sig.parameters.items()
            if n not in ("self", "cls") and p.annotation is inspect.Parameter.empty]
    if not inspect.isclass(obj) and sig.return_annotation is inspect.Signature.empty:
        out.append("return hint")
    return out


def api_gaps() -> set[tuple[str, str]]:
    gaps = set()
    for m in MAIN:
        module = importlib.import_module(f"torchins.{m}")
        for name in module.__all__:
            obj = getattr(module, name)
            if inspect.isfunction(obj) or inspect.isclass(obj):
                gaps |= {(f"{m}.{name}", part) for part in missing_parts(obj)}
    return gaps


def test_main_public_functions_have_docstrings_and_type_hints():
    gaps = api_gaps()
    assert not gaps - set(EXCEPTIONS), f"undocumented or unannotated: {sorted(gaps - set(EXCEPTIONS))}"
    stale = set(EXCEPTIONS) - gaps
    assert not stale, f"exceptions no longer needed, remove them: {sorted(stale)}"


def test_gravity_keyword_has_one_name_and_the_former_one_still_works():
    from torchins.generators import figure_eight, fixed_wing_survey
    from torchins.imu import gravity_vector, imu_from_trajectory, mechanize

    traj = figure_eight(duration=2.0, freq=50.0, gravity=9.78)
    with pytest.warns(DeprecationWarning, match=r"figure_eight\(g=...\) is deprecated: use gravity="):
        old = figure_eight(duration=2.0, freq=50.0, g=9.78)
    assert torch.equal(old.R, traj.R)
    assert not torch.equal(figure_eight(duration=2.0, freq=50.0).R, traj.R)  # the bank depends on gravity
    with pytest.warns(DeprecationWarning):
        assert torch.equal(fixed_wing_survey(duration=5.0, g=9.7).R, fixed_wing_survey(duration=5.0, gravity=9.7).R)
    with pytest.warns(DeprecationWarning):
        assert gravity_vector(g=9.7).tolist() == [0.0, 0.0, 9.7]
    gyro, accel = imu_from_trajectory(traj, gravity=9.78)
    with pytest.warns(DeprecationWarning):
        assert torch.equal(imu_from_trajectory(traj, g=9.78)[1], accel)
    p, v, R = traj.p[1], (traj.p[2] - traj.p[1]) * 50.0, traj.R[1]
    new = mechanize(p, v, R, gyro, accel, 0.02, gravity=9.78)
    with pytest.warns(DeprecationWarning):
        old = mechanize(p, v, R, gyro, accel, 0.02, g=9.78)
    assert all(torch.equal(a, b) for a, b in zip(new, old))
    with pytest.raises(TypeError, match="both 'gravity' and its former name 'g'"):
        gravity_vector(gravity=9.7, g=9.7)


def test_renamed_data_arguments_keep_their_former_names_for_one_release():
    from torchins.calibration import fit_mle
    from torchins.generators import figure_eight
    from torchins.imu import imu_from_trajectory, reference_states

    traj = figure_eight(duration=2.0, freq=50.0)
    with pytest.warns(DeprecationWarning, match=r"imu_from_trajectory\(traj=...\)"):
        assert torch.equal(imu_from_trajectory(traj=traj)[0], imu_from_trajectory(trajectory=traj)[0])
    with pytest.warns(DeprecationWarning, match=r"reference_states\(traj=...\)"):
        assert torch.equal(reference_states(traj=traj)[1], reference_states(trajectory=traj)[1])
    x = torch.randn(512, generator=torch.Generator().manual_seed(3), dtype=torch.float64)
    with pytest.warns(DeprecationWarning, match=r"fit_mle\(series=...\)"):
        old = fit_mle(series=x, model="WN", freq=100.0, n_starts=1, n_polish=1, n_exact=1)
    new = fit_mle(x=x, model="WN", freq=100.0, n_starts=1, n_polish=1, n_exact=1)
    assert str(old.models[0]) == str(new.models[0])


def test_modules_over_500_lines_say_at_their_top_why_they_are_one():
    import ast
    import pathlib

    root = pathlib.Path(torchins.__file__).parent
    long = [p for p in sorted(root.rglob("*.py")) if len(p.read_text(encoding="utf-8").splitlines()) > 500]
    unexplained = [str(p.relative_to(root)) for p in long
                   if not re.search(r"One module, .*over 500 lines, because", " ".join(
                       (ast.get_docstring(ast.parse(p.read_text(encoding="utf-8"))) or "").split()))]
    assert not unexplained, f"modules over 500 lines without a reason at their top: {unexplained}"
