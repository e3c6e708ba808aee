"""The repository stands alone and keeps the design's import rule (docs/design.md).

Every file that git tracks (or would add) is read: none may point to material outside the
repository or name a work session or an issue number, in its text or its path; and the rooms
import only downwards (api -> league -> workers -> sim).
"""

from __future__ import annotations

import ast
import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# Each pattern is spelled so that this file does not match it.
FORBIDDEN = {
    "a folder outside the repository": re.compile(
        r"(\.\./|/work/)share[d]\b|\bshare[d]/(DESIG[N]|SPE[C]|STYL[E]|pape[r]|hook[s])"),
    "an outside specification": re.compile(r"\bSPE[C]\b|\bSPE[C]\.md\b|\bspe[c]\.md\b"),
    "an outside design or style page": re.compile(r"\bDESIG[N]\.md\b|\bSTYL[E]\.md\b"),
    "the paper's source file": re.compile(r"hcsp-corl202[5]|\bpape[r]/"),
    "a work session": re.compile(r"\bsessio[n][ _-]?\d+", re.IGNORECASE),
    "an issue number": re.compile(r"\bissu[e][ _-]?#?\d+|\bissu[e] note", re.IGNORECASE),
}
ROOMS = ("sim", "workers", "league", "api")
# What each room may import of the others (docs/design.md: dependencies point one way).
MAY_IMPORT = {"sim": set(), "workers": {"sim"}, "league": {"workers", "sim"}, "api": {"league"}}


def _files() -> list[str]:
    try:
        out = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard", "-z"], cwd=ROOT,
                             capture_output=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout: the tracked files are unknown")
    return [name for name in out.decode().split("\0") if name and (ROOT / name).is_file()]


def _text(name: str) -> str | None:
    data = (ROOT / name).read_bytes()
    if b"\0" in data[:8192]:
        return None  # binary (checkpoints, images)
    return data.decode("utf-8", errors="replace")


def test_no_file_points_outside_the_repository_or_names_a_session_or_issue():
    found = []
    for name in _files():
        for what, pattern in FORBIDDEN.items():
            if pattern.search(name):
                found.append(f"{name}: its path names {what}")
        text = _text(name)
        if text is None:
            continue
        for number, line in enumerate(text.splitlines(), 1):
            for what, pattern in FORBIDDEN.items():
                if match := pattern.search(line):
                    found.append(f"{name}:{number}: {what} ({match.group(0)!r})")
    assert not found, "\n".join(found)


def test_the_scan_sees_what_it_forbids(tmp_path):
    lines = ["see ../sha" + "red/DESI" + "GN.md", "as in SP" + "EC section 4", "curves/sess" + "ion2/a.jsonl",
             "fixes iss" + "ue 5", "from the paper (DESI" + "GN.md)", "the sp" + "ec.md page"]
    for line in lines:
        assert any(p.search(line) for p in FORBIDDEN.values()), line
    for fine in ("STATE_SPEC = 1", "write_session(engine)", "docs/design.md", "--artifacts /shared/hcsp"):
        assert not any(p.search(fine) for p in FORBIDDEN.values()), fine


def _imported_rooms(path: Path) -> set[str]:
    rooms = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
        else:
            continue
        rooms.update(n.split(".")[0] for n in names if n.split(".")[0] in ROOMS)
    return rooms


@pytest.mark.parametrize("room", ROOMS)
def test_rooms_import_only_downwards(room):
    wrong = []
    for path in sorted((ROOT / room).rglob("*.py")):
        bad = _imported_rooms(path) - MAY_IMPORT[room] - {room}
        if bad:
            wrong.append(f"{path.relative_to(ROOT)} imports {', '.join(sorted(bad))}")
    assert not wrong, f"{room} may import only {sorted(MAY_IMPORT[room]) or 'itself'}:\n" + "\n".join(wrong)
