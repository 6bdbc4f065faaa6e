"""Where the compiled kernels live, and the checks made before one is loaded into this process.

Loading a shared library runs its code as the user who loads it, so the cache must be a folder nobody else can
write. The folder is `$TORCHINS_CACHE`, else `~/.cache/torchins`, else (a home that cannot be written)
`<temporary directory>/torchins-<uid>`; one this module creates is created with mode 0700. Before a library is
loaded:

- the folder must belong to this user and be writable by no one else (no group or other write bit), else
  `UnsafeCache` names it and the fix;
- the library must be a regular file (not a link) of this user, writable by no one else, and equal byte for
  byte to what was built: its SHA-256 is stored beside it (`<library>.sha256`, written after the library), so
  a truncated, emptied or replaced file is rebuilt instead of loaded (a truncated library crashes the process
  with a bus error, which no exception can catch);
- a library that still fails to load is rebuilt once, then reported.

The compiler is `$CC` read as a command line (`ccache gcc -m64` works), default `cc`. A build writes a hidden
temporary `.<library>.<pid>.<random>.tmp` beside the target and renames it into place, so concurrent builds
never load a partial file; a failed or interrupted build removes its temporary, and the temporaries of builds
whose process is gone (killed) are removed by the next build.
"""
from __future__ import annotations

import ctypes
import hashlib
import os
import pathlib
import secrets
import shlex
import shutil
import stat
import subprocess
import tempfile

from ..errors import TorchinsError

TEMP_SUFFIX = ".tmp"


class UnsafeCache(TorchinsError):
    """The kernel cache (folder or library) could be written by another user, or is not this user's."""


class LoadFailure(TorchinsError):
    """A freshly rebuilt kernel library still fails to load."""


def compiler() -> list[str]:
    """The C compiler command line: `$CC` split as a shell would (default `cc`); raises RuntimeError when its
    program is not found."""
    text = os.environ.get("CC", "").strip() or "cc"
    try:
        cmd = shlex.split(text)
    except ValueError as e:
        raise RuntimeError(f"CC = {text!r} is not a command line ({e})") from None
    if not cmd or shutil.which(cmd[0]) is None:
        raise RuntimeError(f"no C compiler found (looked for {cmd[0] if cmd else text!r} of CC = {text!r}; set CC "
                           "to use another)")
    return cmd


def _uid() -> int | None:
    return os.getuid() if hasattr(os, "getuid") else None


def check_folder(path: pathlib.Path) -> None:
    """Raise `UnsafeCache` unless `path` is a folder of this user that no one else may write."""
    try:
        st = os.stat(path)
    except OSError as e:
        raise UnsafeCache(f"{path}: cannot use as the kernel cache ({e.strerror}): expected a folder of your "
                          "own; set TORCHINS_CACHE to one") from None
    uid = _uid()
    if not stat.S_ISDIR(st.st_mode):
        raise UnsafeCache(f"{path}: the kernel cache is not a folder: expected a folder of your own; set "
                          "TORCHINS_CACHE to one")
    if uid is not None and st.st_uid != uid:
        raise UnsafeCache(f"{path}: the kernel cache folder belongs to user id {st.st_uid}, not you ({uid}): "
                          "refusing to load code from it; set TORCHINS_CACHE to a folder of your own")
    if uid is not None and st.st_mode & 0o022:
        raise UnsafeCache(f"{path}: the kernel cache folder is writable by others (mode {stat.S_IMODE(st.st_mode):o}"
                          f"): refusing to load code from it; run chmod go-w {shlex.quote(str(path))} or set "
                          "TORCHINS_CACHE to a private folder")


def check_library(path: pathlib.Path) -> None:
    """Raise `UnsafeCache` unless `path` is a regular file of this user that no one else may write."""
    st = os.lstat(path)
    uid = _uid()
    if not stat.S_ISREG(st.st_mode):
        raise UnsafeCache(f"{path}: the cached kernel library is not a regular file (a link?): refusing to load "
                          "it; remove it (it is rebuilt) or set TORCHINS_CACHE to a folder of your own")
    if uid is not None and (st.st_uid != uid or st.st_mode & 0o022):
        raise UnsafeCache(f"{path}: the cached kernel library belongs to user id {st.st_uid} with mode "
                          f"{stat.S_IMODE(st.st_mode):o}: refusing to load it (expected your own file, writable "
                          "only by you); remove it (it is rebuilt) or set TORCHINS_CACHE to a folder of your own")


def _make_private(path: pathlib.Path) -> bool:
    """Create folder `path` (mode 0700, parents as usual) if needed; whether it is now a writable folder."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.mkdir(mode=0o700, exist_ok=True)
    except OSError:
        return False
    return path.is_dir() and os.access(path, os.W_OK | os.X_OK)


def cache_dir() -> pathlib.Path:
    """The kernel cache folder (module docstring), created if needed and checked (`check_folder`)."""
    env = os.environ.get("TORCHINS_CACHE")
    if env:
        root = pathlib.Path(env).expanduser()
        if not _make_private(root):
            raise UnsafeCache(f"TORCHINS_CACHE = {env!r}: cannot create or write that folder: expected a "
                              "writable folder of your own")
    else:
        root = pathlib.Path.home() / ".cache" / "torchins"
        if not _make_private(root):
            root = pathlib.Path(tempfile.gettempdir()) / f"torchins-{_uid() if _uid() is not None else 'user'}"
            if not _make_private(root) and not root.is_dir():
                raise UnsafeCache(f"{root}: cannot create the kernel cache (the home cache is not writable "
                                  "either): set TORCHINS_CACHE to a writable folder of your own, or "
                                  "TORCHINS_NATIVE=0 to run without the kernels")
    check_folder(root)
    if not os.access(root, os.W_OK | os.X_OK):
        raise UnsafeCache(f"{root}: the kernel cache folder is not writable: set TORCHINS_CACHE to a writable "
                          "folder of your own, or TORCHINS_NATIVE=0 to run without the kernels")
    return root


def _digest_file(path: pathlib.Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _sidecar(lib: pathlib.Path) -> pathlib.Path:
    return lib.with_name(lib.name + ".sha256")


def intact(lib: pathlib.Path) -> bool:
    """Whether `lib` exists and equals what was built (its recorded SHA-256); checks its owner and mode first."""
    if not os.path.lexists(lib):
        return False
    check_library(lib)
    try:
        recorded = _sidecar(lib).read_text().strip()
    except OSError:
        return False
    return recorded == _digest_file(lib)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_orphans(root: pathlib.Path) -> None:
    """Remove the build temporaries in `root` whose building process no longer exists."""
    for p in root.glob(f".torchins-native-*{TEMP_SUFFIX}"):
        parts = p.name.split(".")
        pid = next((int(x) for x in parts if x.isdigit()), None)
        if pid is None or not _alive(pid):
            try:
                p.unlink()
            except OSError:
                pass


def build(cmd: list[str], flags: list[str], sources: list[pathlib.Path], lib: pathlib.Path) -> None:
    """Compile `sources` with `cmd` and `flags` into `lib` (through a temporary renamed into place) and record
    its checksum; raises RuntimeError with the compiler's message when the build fails."""
    root = lib.parent
    remove_orphans(root)
    tmp = root / f".{lib.name}.{os.getpid()}.{secrets.token_hex(4)}{TEMP_SUFFIX}"
    side_tmp = root / f".{lib.name}.sha256.{os.getpid()}.{secrets.token_hex(4)}{TEMP_SUFFIX}"
    full = [*cmd, *flags, *[str(s) for s in sources if s.suffix == ".c"], "-o", str(tmp), "-lm"]
    try:
        res = subprocess.run(full, capture_output=True, text=True, check=False)
        if res.returncode != 0 or not tmp.is_file():
            raise RuntimeError(f"compiling the native kernels failed ({' '.join(full)}):\n{res.stderr[-2000:]}")
        os.chmod(tmp, 0o700)
        side_tmp.write_text(_digest_file(tmp) + "\n")
        os.replace(tmp, lib)  # the library first: a checksum never describes a file not yet there
        os.replace(side_tmp, _sidecar(lib))
    finally:
        for p in (tmp, side_tmp):
            try:
                p.unlink()
            except FileNotFoundError:
                pass


def load(lib: pathlib.Path, rebuild) -> ctypes.CDLL:
    """Load `lib` once it is intact (else `rebuild()` it first: the build replaces it atomically, never a
    file another process may be loading); a library that fails to load is rebuilt once, then reported as a
    `LoadFailure`."""
    if not intact(lib):
        rebuild()
    try:
        check_library(lib)
        return ctypes.CDLL(str(lib))
    except OSError as first:
        rebuild()
        check_library(lib)
        try:
            return ctypes.CDLL(str(lib))
        except OSError as e:
            raise LoadFailure(f"{lib}: the native kernels fail to load even after a rebuild ({e}; first: "
                              f"{first}): expected a loadable build; set TORCHINS_NATIVE=0 to run without them") from None
