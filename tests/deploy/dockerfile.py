"""deploy/Dockerfile as data, for the tests beside this file: its instructions (parsed by
dockerfile-parse), and the requirements/install.sh steps that it and `make install` run."""

from __future__ import annotations

import io
import re
import shlex
import subprocess
from functools import cache

from dockerfile_parse import DockerfileParser

from tests.deploy.manifests import DEPLOY, ROOT

DOCKERFILE = DEPLOY / "Dockerfile"
INSTALL = "requirements/install.sh"
STEP = re.compile(re.escape(INSTALL) + r"((?:\s+[^\s;&|]+)+)")


@cache
def parsed() -> DockerfileParser:
    return DockerfileParser(fileobj=io.BytesIO(DOCKERFILE.read_bytes()))


def instructions(name: str) -> list[str]:
    return [i["value"] for i in parsed().structure if i["instruction"] == name]


def install_steps(commands: list[str]) -> list[list[str]]:
    """Each ``requirements/install.sh STEP PIP [EXTRA]`` call in ``commands``, as its arguments."""
    return [shlex.split(m.group(1)) for command in commands for m in STEP.finditer(command)]


def make_install_commands() -> list[str]:
    """The commands `make install` runs on a fresh checkout (`make -n`: printed, not run)."""
    out = subprocess.run(["make", "-n", "-B", "install", "VENV=/nonexistent/venv"], cwd=ROOT, capture_output=True,
                         text=True, check=True)
    return out.stdout.splitlines()


def copied_sources() -> list[str]:
    """What the image copies from the build context (the repository root), in order."""
    sources = []
    for value in instructions("COPY"):
        words = [w for w in shlex.split(value) if not w.startswith("--")]
        sources.extend(words[:-1])
    return sources
