"""Reading user TOML files and naming what is wrong in them: one place for every room."""

from __future__ import annotations

import tomllib
from pathlib import Path

from pydantic import ValidationError

from sim.errors import UserError


def read_toml(path: str | Path, what: str = "config") -> dict:
    """The parsed file; a missing or unparseable file is a UserError naming it."""
    path = Path(path)
    try:
        return tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise UserError(f"{what} file not found: {path}") from None
    except tomllib.TOMLDecodeError as exc:
        raise UserError(f"{path}: not valid TOML: {exc}") from None


def problems(exc: ValidationError, top: str = "(top)") -> str:
    """Each validation error as `dotted.key: what is wrong`, joined."""
    return "; ".join(
        f"{'.'.join(str(p) for p in e['loc']) or top}: "
        + ("unknown key" if e["type"] == "extra_forbidden" else e["msg"])
        for e in exc.errors()
    )
