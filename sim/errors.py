"""Errors about what a user gave us (a value, a file, a key), shared by every room.

The lowest room owns it so that `sim` needs nothing above it; `api`, which imports only
`league`, takes it from `league.store.errors`. The CLI prints these without a traceback.
"""


class UserError(ValueError):
    """Bad input: the message names the offending value and what would be accepted."""


def first_line(exc: BaseException) -> str:
    """An exception's message in one line (its first, without a trailing colon), or its type's
    name when it has none."""
    text = str(exc).strip()
    return text.splitlines()[0].rstrip(":") if text else type(exc).__name__
