"""One exception type for every kind of bad input, so callers (and the CLI) can catch it in one place."""


class TorchinsError(ValueError):
    """Bad input: the message names the file, field or value, and what was expected."""


def describe(value, limit: int = 60) -> str:
    """Short repr of an offending value for an error message."""
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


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
