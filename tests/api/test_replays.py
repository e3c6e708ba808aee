"""Replays: listed from the league's table, downloaded by id from the run's artifact directory,
and only from inside the artifact roots the API was started with: never from anywhere a recorded
path, a run's stored config (or a client) would lead outside them."""

from __future__ import annotations

import hashlib
from collections.abc import Iterator
from pathlib import Path

import pytest

from api.app import create_app
from league.db import write_session
from league.models import Replay
from league.registry import create_run
from league.replays import register_replay
from tests.api.conftest import TestClient

MCAP_BYTES = b"\x89MCAP0\r\n" + bytes(range(256)) * 4


@pytest.fixture
def workdir(tmp_path) -> Path:
    return tmp_path / "league-workdir"


@pytest.fixture
def replay_ids(engine, league, workdir, tmp_path) -> dict[str, int]:
    """One replay in the seeded run's default artifact directory, one in a run whose config
    names an absolute one, one whose file went missing, and one recorded with an escaping path."""
    default_dir = workdir / "runs" / "hcsp-demo" / "artifacts"
    (default_dir / "replays").mkdir(parents=True)
    (default_dir / "replays" / "ep-0.mcap").write_bytes(MCAP_BYTES)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (elsewhere / "ep-1.mcap").write_bytes(MCAP_BYTES[::-1])
    (tmp_path / "secret.txt").write_text("not a replay")
    with write_session(engine) as session:
        other_run = create_run(session, "other", {"run": {"name": "other", "artifacts": str(elsewhere)}}).id
    ids = {
        "default": register_replay(
            engine,
            default_dir / "replays" / "ep-0.mcap",
            default_dir,
            metadata={"seed": "3"},
            duration_s=12.5,
            run_id=league.run_id,
            job_id=league.running_job,
        ),
        "configured": register_replay(
            engine, elsewhere / "ep-1.mcap", elsewhere, metadata={}, duration_s=3.0, run_id=other_run
        ),
    }
    (default_dir / "replays" / "gone.mcap").write_bytes(b"soon gone")
    ids["missing"] = register_replay(
        engine, default_dir / "replays" / "gone.mcap", default_dir, metadata={}, duration_s=1.0, run_id=league.run_id
    )
    (default_dir / "replays" / "gone.mcap").unlink()
    with write_session(engine) as session:
        escaping = Replay(
            run_id=league.run_id,
            path="../../../../secret.txt",
            sha256="0" * 64,
            size_bytes=12,
            episodes=1,
            duration_s=1.0,
        )
        session.add(escaping)
        session.flush()
        ids["escaping"] = escaping.id
    return ids


@pytest.fixture
def replay_client(engine, workdir, tmp_path) -> Iterator[TestClient]:
    """Serving the default root (the runs folder where the league ran) and the other run's folder."""
    roots = [workdir / "runs", tmp_path / "elsewhere"]
    with TestClient(create_app(engine, token="", workdir=workdir, artifact_roots=roots)) as client:
        yield client


def test_replays_are_listed_newest_first_with_their_records(replay_client, replay_ids, league):
    items = replay_client.get("/replays").json()["items"]
    assert [r["id"] for r in items] == sorted(replay_ids.values(), reverse=True)
    first = replay_client.get(f"/replays/{replay_ids['default']}").json()
    assert (first["name"], first["size_bytes"], first["duration_s"], first["meta"]) == (
        "ep-0.mcap",
        len(MCAP_BYTES),
        12.5,
        {"seed": "3"},
    )
    assert first["sha256"] == hashlib.sha256(MCAP_BYTES).hexdigest()
    by_job = replay_client.get("/replays", params={"job_id": league.running_job}).json()["items"]
    assert [r["id"] for r in by_job] == [replay_ids["default"]]


@pytest.mark.parametrize(("which", "content"), [("default", MCAP_BYTES), ("configured", MCAP_BYTES[::-1])])
def test_a_replay_downloads_by_id_from_its_runs_artifact_directory(replay_client, replay_ids, which, content):
    listed = replay_client.get(f"/replays/{replay_ids[which]}").json()
    response = replay_client.get(listed["download_url"])
    assert response.status_code == 200 and response.content == content
    assert response.headers["etag"] == f'"{hashlib.sha256(content).hexdigest()}"'
    assert listed["name"] in response.headers["content-disposition"]


@pytest.mark.parametrize(("which", "reason"), [("missing", "missing"), ("escaping", "leaves its artifact directory")])
def test_a_file_that_is_not_where_it_should_be_is_404(replay_client, replay_ids, which, reason):
    response = replay_client.get(f"/replays/{replay_ids[which]}/file")
    assert response.status_code == 404
    assert reason in response.json()["detail"] and str(replay_ids[which]) in response.json()["detail"]
    assert "not a replay" not in response.text


def test_an_unknown_replay_is_404_naming_it(replay_client, replay_ids):
    for path in ("/replays/9999", "/replays/9999/file"):
        response = replay_client.get(path)
        assert response.status_code == 404 and "9999" in response.json()["detail"]


def test_a_replay_of_no_run_is_looked_for_in_the_artifact_roots(engine, league, tmp_path):
    (tmp_path / "loose.mcap").write_bytes(MCAP_BYTES)
    replay_id = register_replay(engine, tmp_path / "loose.mcap", tmp_path, metadata={}, duration_s=1.0)
    with TestClient(create_app(engine, token="", workdir=tmp_path / "empty")) as client:
        assert client.get(f"/replays/{replay_id}/file").status_code == 404
    with TestClient(create_app(engine, token="", artifact_roots=[tmp_path / "empty", tmp_path])) as client:
        assert client.get(f"/replays/{replay_id}/file").content == MCAP_BYTES


def test_the_default_root_is_the_runs_folder_where_the_api_runs(engine, league, workdir, replay_ids):
    with TestClient(create_app(engine, token="", workdir=workdir)) as client:
        assert client.get(f"/replays/{replay_ids['default']}/file").content == MCAP_BYTES
        outside = client.get(f"/replays/{replay_ids['configured']}/file")  # its run's folder is elsewhere
        assert outside.status_code == 404 and "outside" in outside.json()["detail"]


def _replay_of_a_run(engine, config, path: str) -> int:
    with write_session(engine) as session:
        run = create_run(session, f"run-{len(path)}-{abs(hash(str(config))) % 10**6}", config)
        replay = Replay(run_id=run.id, path=path, sha256="0" * 64, size_bytes=1, episodes=1, duration_s=1.0)
        session.add(replay)
        session.flush()
        return replay.id


@pytest.mark.parametrize(
    ("config", "path", "reason"),
    [
        ({"run": {"artifacts": "/etc"}}, "passwd", "outside"),
        ({"run": {"artifacts": "/"}}, "etc/passwd", "outside"),
        ({}, "../../../../../../etc/passwd", "leaves its artifact directory"),
        ({}, "pass\x00wd", "not a file name"),
        ({"run": {"artifacts": "/et\x00c"}}, "passwd", "not a file name"),
        ({"run": {"artifacts": 5}}, "passwd", "not a directory name"),
    ],
)
def test_a_stored_config_or_path_cannot_lead_outside_the_roots(replay_client, engine, league, config, path, reason):
    if "\x00" in f"{config}{path}" and engine.dialect.name == "postgresql":
        pytest.skip("PostgreSQL's text holds no NUL byte: only a SQLite database can store one")
    replay_id = _replay_of_a_run(engine, config, path)
    response = replay_client.get(f"/replays/{replay_id}/file")
    assert response.status_code == 404
    assert reason in response.json()["detail"] and str(replay_id) in response.json()["detail"]
    assert "root:" not in response.text


def test_a_link_inside_a_root_to_a_file_outside_is_refused(replay_client, engine, league, workdir, tmp_path):
    replays = workdir / "runs" / "hcsp-demo" / "artifacts" / "replays"
    replays.mkdir(parents=True, exist_ok=True)
    (replays / "linked.mcap").symlink_to(tmp_path / "secret.txt")
    (tmp_path / "secret.txt").write_text("not a replay")
    replay_id = _replay_of_a_run(engine, {"run": {"artifacts": str(replays.parent)}}, "replays/linked.mcap")
    response = replay_client.get(f"/replays/{replay_id}/file")
    assert response.status_code == 404 and "not a replay" not in response.text


def test_frames_of_a_file_that_is_not_an_mcap_replay_are_refused_naming_it(replay_client, replay_ids):
    response = replay_client.get(f"/replays/{replay_ids['default']}/frames")
    assert response.status_code == 422
    assert "ep-0.mcap is not a readable hcsp MCAP replay" in response.json()["message"]
    assert replay_client.get(f"/replays/{replay_ids['missing']}/frames").status_code == 404
    assert replay_client.get(f"/replays/{replay_ids['default']}/frames?every=0").status_code == 422
