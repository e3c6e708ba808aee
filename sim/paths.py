"""Where a command writes: a file or a folder named on the command line, checked before any work
starts, so a path that cannot be written is a one-line error naming it, not a traceback after
the work. The checks ask permission bits (``os.access``), which pass for root wherever the
kernel refuses anyway (``/proc``, a full disk, a name too long): the code that makes the file or
folder does it inside ``writing``, which turns the refusal into the same one-line error."""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path

from sim.errors import UserError


@contextmanager
def writing(path: str | Path, what: str = "output file") -> Iterator[None]:
    """Around making (or checking) the file or folder ``path``: an ``OSError`` there is a
    ``UserError`` naming ``what``, the path and the reason (and the path the system named, when it
    is another: a folder above it)."""
    try:
        yield
    except BrokenPipeError:  # a device whose reader went away (`... /dev/stdout | head`): the CLI stops quietly
        raise
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        if exc.filename is not None and str(exc.filename) != str(path):
            reason = f"{reason}: {str(exc.filename)!r}"
        raise UserError(f"{what} {str(path)!r} cannot be written: {reason}") from None


def _writable_parent(path: Path, what: str) -> None:
    parent = path.parent
    while not parent.exists():  # the folders that will be made: the nearest existing one must allow it
        parent = parent.parent
    if not parent.is_dir():
        raise UserError(f"{what} {str(path)!r} cannot be written: {str(parent)!r} is a file, not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise UserError(f"{what} {str(path)!r} cannot be written: the folder {str(parent)!r} is not writable")


def output_file(text: str | Path, what: str = "output file", suffixes: Iterable[str] | None = None,
                bare: bool = False) -> Path:
    """A file to write: not a folder, its folder writable (made if missing), and with ``suffixes``
    one of those suffixes (each with its dot, lower case), or with ``bare`` none at all (a device
    such as /dev/stdout). The file itself is made later, inside ``writing``."""
    path = Path(text)
    with writing(path, what):  # a name too long fails here already
        if path.is_dir():
            raise UserError(f"{what} {str(path)!r} is a folder; name a file in it")
        if suffixes is not None:
            accepted = sorted(set(suffixes))
            if path.suffix.lower() not in accepted and not (bare and not path.suffix):
                raise UserError(f"{what} {str(path)!r} must end in one of {', '.join(accepted)}"
                                + (" (or have no suffix, as a device such as /dev/stdout)" if bare else ""))
        if path.exists() and not os.access(path, os.W_OK):
            raise UserError(f"{what} {str(path)!r} exists and is not writable")
        _writable_parent(path, what)
    return path


def output_folder(text: str | Path, what: str = "output folder", make: bool = True) -> Path:
    """A folder to write into: not a file, and writable; made now (with the folders above it) if
    missing, so that one the system refuses is an error before any work. With ``make`` false,
    only checked: a command that may still stop for another reason leaves nothing behind."""
    path = Path(text)
    with writing(path, what):
        if path.exists() and not path.is_dir():
            raise UserError(f"{what} {str(path)!r} is a file, not a folder")
        if path.is_dir():
            if not os.access(path, os.W_OK | os.X_OK):
                raise UserError(f"{what} {str(path)!r} is not writable")
            return path
        _writable_parent(path, what)
        if make:
            path.mkdir(parents=True, exist_ok=True)
    return path
