"""Keyword arguments renamed for consistency, still accepted under their old name for one release."""
from __future__ import annotations

import functools
import warnings
from typing import Callable


def renamed_keywords(**old_to_new: str) -> Callable:
    """Decorator: calls that pass an old keyword name (e.g. ``g=9.81`` for ``gravity``) work as before, with a
    `DeprecationWarning`; passing both spellings is a `TypeError`, as Python does for a repeated argument."""
    def decorate(fn: Callable) -> Callable:
        @functools.wraps(fn)
        def wrapper(*args, **kwargs):
            for old, new in old_to_new.items():
                if old in kwargs:
                    if new in kwargs:
                        raise TypeError(f"{fn.__name__}() got both {new!r} and its former name {old!r}")
                    warnings.warn(f"{fn.__name__}({old}=...) is deprecated: use {new}=...", DeprecationWarning,
                                  stacklevel=2)
                    kwargs[new] = kwargs.pop(old)
            return fn(*args, **kwargs)
        return wrapper
    return decorate
