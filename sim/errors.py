"""Errors about what a user gave us (a value, a file, a key), shared by every room.

The lowest room owns it so that `sim` needs nothing above it; `api`, which imports only
`league`, takes it from `league.errors`. The CLI prints these without a traceback.
"""


class UserError(ValueError):
    """Bad input: the message names the offending value and what would be accepted."""
