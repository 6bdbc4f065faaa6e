"""Names that become file names: one path component inside the output folder, never a way out of it.

Scenario and filter names, and the array names of a recording, name files and folders (`torchins-out/<name>`,
`cells/<filter>.npz`, `<sensor>_wv.png`). A name that is empty, only dots (`.`, `..`), or holds a path separator
would write elsewhere than the output folder, and two names can share a file (`a` and `a.result`: the full
result of `a` is `a.result.npz`); both are refused before any work.
"""
from __future__ import annotations

__all__ = ["RESULT_SUFFIX", "component_problem", "file_clash"]

import re

_COMPONENT = re.compile(r"[A-Za-z0-9_.-]+")
RESULT_SUFFIX = ".result"  # a cell's full result is <cell>.result.npz beside its summary <cell>.npz


def component_problem(name: str) -> str | None:
    """Why `name` cannot be used as one file-name component inside a folder (as the "expected" part of a
    message), or None."""
    if not isinstance(name, str) or not _COMPONENT.fullmatch(name):
        return "a name of letters, digits and _ . - only (it names a file in the output folder)"
    if set(name) == {"."}:
        return "a name that is not only dots (. and .. name folders, not files)"
    return None


def file_clash(names: dict) -> tuple[str, str, str] | None:
    """Two entries of {name: file stem} whose files would collide, as (name, other name, what of the other's it
    takes): the same stem up to case ("") or a stem that is the other's followed by ".result" (" the full
    result of", the file of the other's full result); None when every name has its own files."""
    owner: dict = {}
    for name, stem in names.items():
        key = stem.casefold()
        if key in owner:
            return name, owner[key], ""
        owner[key] = name
    for name, stem in names.items():
        key = stem.casefold()
        if key.endswith(RESULT_SUFFIX) and key[: -len(RESULT_SUFFIX)] in owner:
            return name, owner[key[: -len(RESULT_SUFFIX)]], " the full result of"
    return None
