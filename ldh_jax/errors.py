"""One error type for bad input, rendered as a single line naming file and field."""

from __future__ import annotations


class InputError(ValueError):
    """Bad user input: a malformed file, a missing or wrong field, an impossible instance.

    Command-line entry points catch it, print ``str(err)`` (one line) and exit 2.
    """

    def __init__(self, source: str | None, field: str | None, message: str):
        self.source = source
        self.field = field
        self.message = message
        parts = [p for p in (source, field) if p]
        super().__init__(": ".join(parts + [message]))


def check_finite(values, source: str | None, field: str) -> None:
    """Raise InputError when any value is NaN or infinite."""
    import numpy as np

    arr = np.asarray(values, dtype=float)
    if not np.all(np.isfinite(arr)):
        raise InputError(source, field, "contains NaN or inf")
