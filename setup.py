"""Builds the compiled CPU kernels at install time (torchins/native/build.py); everything else is in
pyproject.toml. Without a working C compiler the install still succeeds, with a warning, and torchins builds
the kernels on first use if a compiler appears later, else runs its torch filter."""
import importlib.util
import pathlib
import sys

from setuptools import Extension, setup
from setuptools.command.build_ext import build_ext

HERE = pathlib.Path(__file__).resolve().parent
NATIVE = HERE / "torchins" / "native"


def _build_module():
    # by path: importing the package would import torch, which the build environment need not have
    spec = importlib.util.spec_from_file_location("_torchins_native_build", NATIVE / "build.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


class BuildKernels(build_ext):
    """build_ext for the kernel library: a plain C library loaded with ctypes, not a Python module."""

    def run(self):
        try:
            super().run()
        except Exception as e:  # no compiler at all: the install goes on without the kernels
            self._skip(e)

    def build_extension(self, ext):
        kb = _build_module()
        out = pathlib.Path(self.get_ext_fullpath(ext.name))
        try:
            levels = kb.build(self.compiler, NATIVE, out, pathlib.Path(self.build_temp) / "kernels",
                              log=lambda s: print(s, file=sys.stderr))
        except Exception as e:
            self._skip(e)
            return
        print(f"torchins: built the compiled CPU kernels ({', '.join(levels)}) into {out}", file=sys.stderr)

    def get_export_symbols(self, ext):
        return []  # no PyInit_ function: the library is not a Python module

    @staticmethod
    def _skip(e):
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        print(f"WARNING: torchins: the compiled CPU kernels were not built ({first}); torchins will build them "
              "on first use if a C compiler is found then, else run its slower torch filter", file=sys.stderr)


setup(ext_modules=[Extension("torchins.native._kernels", sources=[str(p.relative_to(HERE)) for p in
                                                                     sorted(NATIVE.glob("*.c"))], optional=True)],
      cmdclass={"build_ext": BuildKernels})
