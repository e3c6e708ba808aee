"""File locations in the database are relative to the repository's root: written so by every
column that holds one, shown without this machine's folders by the API, and made so by the
migration for a database written with absolute ones, on SQLite and PostgreSQL."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import sqlalchemy as sa

from league.store.db import make_engine, open_database, read_session, upgrade, write_session
from league.store.locations import legacy, shown, stored
from league.store.models import Job, Policy, Run
from league.store.registry import create_run, register_policy
from league.store.relocate import relocate
from workers.checkpoint import file_sha256


def test_a_location_inside_the_working_directory_is_stored_relative(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert stored(str(tmp_path / "runs" / "a" / "x.pt")) == "runs/a/x.pt"
    assert stored(str(tmp_path / "checkpoints" / "p.json") + "#member-1") == "checkpoints/p.json#member-1"
    assert stored("/elsewhere/x.pt") == "/elsewhere/x.pt"  # outside: as given
    assert stored(str(tmp_path) + "-other/x.pt") == str(tmp_path) + "-other/x.pt"  # a sibling, not inside
    assert stored("runs/x.pt") == "runs/x.pt"


def test_legacy_locations_become_relative_from_their_league_folder_and_shown_ones_lose_their_folders():
    assert legacy('{"path": "/old/root/checkpoints/league/x.pt", "side": "/r/runs/q/p.json#m"}') == (
        '{"path": "checkpoints/league/x.pt", "side": "runs/q/p.json#m"}')
    assert legacy("| `/home/u/hcsp/runs/quickstart/population.json` |") == "| `runs/quickstart/population.json` |"
    assert legacy("/tmp/report.md and sqlite:////tmp/runs/x.db") == "/tmp/report.md and sqlite:////tmp/runs/x.db"
    assert shown("checkpoint not found: /srv/data/x.pt") == "checkpoint not found: x.pt"
    assert shown("runs/a/x.pt") == "runs/a/x.pt"


@pytest.fixture(params=["sqlite", pytest.param("postgres", marks=pytest.mark.postgres)])
def url(request) -> str:
    return request.getfixturevalue(f"{request.param}_url")


def test_every_location_column_is_written_relative(url, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    engine = open_database(url)
    here = str(tmp_path)
    with write_session(engine) as s:
        run = create_run(s, "r", {"run": {"artifacts": f"{here}/runs/r/artifacts"}})
        register_policy(s, run.id, "p", "high_level", checkpoint_path=f"{here}/runs/r/artifacts/x.pt",
                        meta={"refined": [{"path": f"{here}/runs/r/artifacts/skills/s.pt"}], "n": 3})
        s.add(Job(run_id=run.id, kind="evaluate", payload={"a": f"{here}/checkpoints/p.json#m"},
                  result={"checkpoint": f"{here}/runs/r/y.pt"}))
    with read_session(engine) as s:
        policy = s.scalars(sa.select(Policy)).one()
        assert policy.checkpoint_path == "runs/r/artifacts/x.pt"
        assert policy.meta == {"refined": [{"path": "runs/r/artifacts/skills/s.pt"}], "n": 3}
        assert s.scalars(sa.select(Run)).one().config == {"run": {"artifacts": "runs/r/artifacts"}}
        job = s.scalars(sa.select(Job)).one()
        assert job.payload == {"a": "checkpoints/p.json#m"} and job.result == {"checkpoint": "runs/r/y.pt"}
    engine.dispose()


def test_the_migration_makes_an_older_databases_locations_relative(url):
    engine = make_engine(url)
    upgrade(engine, "0003")  # the schema before locations were portable
    with engine.begin() as connection:
        connection.execute(sa.text(
            "INSERT INTO runs (id, name, config, status, created_at) VALUES "
            "(1, 'r', '{\"run\": {\"artifacts\": \"/old/main/runs/r/artifacts\"}}', 'done', CURRENT_TIMESTAMP)"))
        connection.execute(sa.text(
            "INSERT INTO policies (id, run_id, name, kind, checkpoint_path, meta, created_at) VALUES "
            "(1, 1, 'p', 'flat', '/old/main/checkpoints/league/sp/a.pt', "
            "'{\"side\": \"/old/main/checkpoints/league/sp/population.json#p\"}', CURRENT_TIMESTAMP), "
            "(2, 1, 'q', 'flat', '/data/elsewhere/b.pt', '{}', CURRENT_TIMESTAMP)"))
    engine.dispose()
    engine = open_database(url)  # upgrades to the newest revision
    with read_session(engine) as s:
        first, second = s.scalars(sa.select(Policy).order_by(Policy.id)).all()
        assert first.checkpoint_path == "checkpoints/league/sp/a.pt"
        assert first.meta == {"side": "checkpoints/league/sp/population.json#p"}
        assert second.checkpoint_path == "/data/elsewhere/b.pt"  # no league folder in it: left as it was
        assert s.get(Run, 1).config == {"run": {"artifacts": "runs/r/artifacts"}}
    engine.dispose()


def test_relocate_points_a_missing_checkpoint_at_its_shipped_copy(sqlite_url, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    shipped = Path("checkpoints") / "league" / "sp"
    shipped.mkdir(parents=True)
    content = b"the same bytes"
    (shipped / "x.pt").write_bytes(content)
    sha = file_sha256(shipped / "x.pt")
    os.replace(shipped / "x.pt", shipped / f"{sha}.pt")
    engine = open_database(sqlite_url)
    with write_session(engine) as s:
        run = create_run(s, "r")
        register_policy(s, run.id, "found", "flat", checkpoint_path=f"runs/r/artifacts/flat/{sha}.pt",
                        checkpoint_sha256=sha)
        register_policy(s, run.id, "gone", "flat", checkpoint_path="runs/r/artifacts/flat/other.pt",
                        checkpoint_sha256="0" * 64)
    done = relocate(engine)
    assert done["moved"] == [f"found (run 1): checkpoints/league/sp/{sha}.pt"]
    assert done["missing"] == ["gone (run 1): runs/r/artifacts/flat/other.pt"]
    with read_session(engine) as s:
        assert s.scalars(sa.select(Policy.checkpoint_path).where(Policy.name == "found")).one() == (
            f"checkpoints/league/sp/{sha}.pt")
    engine.dispose()


def test_exporting_a_member_whose_checkpoint_is_gone_is_one_error_naming_both(sqlite_url, tmp_path, monkeypatch):
    from league.running.population_files import export_population
    from league.store.registry import add_member, create_population
    from sim.errors import UserError

    monkeypatch.chdir(tmp_path)
    engine = open_database(sqlite_url)
    with write_session(engine) as s:
        run = create_run(s, "r")
        population = create_population(s, run.id, "p", "fsp")
        add_member(s, population.id, register_policy(s, run.id, "gone", "flat", checkpoint_path="runs/r/x.pt",
                                                     checkpoint_sha256="0" * 64).id)
    with pytest.raises(UserError, match=r"member 'gone' cannot be exported: checkpoint not found: runs/r/x\.pt "
                                         r"\(looked for in .*: run hcsp from the repository's root\)"):
        export_population(engine, "p", tmp_path / "out")
    engine.dispose()


def test_the_api_answers_an_absolute_location_by_its_last_part_only(sqlite_url):
    from api.app import create_app
    from tests.api.conftest import TestClient

    engine = open_database(sqlite_url)
    with write_session(engine) as s:
        run = create_run(s, "r", {"run": {"artifacts": "/srv/data/hcsp/artifacts"}})
        register_policy(s, run.id, "p", "flat", checkpoint_path="/srv/data/elsewhere/x.pt",
                        meta={"refined": [{"path": "/srv/data/skills/s.pt"}]})
    with TestClient(create_app(engine, token="")) as client:
        policy = client.get("/policies").json()["items"][0]
        run = client.get(f"/runs/{policy['run_id']}").json()
    assert policy["checkpoint_path"] == "x.pt" and policy["meta"] == {"refined": [{"path": "s.pt"}]}
    assert run["config"] == {"run": {"artifacts": "artifacts"}}
    engine.dispose()
