"""The style check: `ruff check` over the repository (configuration in pyproject.toml) must find nothing, so
that the test suite, and with it CI, fails on a style error."""
import pathlib
import shutil
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent


def _ruff() -> list[str] | None:
    exe = shutil.which("ruff") or (pathlib.Path(sys.executable).parent / "ruff")
    if pathlib.Path(exe).is_file():
        return [str(exe)]
    try:
        import ruff  # noqa: F401
    except ImportError:
        return None
    return [sys.executable, "-m", "ruff"]


def test_ruff_finds_nothing():
    cmd = _ruff()
    if cmd is None:
        pytest.skip("ruff is not installed (it comes with the test extra: pip install -e '.[test]')")
    res = subprocess.run([*cmd, "check", "--no-cache", str(ROOT)], capture_output=True, text=True, cwd=ROOT)
    assert res.returncode == 0, res.stdout[-4000:] + res.stderr[-2000:]
