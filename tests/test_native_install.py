"""The install-time build of the compiled kernels, the declared signatures and the load-time ABI check."""
import ctypes
import json
import os
import pathlib
import subprocess
import sys

import numpy as np
import pytest
import torch

import torchins.native as native
from torchins.aiding import GNSS
from torchins.generators import figure_eight
from torchins.montecarlo import monte_carlo
from torchins.native import abi, cache
from torchins.native import filter as native_filter
from torchins.noise import ModelNoise
from torchins.options import RunOptions
from torchins.processes import AR1, QN, RW, WN
from torchins.statespace import ImuModel

ROOT = pathlib.Path(__file__).resolve().parents[1]
QUICK = ["run", "quickstart", "--runs", "8", "--set", "trajectory.duration=20", "--set", "gnss.outages=[]",
         "--quiet"]


def _compiler() -> bool:
    try:
        cache.compiler()
    except RuntimeError:
        return False
    return True


def _installed_usable():
    try:
        lib, why = native._installed()
    except abi.AbiMismatch as e:
        lib, why = None, str(e)
    if lib is None:
        pytest.skip(f"no usable install-time build of the kernels ({why}; `pip install .` makes one)")


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> pathlib.Path:
    """The install-time build, made by setup.py from this checkout into a temporary folder."""
    if not (ROOT / "setup.py").is_file() or not _compiler():
        pytest.skip("needs the source checkout (setup.py) and a C compiler")
    tmp = tmp_path_factory.mktemp("kernels")
    res = subprocess.run([sys.executable, "setup.py", "-q", "build_ext", "-b", str(tmp / "lib"), "-t",
                          str(tmp / "tmp")], cwd=ROOT, capture_output=True, text=True)
    libs = list((tmp / "lib" / "torchins" / "native").glob("_kernels*"))
    assert res.returncode == 0 and len(libs) == 1, res.stderr[-3000:]
    return libs[0]


def test_setup_build_is_loaded_in_preference_and_equals_the_torch_filter(built, monkeypatch):
    monkeypatch.setattr(native, "installed_path", lambda: built)
    monkeypatch.setattr(native, "_state", {})
    assert native.library() is not None, native.unavailable()
    assert native.origin().startswith(f"install-time build {built}"), native.origin()
    lib = native.library()
    cpu = pathlib.Path("/proc/cpuinfo")
    flags = set(cpu.read_text().split()) if cpu.is_file() and native.build.is_x86_64() else set()
    if flags:  # the dispatch chose the best level this CPU has
        best = ("x86-64-v4" if {"avx512f", "avx512bw", "avx512cd", "avx512dq", "avx512vl"} <= flags else
                "x86-64-v3" if {"avx2", "fma", "bmi2"} <= flags else "baseline")
        assert lib.tins_variant().decode().startswith(best)
    model = ImuModel(gyro=WN(1e-6) + AR1(0.995, 1e-10) + RW(1e-14), accel=[WN(1e-4) + QN(1e-7), WN(2e-4), WN(3e-4)])
    traj = figure_eight(duration=4.0, freq=100.0)
    kw = dict(truth=ModelNoise(gyro=model.gyro, accel=model.accel), filter_model=model,
              aiding=GNSS(rate=2.0, velocity=True, sigma_vel=0.05), n_runs=11, seed=4, output_rate=5.0)
    a, b = (monte_carlo(traj, options=RunOptions(backend=k, chunk_size=11), **kw) for k in ("torch", "native"))
    assert b.metadata["config"]["backend"] == "native"
    for k in ("position_error", "orientation_error", "covariance", "sensor_states"):
        x, y = getattr(a, k), getattr(b, k)
        torch.testing.assert_close(y, x, rtol=1e-9, atol=1e-9 * float(x.abs().max()), msg=k)
    assert float(b.position_error.abs().max()) > 1e-3


def test_the_baseline_variant_equals_the_torch_filter(built, tmp_path):
    """The variant that CPUs without AVX2 run (forced by TORCHINS_KERNEL_LEVEL=baseline): no fused
    multiply-adds, the same results to rounding."""
    code = ("import sys, pathlib, torch, torchins.native as n\n"
            "n.installed_path = lambda: pathlib.Path(sys.argv[1])\n"
            "from torchins.aiding import GNSS\nfrom torchins.generators import figure_eight\n"
            "from torchins.montecarlo import monte_carlo\nfrom torchins.options import RunOptions\n"
            "from torchins.processes import AR1, QN, WN\nfrom torchins.statespace import ImuModel\n"
            "m = ImuModel(gyro=WN(1e-6) + AR1(0.99, 1e-9), accel=WN(1e-4) + QN(1e-7))\n"
            "kw = dict(truth=m, filter_model=m, aiding=GNSS(rate=2.0), n_runs=9, seed=2, output_rate=5.0)\n"
            "a, b = (monte_carlo(figure_eight(duration=3.0, freq=100.0), options=RunOptions(backend=k), **kw)\n"
            "        for k in ('torch', 'native'))\n"
            "assert n.library().tins_variant() == b'baseline', n.origin()\n"
            "for k in ('position_error', 'orientation_error', 'covariance', 'sensor_states'):\n"
            "    x, y = getattr(a, k), getattr(b, k)\n"
            "    torch.testing.assert_close(y, x, rtol=1e-9, atol=1e-9 * float(x.abs().max()), msg=k)\n"
            "assert float(b.position_error.abs().max()) > 1e-3\n")
    res = subprocess.run([sys.executable, "-c", code, str(built)], env=_env(tmp_path, TORCHINS_KERNEL_LEVEL="baseline"),
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stderr[-3000:]


def test_every_kernel_function_is_declared():
    lib = native.library()
    if lib is None:
        pytest.skip(f"native kernels unavailable: {native.unavailable()}")
    for name, (res, args) in abi.SIGNATURES.items():
        fn = getattr(lib, name)
        assert fn.restype == res and list(fn.argtypes) == args, name
    with pytest.raises(ctypes.ArgumentError):
        lib.tins_ekf_stride("15")  # an undeclared call would pass the string's address as S
    assert int(lib.tins_ekf_stride(15)) == 15 + 3 * 15 + 24 * 24


class _ReorderedNoise(ctypes.Structure):
    _fields_ = [("gyro_row", ctypes.c_int64), ("accel_row", ctypes.c_int64), ("gyro", ctypes.c_void_p),
                ("accel", ctypes.c_void_p)]


@pytest.mark.parametrize("where, name, value, message", [
    (native_filter, "MAX_ROWS", 9, "MAX_ROWS = 8, torchins expects 9"),
    (native, "LANES", 4, "LANES = 8, torchins expects 4"),
    (native_filter, "_Noise", _ReorderedNoise, "offset of tins_noise.gyro = 0, torchins expects 16"),
])
def test_an_abi_mismatch_is_refused_by_name(monkeypatch, where, name, value, message):
    lib = native.library()
    if lib is None:
        pytest.skip(f"native kernels unavailable: {native.unavailable()}")
    abi.check(lib, "the library")
    monkeypatch.setattr(where, name, value)
    with pytest.raises(abi.AbiMismatch, match="the library: the native kernels were built with " + message):
        abi.check(lib, "the library")
    monkeypatch.setattr(native, "_state", {})  # a fresh load: refused, the torch code takes over and says why
    assert native.library() is None
    assert message in native.unavailable()


def test_a_stale_install_time_build_is_not_loaded(built, monkeypatch, tmp_path):
    """A library built from other sources (its recorded source id differs) is passed over for the run-time
    build, with the reason kept."""
    monkeypatch.setattr(native, "installed_path", lambda: built)
    monkeypatch.setattr(native.build, "source_id", lambda folder=None: "0" * 20)
    lib, why = native._installed()
    assert lib is None and "was made from other sources" in why


def _env(tmp_path: pathlib.Path, **extra) -> dict:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path), HOME=str(tmp_path / "home"),
               TORCHINS_CACHE=str(tmp_path / "cache"), MPLBACKEND="Agg", **extra)
    env.pop("TORCHINS_NATIVE", None)
    return env


def test_the_installed_library_is_found_without_writing_the_cache(tmp_path):
    _installed_usable()
    (tmp_path / "home").mkdir()
    code = "import torchins.native as n; assert n.library() is not None, n.unavailable(); print(n.origin())"
    res = subprocess.run([sys.executable, "-c", code], env=_env(tmp_path, CC="/nonexistent"), capture_output=True,
                         text=True)
    assert res.returncode == 0, res.stderr
    assert res.stdout.startswith("install-time build"), res.stdout
    assert not (tmp_path / "cache").exists() and list((tmp_path / "home").iterdir()) == []


def _cells(folder: pathlib.Path) -> dict:
    out = {}
    for f in sorted((folder / "cells").glob("*.npz")):
        with np.load(f) as z:
            out.update({f"{f.stem}/{k}": z[k] for k in z.files if z[k].dtype.kind == "f"})
    return out


@pytest.mark.slow
def test_quickstart_without_a_compiler_runs_the_installed_kernels_with_the_same_numbers(tmp_path):
    """`torchins run` with CC pointing nowhere and no compiler on PATH uses the install-time build, says
    nothing about a fallback, writes no kernel cache, and gives the numbers of a run whose kernels the
    system compiler built at run time."""
    _installed_usable()
    if not _compiler():
        pytest.skip("the comparison run needs a C compiler")
    (tmp_path / "home").mkdir()
    bare = _env(tmp_path, CC="/nonexistent", PATH=os.path.dirname(sys.executable))
    probe = "import torchins.native as n, sys; sys.stderr.write('ORIGIN ' + str(n.origin()) + '\\n'); "
    run = "from torchins.cli import main; sys.exit(main(sys.argv[1:]))"
    res = subprocess.run([sys.executable, "-c", probe + run, *QUICK, "--out", str(tmp_path / "bare")], env=bare,
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stderr[-3000:]
    assert "ORIGIN install-time build" in res.stderr and "unavailable" not in res.stderr, res.stderr[-3000:]
    assert not (tmp_path / "cache").exists()
    info = subprocess.run([sys.executable, "-m", "torchins.cli", "info"], env=bare, capture_output=True, text=True)
    assert "CPU backend: compiled kernels (native)" in info.stdout, info.stdout + info.stderr
    # the comparison: the same run with the kernels built now by the system compiler (in the user's cache)
    env = dict(_env(tmp_path), HOME=os.environ.get("HOME", str(tmp_path / "home")))
    env.pop("TORCHINS_CACHE")
    if "TORCHINS_CACHE" in os.environ:
        env["TORCHINS_CACHE"] = os.environ["TORCHINS_CACHE"]
    skip_installed = "n.installed_path = lambda: None; "
    res = subprocess.run([sys.executable, "-c", probe.replace("sys; ", "sys; " + skip_installed) + run, *QUICK,
                          "--out", str(tmp_path / "built")], env=env, capture_output=True, text=True)
    assert res.returncode == 0, res.stderr[-3000:]
    assert "ORIGIN built at run time" in res.stderr, res.stderr[-3000:]
    a, b = _cells(tmp_path / "bare"), _cells(tmp_path / "built")
    assert a.keys() == b.keys() and any(k.endswith("position_rms") for k in a)
    for k in a:
        scale = float(np.nanmax(np.abs(a[k]))) if a[k].size and np.isfinite(a[k]).any() else 0.0
        np.testing.assert_allclose(a[k], b[k], rtol=1e-9, atol=1e-9 * scale, err_msg=k)
    studies = [json.loads((tmp_path / f / "study.json").read_text()) for f in ("bare", "built")]
    assert studies[0]["digest"] == studies[1]["digest"]
