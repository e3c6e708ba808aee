"""Errors about what a user gave us (a value, a file, a key), shared by every room.

The lowest room owns it so that `sim` needs nothing above it; the CLI prints these without a
traceback.
"""


class UserError(ValueError):
    """Bad input: the message names the offending value and what would be accepted."""
