"""Where a command writes: a file or a folder named on the command line, checked before any work
starts, so a path that cannot be written is a one-line error naming it, not a traceback after
the work."""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path

from sim.errors import UserError


def _writable_parent(path: Path, what: str) -> None:
    parent = path.parent
    while not parent.exists():  # the folders that will be made: the nearest existing one must allow it
        parent = parent.parent
    if not parent.is_dir():
        raise UserError(f"{what} {str(path)!r} cannot be written: {str(parent)!r} is a file, not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise UserError(f"{what} {str(path)!r} cannot be written: the folder {str(parent)!r} is not writable")


def output_file(text: str | Path, what: str = "output file", suffixes: Iterable[str] | None = None) -> Path:
    """A file to write: not a folder, its folder writable (made if missing), and with ``suffixes``
    one of those suffixes (each with its dot, lower case)."""
    path = Path(text)
    if path.is_dir():
        raise UserError(f"{what} {str(path)!r} is a folder; name a file in it")
    if suffixes is not None:
        accepted = sorted(set(suffixes))
        if path.suffix.lower() not in accepted:
            raise UserError(f"{what} {str(path)!r} must end in one of {', '.join(accepted)}")
    if path.exists() and not os.access(path, os.W_OK):
        raise UserError(f"{what} {str(path)!r} exists and is not writable")
    _writable_parent(path, what)
    return path


def output_folder(text: str | Path, what: str = "output folder") -> Path:
    """A folder to write into: not a file, and writable (made if missing)."""
    path = Path(text)
    if path.exists() and not path.is_dir():
        raise UserError(f"{what} {str(path)!r} is a file, not a folder")
    if path.is_dir():
        if not os.access(path, os.W_OK | os.X_OK):
            raise UserError(f"{what} {str(path)!r} is not writable")
        return path
    _writable_parent(path, what)
    return path
