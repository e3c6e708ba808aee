"""Errors the league raises about ids and states a caller gave it (the API maps them to 404/409).

`UserError` (bad input, defined in the lowest room, `sim.errors`) is re-exported here: `api`
depends on `league` only, so it takes the one error type from this module.
"""

from __future__ import annotations

from collections.abc import Iterable

from sim.errors import UserError

__all__ = ["DatabaseUnavailable", "JobStateError", "UnknownId", "UserError"]


class UnknownId(UserError):
    """An id that names no row: ``what`` is the kind of thing (``policy``, ``run``, ...)."""

    def __init__(self, what: str, ids: Iterable[int]) -> None:
        self.what = what
        self.ids = sorted(ids)
        shown = ", ".join(str(i) for i in self.ids)
        super().__init__(f"unknown {what} id{'s' if len(self.ids) > 1 else ''} {shown}")


class JobStateError(UserError):
    """A job transition that its current state or owner does not allow."""


class DatabaseUnavailable(RuntimeError):
    """The database stayed locked or unreachable through every retry; nothing was written."""
