"""Scenario files by name: the built-in ones shipped with torchins, or a path."""
from __future__ import annotations

__all__ = ["builtin_scenarios", "resolve"]

import pathlib
from importlib import resources

from ..errors import TorchinsError


def builtin_scenarios() -> list[str]:
    """Names of the scenario files shipped with torchins (`torchins.scenarios`)."""
    return sorted(p.name[:-5] for p in resources.files("torchins.scenarios").iterdir() if p.name.endswith(".yaml"))


def resolve(config: str | pathlib.Path) -> pathlib.Path:
    """The file of `config`: a path, or the name of a built-in scenario (also where a folder of that name is
    in the working directory, as the study folders of the experiments are)."""
    p = pathlib.Path(config)
    if p.suffix in (".yaml", ".yml") or p.is_file():
        return p
    if str(config) in builtin_scenarios():
        return pathlib.Path(str(resources.files("torchins.scenarios") / f"{config}.yaml"))
    if p.is_dir():
        raise TorchinsError(f"{config}: is a folder: expected a YAML config file or the name of a built-in "
                            f"scenario ({', '.join(builtin_scenarios())})")
    raise TorchinsError(f"{config}: no such scenario file or built-in scenario; built-ins: "
                        f"{', '.join(builtin_scenarios())}")
