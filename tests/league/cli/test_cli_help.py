"""Every option of every `hcsp` command says what it is in its --help, and what it is when not
given: the whole parser is walked, group by group, command by command."""

from __future__ import annotations

import argparse
from collections.abc import Iterator

from league.cli import build_parser


def commands(parser: argparse.ArgumentParser, path: tuple[str, ...] = ("hcsp",)) -> Iterator[
        tuple[tuple[str, ...], argparse.ArgumentParser]]:
    """``parser`` and every parser below it, each with the words that reach it."""
    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from commands(sub, (*path, name))


def arguments(parser: argparse.ArgumentParser) -> Iterator[argparse.Action]:
    """What a user types after the command: options and positionals (not -h, --version or the
    choice of a subcommand)."""
    for action in parser._actions:
        if not isinstance(action, argparse._HelpAction | argparse._VersionAction | argparse._SubParsersAction):
            yield action


def name(action: argparse.Action) -> str:
    return "/".join(action.option_strings) or action.dest


def unexplained(parser: argparse.ArgumentParser) -> list[str]:
    """The arguments of ``parser`` whose help is missing or empty."""
    return [name(a) for a in arguments(parser) if a.help is not argparse.SUPPRESS and not (a.help or "").strip()]


def default_unsaid(parser: argparse.ArgumentParser) -> list[str]:
    """The options of ``parser`` that take a value with a default (not None: an option left out
    then means nothing is set) whose help does not say the default."""
    return [
        name(a) for a in arguments(parser)
        if a.option_strings and a.nargs != 0 and a.default is not None and a.default is not argparse.SUPPRESS
        and "default" not in (a.help or "").lower()
    ]


def test_the_walk_reaches_every_group_and_command():
    reached = {" ".join(path[1:]) for path, _ in commands(build_parser())}
    for expected in ("eval chain", "train high-level", "replay inspect", "bench replay", "bench solvers",
                     "bench rollout", "bench hierarchy", "bench stage2", "bench stage3", "bench train",
                     "league run", "api", "sim export-mjcf", "report", "demo"):
        assert expected in reached, sorted(reached)
    assert len(reached) > 30


def test_every_option_of_every_command_has_help():
    missing = {" ".join(path): options for path, parser in commands(build_parser())
               if (options := unexplained(parser))}
    assert missing == {}, "options with no help text:\n" + "\n".join(f"  {k}: {v}" for k, v in missing.items())


def test_every_option_with_a_default_says_it():
    missing = {" ".join(path): options for path, parser in commands(build_parser())
               if (options := default_unsaid(parser))}
    assert missing == {}, "options whose help does not say their default:\n" + "\n".join(
        f"  {k}: {v}" for k, v in missing.items())


def test_every_help_text_formats():
    """A help string with a stray % (or a %(name)s argparse does not know) breaks --help: each
    command's help prints."""
    for path, parser in commands(build_parser()):
        assert parser.format_help(), path
