"""One exception type for every kind of bad input, so callers (and the CLI) can catch it in one place."""

__all__ = ["TorchinsError", "bad_input", "describe", "from_fields", "one_of"]
import os

_PATH_MAX = 4096  # Linux PATH_MAX: a path is never longer, so one up to this length is always shown whole


class TorchinsError(ValueError):
    """Bad input: the message names the file, field or value, and what was expected."""


def describe(value, limit: int = 60) -> str:
    """Repr of an offending value for an error message.

    A path (an `os.PathLike`, or a one-line str of at most PATH_MAX characters) is shown whole: the user must
    see which file was meant. Any other repr longer than `limit` keeps both its ends around "...", so the
    closing part (a file name, the last items) stays readable."""
    if isinstance(value, os.PathLike):
        value = os.fspath(value)
    text = repr(value)
    if len(text) <= limit or (isinstance(value, str) and "\n" not in value and len(value) <= _PATH_MAX):
        return text
    keep = max(limit - 3, 2)
    head = keep - keep // 3
    return f"{text[:head]}...{text[len(text) - (keep - head):]}"


def one_of(names) -> str:
    """Names written plainly for an "expected ..." clause: "a", "a or b", "a, b or c"."""
    names = [str(n) for n in names]
    if not names:
        return "(none)"
    return names[0] if len(names) == 1 else f"{', '.join(names[:-1])} or {names[-1]}"


def bad_input(where: str, field: str, value, expected: str) -> TorchinsError:
    """Build the standard message: `<where>: <field> = <value>: expected <expected>`."""
    prefix = f"{where}: " if where else ""
    return TorchinsError(f"{prefix}{field} = {describe(value)}: expected {expected}")


def from_fields(cls, fields: dict):
    """`cls(**fields)`, an unknown or missing field reported as a TorchinsError naming the class."""
    try:
        return cls(**fields)
    except TypeError as e:
        raise TorchinsError(f"{cls.__name__}: {e}") from None
