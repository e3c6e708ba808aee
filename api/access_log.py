"""The access log without secrets: a query parameter that may carry a credential (``token``,
``access_token``, ``api_key``, ``key``, ``password``, ``secret``) is logged as ``***``. The API
reads its token from the Authorization header only, but a client may still put one in the URL."""

from __future__ import annotations

import copy
import logging
import re
from typing import Any

SECRET_PARAMETERS = ("token", "access_token", "api_key", "apikey", "key", "password", "secret")
_SECRET = re.compile(r"([?&](?:" + "|".join(SECRET_PARAMETERS) + r")=)[^&#\s]*", re.IGNORECASE)


def redacted(path: str) -> str:
    """``path`` (with its query) with each secret parameter's value replaced by ``***``."""
    return _SECRET.sub(r"\1***", path)


class RedactSecrets(logging.Filter):
    """For uvicorn's access log, whose records' arguments are (client, method, path, HTTP version,
    status)."""

    def filter(self, record: logging.LogRecord) -> bool:
        args = record.args
        if isinstance(args, tuple):
            record.args = tuple(redacted(a) if isinstance(a, str) else a for a in args)
        return True


def log_config() -> dict[str, Any]:
    """uvicorn's logging configuration with the filter on its access log."""
    from uvicorn.config import LOGGING_CONFIG

    config = copy.deepcopy(LOGGING_CONFIG)
    config.setdefault("filters", {})["redact_secrets"] = {"()": RedactSecrets}
    config["handlers"]["access"]["filters"] = ["redact_secrets"]
    return config
