"""What a client is told when the database does not answer: that it does not, not why. The
driver's reason names the database's host, port and user, so it goes to the server's log."""

from __future__ import annotations

import logging

from sqlalchemy.exc import SQLAlchemyError

log = logging.getLogger("hcsp.api")

UNAVAILABLE = "the database is unavailable (the reason is in the hcsp api log)"


def database_unavailable(exc: SQLAlchemyError) -> dict[str, str]:
    log.warning("the database is unavailable: %s", getattr(exc, "orig", None) or exc)
    return {"message": UNAVAILABLE, "detail": UNAVAILABLE}
