"""Validation helpers for YAML scenario files: every error names the file, the key path and what was expected."""
from __future__ import annotations

__all__ = ["Loader", "Section", "file_problem", "load_yaml", "output_problem", "parse_yaml"]

import difflib
import math
import pathlib
import re
from typing import Any, Iterable

import yaml

from .errors import TorchinsError, describe


class Section:
    """A mapping read from a config file, remembering where it came from (`file: a.b.c`) for error messages."""

    def __init__(self, data: Any, where: str, path: str = ""):
        self.where, self.path = where, path
        if data is None:
            data = {}
        if not isinstance(data, dict):
            raise TorchinsError(f"{self._loc()}: got {describe(data)}: expected a mapping of keys to values")
        self.data = data

    def _loc(self, key: str | None = None) -> str:
        p = ".".join(x for x in (self.path, key) if x)
        return f"{self.where}: {p}" if p else self.where

    def error(self, key: str | None, msg: str) -> TorchinsError:
        return TorchinsError(f"{self._loc(key)}: {msg}")

    def check_keys(self, allowed: Iterable[str], required: Iterable[str] = ()) -> None:
        allowed = list(allowed)
        for k in self.data:
            if k not in allowed:
                close = difflib.get_close_matches(str(k), allowed, n=1)
                hint = f"; did you mean {close[0]!r}?" if close else f"; expected one of {', '.join(allowed)}"
                raise self.error(str(k), f"unknown key{hint}")
        for k in required:
            if k not in self.data:
                raise self.error(k, "missing required key")

    def __contains__(self, key):
        return key in self.data

    def section(self, key: str, default: Any = None) -> "Section":
        return Section(self.data.get(key, default), self.where, ".".join(x for x in (self.path, key) if x))

    def get(self, key: str, default: Any = None) -> Any:
        return self.data.get(key, default)

    def number(self, key: str, default: Any = None, lo: float = -math.inf, hi: float = math.inf,
               lo_open: bool = False, integer: bool = False, hi_open: bool = False) -> Any:
        v = self.data.get(key, default)
        if v is None:
            if default is None and key not in self.data:
                raise self.error(key, "missing required key")
            return None
        kind = "an integer" if integer else "a number"
        if isinstance(v, bool) or not isinstance(v, (int, float)) or (integer and not float(v).is_integer()):
            raise self.error(key, f"got {describe(v)}: expected {kind}")
        ok = math.isfinite(v) and (v > lo if lo_open else v >= lo) and (v < hi if hi_open else v <= hi)
        if not ok:
            # infinite bounds are open: the value must be finite
            left = "(" if lo_open or lo == -math.inf else "["
            right = ")" if hi_open or hi == math.inf else "]"
            finite = "a finite " + kind[kind.index(" ") + 1:] if not math.isfinite(v) else kind
            raise self.error(key, f"got {describe(v)}: expected {finite} in {left}{lo:g}, {hi:g}{right}")
        return int(v) if integer else float(v)

    def string(self, key: str, default: Any = None, choices: Iterable[str] | None = None) -> Any:
        v = self.data.get(key, default)
        if v is None:
            if key not in self.data and default is None:
                raise self.error(key, "missing required key")
            return None
        if not isinstance(v, str):
            raise self.error(key, f"got {describe(v)}: expected a string")
        if choices is not None and v not in (choices := list(choices)):
            close = difflib.get_close_matches(v, choices, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise self.error(key, f"got {v!r}{hint}: expected one of {', '.join(choices)}")
        return v

    def boolean(self, key: str, default: bool) -> bool:
        v = self.data.get(key, default)
        if not isinstance(v, bool):
            raise self.error(key, f"got {describe(v)}: expected true or false")
        return v

    def path_value(self, key: str, base: pathlib.Path) -> pathlib.Path:
        """A file path relative to the config file's folder (absolute paths kept); must exist."""
        v = self.string(key)
        p = pathlib.Path(v)
        if not p.is_absolute():
            p = (base / p).resolve()
        problem = file_problem(p)
        if problem:
            raise self.error(key, f"file {v!r} {problem}")
        return p


def file_problem(p: pathlib.Path, expected: str = "a file") -> str | None:
    """What keeps `p` from being read as a file (a folder there, or nothing), or None when it is a file."""
    if p.is_dir():
        return f"is a folder ({p}): expected {expected}"
    if not p.is_file():
        return f"does not exist (looked for {p})"
    return None


def output_problem(path, file: bool = False) -> str | None:
    """What blocks writing `path`, a folder to create or reuse (with `file`: a file to write), as the
    "expected ..." part of a message: `path` itself of the wrong kind, or a file among its parents; else None."""
    p = pathlib.Path(path).expanduser().absolute()
    parent = next(q for q in p.parents if q.exists())
    if file and p.is_dir():
        return "a file to write, but it is a folder"
    if not file and p.exists() and not p.is_dir():
        return "an output folder, but it is a file"
    if not parent.is_dir():
        return f"a path inside a folder, but {parent} is a file"
    return None


class Loader(yaml.SafeLoader):
    """YAML 1.1 safe loading with two traps closed: `1e-6` (no decimal point) is a number, as in YAML 1.2 and
    JSON, not the string '1e-6'; and a key given twice in one mapping is an error, not silently the last."""

    def construct_mapping(self, node, deep=False):
        first_line: dict = {}
        for key_node, _ in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge":  # `<<: *anchor`: its keys may be overridden here
                continue
            key = self.construct_object(key_node, deep=True)
            try:
                if key in first_line:
                    raise yaml.constructor.ConstructorError(
                        None, None, f"key {key!r} given twice (first at line {first_line[key] + 1}): expected "
                                    "each key once", key_node.start_mark)
                first_line[key] = key_node.start_mark.line
            except TypeError:  # an unhashable key: the base class reports it
                continue
        return super().construct_mapping(node, deep)


Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"))


def parse_yaml(text: str):
    """`text` read as YAML with `Loader`; raises `yaml.YAMLError`."""
    return yaml.load(text, Loader=Loader)


def load_yaml(path: str | pathlib.Path) -> Section:
    """The top-level mapping of a YAML config file (see `Loader`); an empty file, a folder, an unreadable or
    non-text file and invalid YAML raise `TorchinsError` naming the file (and the line)."""
    path = pathlib.Path(path)
    if path.is_dir():
        raise TorchinsError(f"{path}: is a folder: expected a YAML config file")
    if not path.exists():
        raise TorchinsError(f"{path}: no such config file")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise TorchinsError(f"{path}: not a text file: expected a YAML config file") from None
    except OSError as e:
        raise TorchinsError(f"{path}: cannot read ({e.strerror}): expected a readable YAML config file") from None
    try:
        data = parse_yaml(text)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        at = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        raise TorchinsError(f"{path}: invalid YAML{at}: {getattr(e, 'problem', e)}") from None
    if data is None:
        raise TorchinsError(f"{path}: the file holds nothing (empty or only comments): expected a mapping of keys "
                            "to values")
    return Section(data, str(path))
