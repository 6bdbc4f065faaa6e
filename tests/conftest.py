"""Shared fixtures: real data location, default dtype."""
from __future__ import annotations

import os
import pathlib

import pytest
import torch
import yaml

ROOT = pathlib.Path(__file__).resolve().parent.parent


def data_dir() -> pathlib.Path | None:
    """`$TORCHINS_DATA`, else `../shared/data` beside the project; None when neither exists."""
    env = os.environ.get("TORCHINS_DATA")
    for cand in ([pathlib.Path(env)] if env else []) + [ROOT.parent / "shared" / "data"]:
        if cand.is_dir():
            return cand
    return None


@pytest.fixture(scope="session")
def shared_data() -> pathlib.Path:
    d = data_dir()
    if d is None:
        pytest.skip("real data folder ../shared/data (or $TORCHINS_DATA) is absent")
    return d


@pytest.fixture(autouse=True)
def _float64_default():
    torch.set_default_dtype(torch.float64)
    yield


@pytest.fixture(params=["torch", "native"])
def backend(request) -> str:
    """Each Monte-Carlo backend in turn; the compiled one is skipped (with the reason) where it cannot build."""
    if request.param == "native":
        from torchins.native import unavailable

        why = unavailable()
        if why:
            pytest.skip(f"native kernels unavailable: {why}")
    return request.param


@pytest.fixture(params=["native", "fallback"])
def random_path(request, monkeypatch) -> str:
    """The compiled normals and sampler where available, then the torch sampler with the torch normals (the
    path off the CPU), on the CPU."""
    import torchins.processes.sampling as processes
    import torchins.rng as rng

    if request.param == "native":
        if rng.native_library() is None:
            pytest.skip("native kernels unavailable")
    else:
        monkeypatch.setattr(processes, "native_library", lambda: None)
        monkeypatch.setattr(rng, "native_library", lambda: None)
    return request.param


@pytest.fixture(scope="module")
def config(tmp_path_factory, request) -> pathlib.Path:
    """The test module's study configuration `SWEEP` (a dict) as the YAML file `<name>.yaml` in a fresh folder."""
    sweep = request.module.SWEEP
    p = tmp_path_factory.mktemp("cfg") / f"{sweep['name']}.yaml"
    p.write_text(yaml.safe_dump(sweep))
    return p
