"""Reading user TOML files and naming what is wrong in them, and writing configs back as TOML:
one place for every room.

Every config and scenario model derives from `StrictModel`, which holds the rules that apply to
all of their values: no unknown key, every float finite, every integer within 64 bits (the
database's and numpy's integers). Messages show a name or value of at most `SHOWN_CHARS`
characters, so that a huge key or value still gives a one-line error.
"""

from __future__ import annotations

import json
import re
import tomllib
from pathlib import Path
from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from sim.errors import UserError

SHOWN_CHARS = 60
INT_MIN, INT_MAX = -(2**63), 2**63 - 1
# Seeds are offset per generation, worker and update before they reach numpy and torch.
Seed = Annotated[int, Field(ge=0, le=2**32 - 1)]


def shown(text: object, limit: int = SHOWN_CHARS) -> str:
    """``text`` as a string of at most about ``limit`` characters (the rest elided, its length said)."""
    text = str(text)
    if len(text) <= limit:
        return text
    return f"{text[:limit]}... ({len(text)} characters)"


class StrictModel(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    @field_validator("*", mode="after")
    @classmethod
    def _ints_fit_64_bits(cls, value: Any) -> Any:
        for number in _ints(value):
            if not INT_MIN <= number <= INT_MAX:
                raise ValueError(f"{shown(number)} is not a 64-bit integer ({INT_MIN} to {INT_MAX})")
        return value


def _ints(value: Any):
    if isinstance(value, int) and not isinstance(value, bool):
        yield value
    elif isinstance(value, list | tuple | set):
        for item in value:
            yield from _ints(item)
    elif isinstance(value, dict):
        for item in value.values():
            yield from _ints(item)


def read_toml(path: str | Path, what: str = "config") -> dict:
    """The parsed file; a missing or unparseable file is a UserError naming it."""
    path = Path(path)
    try:
        return tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise UserError(f"{what} file not found: {path}") from None
    except IsADirectoryError:
        raise UserError(f"{what} file {path} is a directory") from None
    except UnicodeDecodeError as exc:
        raise UserError(f"{path}: not valid TOML: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    except ValueError as exc:  # TOMLDecodeError, or an integer literal too long to convert
        raise UserError(f"{path}: not valid TOML: {shown(exc, 200)}") from None


def problems(exc: ValidationError, top: str = "(top)") -> str:
    """Each validation error as `dotted.key: what is wrong`, joined (long names shortened)."""
    return "; ".join(
        f"{shown('.'.join(str(p) for p in e['loc'])) or top}: "
        + ("unknown key" if e["type"] == "extra_forbidden" else shown(e["msg"], 200))
        for e in exc.errors()
    )


def to_toml(data: dict[str, Any]) -> str:
    """``data`` (string keys; strings, booleans, integers, finite floats, lists and tables; None
    values left out, as a config's unset options are) as TOML text that `tomllib` reads back to
    the same data."""
    lines: list[str] = []
    _write_table(data, [], lines)
    return "\n".join(lines) + "\n"


def _write_table(data: dict[str, Any], path: list[str], lines: list[str]) -> None:
    values = {k: v for k, v in data.items() if v is not None and not isinstance(v, dict)}
    tables = {k: v for k, v in data.items() if isinstance(v, dict)}
    if path and (values or not tables):
        lines.append(f"[{'.'.join(_toml_key(p) for p in path)}]")
    lines.extend(f"{_toml_key(k)} = {_toml_value(v)}" for k, v in values.items())
    for key, table in tables.items():
        _write_table(table, [*path, key], lines)


def _toml_key(key: str) -> str:
    return key if re.fullmatch(r"[A-Za-z0-9_-]+", key) else _toml_value(key)


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, str):  # JSON's escapes (without ensure_ascii) are all TOML basic-string escapes
        return json.dumps(value, ensure_ascii=False)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{_toml_key(k)} = {_toml_value(v)}" for k, v in value.items() if v is not None) + "}"
    raise TypeError(f"{type(value).__name__} has no TOML form")
