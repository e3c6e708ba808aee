"""Every hcsp command in deploy/README.md's code blocks is one the CLI accepts: it parses with
the CLI's own parser, `hcsp SUBCOMMAND --help` runs and lists each option it uses, and a config
it names loads."""

from __future__ import annotations

import contextlib
import io
import subprocess
import sys
from pathlib import Path

import pytest

from league.cli import build_parser
from league.running.config import load_config
from tests.deploy.manifests import ROOT, readme_commands

HCSP = str(Path(sys.executable).parent / "hcsp")


COMMANDS = readme_commands()


def subcommand(argv: list[str]) -> list[str]:
    return [w for w in argv[:2] if not w.startswith("-")][: 1 if argv[0] == "api" else 2]


def test_the_readme_has_the_commands_a_deployment_needs():
    used = {" ".join(subcommand(argv)) for argv in COMMANDS}
    assert {"league run", "api", "league show", "bench sim", "bench rollout"} <= used, used


@pytest.mark.parametrize("argv", COMMANDS, ids=[" ".join(a) for a in COMMANDS])
def test_each_command_parses_with_the_clis_parser(argv):
    errors = io.StringIO()
    with contextlib.redirect_stderr(errors):
        try:
            args = build_parser().parse_args(argv)
        except SystemExit:
            pytest.fail(f"hcsp {' '.join(argv)}: {errors.getvalue().strip()}")
    assert getattr(args, "func", None) is not None, f"hcsp {' '.join(argv)} names no command"
    config = getattr(args, "config", None)
    if config is not None and (ROOT / config).is_file():
        load_config(ROOT / config)


@pytest.mark.parametrize("words", sorted({tuple(subcommand(a)) for a in COMMANDS}), ids=" ".join)
def test_each_subcommands_help_lists_the_options_used(words):
    out = subprocess.run([HCSP, *words, "--help"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    mine = [argv for argv in COMMANDS if tuple(subcommand(argv)) == words]
    used = {w.split("=")[0] for argv in mine for w in argv if w.startswith("--")}
    missing = [option for option in sorted(used) if option not in out.stdout]
    assert not missing, f"hcsp {' '.join(words)} --help does not list {missing}"
