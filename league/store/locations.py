"""File locations as the league database stores them: relative to the working directory the league
runs in (the repository's root) whenever a file lies inside it, so a database and the checkpoints,
artifact folders and replays beside it move together to another machine or another checkout.
A location outside the working directory stays absolute.

Every column that can hold a location stores it through `PortablePath` or `PortableJSON`
(league.store.models), so no writer has to remember. A relative location is read back as it is: every
process of a league (the driver, the Coordinator and its workers on a local Ray) shares one
working directory, and the commands are run from the repository's root, as the README's are.
`legacy` is the migration's rule for databases written before this: an absolute location with a
``checkpoints/`` or ``runs/`` folder in it (the two folders the league writes into) becomes
relative from that folder.
"""

from __future__ import annotations

import os
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

from sqlalchemy import JSON, Text
from sqlalchemy.types import TypeDecorator

LEAGUE_FOLDERS = ("checkpoints", "runs")  # where the league writes: shipped artefacts, runs' artifacts
# An absolute location's prefix up to its first league folder, inside JSON or Markdown text: it
# starts where a location can start (after a quote, a backtick, a space, a bracket, or the text's start).
_LEGACY_PREFIX = re.compile(r"(?<![\w./\-])/(?:[^/\s\"'`|#()\[\]]+/)*?(?=(?:" + "|".join(LEAGUE_FOLDERS) + r")/)")


def stored(location: str) -> str:
    """``location`` as the database keeps it: relative (POSIX separators) when it lies inside the
    working directory, otherwise as given. A ``FILE#NAME`` side keeps its ``#NAME``."""
    if not location.startswith("/"):
        return location
    root = os.getcwd().rstrip("/") + "/"
    if not location.startswith(root):
        return location
    file, hash_, name = location.partition("#")
    try:
        relative = Path(file).relative_to(root).as_posix()
    except ValueError:
        return location
    return relative + hash_ + name


def each_string(value: Any, change: Callable[[str], str]) -> Any:
    """A JSON value with ``change`` applied to every string in it; keys are left alone."""
    if isinstance(value, str):
        return change(value)
    if isinstance(value, dict):
        return {k: each_string(v, change) for k, v in value.items()}
    if isinstance(value, list):
        return [each_string(v, change) for v in value]
    return value


def stored_json(value: Any) -> Any:
    """A JSON value with every location string in it `stored`."""
    return each_string(value, stored)


def legacy(text: str) -> str:
    """Text (a location, JSON or Markdown) with each absolute location that passes through a
    league folder made relative from that folder: ``/old/root/checkpoints/x.pt`` is
    ``checkpoints/x.pt``."""
    return _LEGACY_PREFIX.sub("", text)


def found(location: str) -> str:
    """A location as written, or, when no file is there (written absolute on another checkout),
    `legacy`'s: relative from its league folder."""
    return location if Path(location).is_file() else legacy(location)


class PortablePath(TypeDecorator):
    """A location column (Text): stored by `stored`."""

    impl = Text
    cache_ok = True

    def process_bind_param(self, value: str | None, dialect: Any) -> str | None:
        return None if value is None else stored(str(value))


class PortableJSON(TypeDecorator):
    """A JSON column whose strings are stored by `stored` (a run's config, a policy's meta, a job's
    payload and result)."""

    impl = JSON
    cache_ok = True

    def process_bind_param(self, value: Any, dialect: Any) -> Any:
        return stored_json(value)


# An absolute location inside text: its folders (dropped when shown) and its last part (kept).
_ABSOLUTE = re.compile(r"(?<![\w.:/\-])/(?:[^/\s\"'`|#()\[\]]+/)+(?=[^/\s\"'`|#()\[\]]+)")


def shown(text: str) -> str:
    """Text for an answer that leaves this machine (the API): relative locations as they are, an
    absolute one as its last part only, so no answer tells a client how this machine's disk is laid out."""
    return _ABSOLUTE.sub("", text)


def shown_json(value: Any) -> Any:
    """A JSON value with every string `shown`."""
    return each_string(value, shown)
