"""The `hcsp` command line.

Each room contributes its commands through a module with a ``register(add)`` function, where
``add(group, name, help)`` returns an argparse parser for ``hcsp GROUP NAME`` (or ``hcsp NAME``
when group is ``None``) and the module sets ``func`` on it with ``set_defaults``. Rooms are loaded
by module name so that ``sim`` never imports ``league`` and ``league`` never imports ``api``.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import signal
import sys
from collections.abc import Callable
from importlib.metadata import PackageNotFoundError, version

from sim import cli_args  # the argument types of every room's commands (api takes them from here)
from sim.errors import UserError

__all__ = ["build_parser", "cli_args", "damaged", "main", "package_version"]

COMMAND_MODULES = ("sim.commands", "workers.commands", "league.cli.commands", "api.commands")

GROUP_HELP = {
    "sim": "the MuJoCo world: export, calibrate, scenarios",
    "bench": "benchmarks that print one JSON object",
    "train": "train policies",
    "eval": "evaluate policies and matchups",
    "league": "run and inspect a league",
    "replay": "inspect and draw MCAP replays",
}


def package_version() -> str:
    """The installed distribution's version (pyproject.toml's `version`)."""
    try:
        return version("hcsp")
    except PackageNotFoundError:
        return "unknown (not installed: run `make install`)"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="hcsp", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"%(prog)s {package_version()}")
    top = parser.add_subparsers(dest="command", metavar="COMMAND")
    groups: dict[str, argparse._SubParsersAction] = {}

    def add(group: str | None, name: str, help: str) -> argparse.ArgumentParser:
        # `help` is plain text: argparse %-formats the listing's help but not a description.
        listed = help.replace("%", "%%")
        if group is None:
            return top.add_parser(name, help=listed, description=help)
        if group not in groups:
            gp = top.add_parser(group, help=GROUP_HELP.get(group, group))
            groups[group] = gp.add_subparsers(dest="subcommand", metavar="SUBCOMMAND")
            gp.set_defaults(func=lambda args, gp=gp: gp.print_help() or 2)
        return groups[group].add_parser(name, help=listed, description=help)

    for module_name in COMMAND_MODULES:
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name != module_name:
                raise
            continue
        register: Callable = module.register
        register(add)
    return parser


def _database_errors() -> tuple[type[BaseException], ...]:
    """SQLAlchemy's database error, once a command has imported SQLAlchemy (none before)."""
    errors = sys.modules.get("sqlalchemy.exc")
    return () if errors is None else (errors.DatabaseError,)


def damaged(exc: BaseException) -> str | None:
    """The one line for data that a command could open but not read (a database damaged past its
    header, a stored value that is not what was written), or None for any other error."""
    if _database_errors() and isinstance(exc, _database_errors()):
        detail = str(getattr(exc, "orig", None) or exc).splitlines()[0]
        return f"the database could not be read ({detail}): it may be damaged; restore it or name another with --db"
    if isinstance(exc, UnicodeDecodeError | json.JSONDecodeError):
        return f"stored data could not be decoded ({exc}): the database or file it came from may be damaged"
    return None


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    func = getattr(args, "func", None)
    if func is None:
        parser.print_help()
        return 2
    try:
        status = func(args)
        sys.stdout.flush()  # a reader that went away is seen here, not at the interpreter's exit
    except BrokenPipeError:  # `hcsp ... | head -1`: stop quietly, as Unix tools do
        _quiet_stdout()
        return 128 + signal.SIGPIPE
    except UserError as exc:
        print(f"hcsp: error: {exc}", file=sys.stderr)
        return 2
    except (UnicodeDecodeError, ValueError) + _database_errors() as exc:
        reason = damaged(exc)
        if reason is None:
            raise
        print(f"hcsp: error: {reason}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("hcsp: interrupted", file=sys.stderr)
        return 130
    return int(status or 0)


def _quiet_stdout() -> None:
    """Point stdout at /dev/null, so that the interpreter's last flush of what is still buffered
    for a closed pipe fails no more (it would print an "Exception ignored" line)."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):  # no file descriptor (a test's captured stdout): nothing to silence
        pass
    finally:
        os.close(devnull)
