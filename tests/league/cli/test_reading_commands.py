"""A reading command leaves the database file as it found it: `eval matchup` with policy ids,
`league show`, `league export`, `report` (without --record) and the API's GETs, on a copy of the
shipped results database; its sha256 is the same after each, and a rollback-journal file gets no
journal beside it. (A WAL-mode file opened read-only gets SQLite's -shm and -wal files beside it,
which hold nothing of it.)"""

from __future__ import annotations

import hashlib
import sqlite3
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from api.app import create_app
from league.cli import main
from league.store.db import open_database
from workers import checkpoint

SHIPPED = checkpoint.REPO / "checkpoints" / "league" / "results.db"


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture(params=["delete", "wal"])
def copy(request, tmp_path) -> Path:
    """The shipped database copied whole (the online backup: a file being written has its WAL
    too), in rollback-journal mode (as a copy made by `sqlite3 .backup` is) or in WAL mode."""
    to = tmp_path / "league.db"
    source = sqlite3.connect(f"file:{SHIPPED}?mode=ro", uri=True)
    target = sqlite3.connect(to)
    source.backup(target)
    target.execute(f"PRAGMA journal_mode={request.param}")
    source.close()
    target.close()
    return to


def _journal_left(copy: Path) -> list[str]:
    """The files SQLite left beside a rollback-journal database (a WAL one gets -shm and -wal)."""
    with sqlite3.connect(f"file:{copy}?mode=ro", uri=True) as c:
        wal = c.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    return [] if wal else [p.name for p in copy.parent.glob("league.db-*")]


def _ids(path: Path) -> tuple[int, str, str]:
    with sqlite3.connect(f"file:{path}?mode=ro", uri=True) as c:
        (policy,) = c.execute("SELECT id FROM policies WHERE kind = 'high_level' AND checkpoint_path LIKE "
                              "'checkpoints/league/stage2/%' ORDER BY id LIMIT 1").fetchone()
        population, run = c.execute("SELECT p.name, r.name FROM populations p JOIN runs r ON r.id = p.run_id "
                                    "WHERE r.name = 'baseline-sp'").fetchone()
    return policy, population, run


def test_reading_commands_leave_the_file_as_it_was(copy, tmp_path, monkeypatch):
    monkeypatch.chdir(checkpoint.REPO)  # the stored locations are relative to the repository
    url = f"sqlite:///{copy}"
    policy, population, run = _ids(copy)
    before = _sha(copy)
    commands = [
        ["eval", "matchup", str(policy), "bot", "--episodes", "2", "--seeds", "1", "--games", "2", "--db", url],
        ["league", "show", "--db", url],
        ["league", "show", "--json", "--db", url],
        ["league", "export", population, "--run", run, "--out", str(tmp_path / "export"), "--db", url],
        ["report", run, "--out", str(tmp_path / "report" / "results.md"), "--db", url],
    ]
    for argv in commands:
        assert main(argv) == 0, argv
        assert _sha(copy) == before, f"{' '.join(argv[:2])} changed the database file"
        assert not _journal_left(copy), argv
    engine = open_database(url, read_only=True)
    with TestClient(create_app(engine, token="")) as client:
        for path in ("/runs", "/policies?limit=50", "/populations", f"/policies/{policy}", "/jobs", "/results",
                     "/nash-evaluations", "/exploitability-evaluations", "/matrix?policy_ids=1,2", "/health"):
            assert client.get(path).status_code in (200, 404, 422), path
    engine.dispose()
    assert _sha(copy) == before
