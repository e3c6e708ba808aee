"""/health's check of the database, and what a client is told when the database does not answer:
that it does not, not why. The driver's reason names the database's host, port and user, so it
goes to the server's log."""

from __future__ import annotations

import logging
import threading
import time

from sqlalchemy.engine import Engine
from sqlalchemy.exc import SQLAlchemyError

from league.store.db import schema_version

log = logging.getLogger("hcsp.api")

UNAVAILABLE = "the database is unavailable (the reason is in the hcsp api log)"


def database_unavailable(exc: SQLAlchemyError) -> dict[str, str]:
    log.warning("the database is unavailable: %s", getattr(exc, "orig", None) or exc)
    return {"message": UNAVAILABLE, "detail": UNAVAILABLE}


# A check that the database answered this recently stands: /health then answers at once, however
# many requests the server is busy with (a failed check is not kept: the next request checks again).
CHECK_FRESH_S = 0.5


class DatabaseCheck:
    """The schema version of the last successful check of the database, kept ``CHECK_FRESH_S``."""

    def __init__(self, engine: Engine) -> None:
        self._engine = engine
        self._lock = threading.Lock()
        self._seen: tuple[str | None, float] | None = None

    def recent(self) -> tuple[bool, str | None]:
        """(whether a check is fresh, the schema version it found)."""
        with self._lock:
            seen = self._seen
        if seen is None or time.monotonic() - seen[1] >= CHECK_FRESH_S:
            return False, None
        return True, seen[0]

    def check(self) -> str | None:
        """Asks the database (raises its error when it does not answer)."""
        version = schema_version(self._engine)
        with self._lock:
            self._seen = (version, time.monotonic())
        return version
