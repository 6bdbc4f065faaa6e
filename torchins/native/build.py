"""The install-time build of the kernels (run by setup.py; standard library only, since it runs before torchins
and its dependencies are installed).

One shared library, `_kernels<extension suffix>` beside this file, holds ekf.c and sampler.c compiled once per
instruction-set level (on x86-64: the baseline, x86-64-v3 and x86-64-v4, those the compiler supports) and
dispatch.c, which exports the kernels under their plain names and forwards each call to the best level the
CPU running it supports. So one binary runs on any CPU of its architecture and uses AVX2/AVX-512 where they
exist. The library records `source_id` of the sources it was built from, which the loader compares.
"""
from __future__ import annotations

import hashlib
import pathlib
import platform

HERE = pathlib.Path(__file__).resolve().parent
NAME = "_kernels"  # the library's file name, before the interpreter's extension suffix
KERNELS = ("ekf.c", "sampler.c")  # compiled once per level
FLAGS = ["-O3", "-std=c11", "-fno-math-errno", "-fno-trapping-math", "-Wno-psabi"]
X86_LEVELS = (("v3", "-march=x86-64-v3"), ("v4", "-march=x86-64-v4"))


def sources(folder: pathlib.Path = HERE) -> list[pathlib.Path]:
    """The C sources and headers of the kernels, in a fixed order."""
    return sorted(folder.glob("*.c")) + sorted(folder.glob("*.h"))


def source_id(folder: pathlib.Path = HERE) -> str:
    """SHA-256 prefix (20 hex digits) of the names and contents of `sources(folder)`."""
    h = hashlib.sha256()
    for s in sources(folder):
        h.update(s.name.encode() + b"\0" + s.read_bytes())
    return h.hexdigest()[:20]


def is_x86_64() -> bool:
    return platform.machine().lower() in ("x86_64", "amd64")


def build(compiler, folder: pathlib.Path, out: pathlib.Path, tmp: pathlib.Path, log=print) -> list[str]:
    """Compile the kernels of `folder` with a setuptools compiler object into the shared library `out`,
    objects under `tmp`; returns the levels built. Raises the compiler's error when the baseline fails; a
    level the compiler does not know is left out (with a line through `log`)."""
    rel = lambda p: str(p)  # noqa: E731
    inc = [str(folder)]

    def objects(files, macros, flags, sub):
        return compiler.compile([rel(folder / f) for f in files], output_dir=str(tmp / sub), macros=macros,
                                include_dirs=inc, extra_postargs=FLAGS + flags)

    objs = objects(KERNELS, [("TINS_VARIANT", "base")], [], "base")
    levels, have = ["base"], []
    if is_x86_64():
        for level, flag in X86_LEVELS:
            try:
                objs += objects(KERNELS, [("TINS_VARIANT", level)], [flag], level)
            except Exception as e:  # an older compiler without that -march level
                log(f"torchins: kernels for {flag[7:]} not built ({str(e).splitlines()[0] if str(e) else e})")
                continue
            levels.append(level)
            have.append((f"TINS_HAVE_{level.upper()}", None))
    objs += objects(["abi.c"], [("TINS_SOURCE_ID", f'"{source_id(folder)}"')], [], "common")
    objs += objects(["dispatch.c"], [("TINS_DISPATCH", None), *have], [], "common")
    out.parent.mkdir(parents=True, exist_ok=True)
    compiler.link_shared_object(objs, str(out), libraries=["m"])
    return levels
