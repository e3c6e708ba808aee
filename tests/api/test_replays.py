"""Replays: listed from the league's table, downloaded by id from the run's artifact directory,
and only from inside the artifact roots the API was started with: never from anywhere a recorded
path, a run's stored config (or a client) would lead outside them. Decoded for the viewer, a
file that is truncated, bit-flipped or changed since it was recorded is a 422 naming it."""

from __future__ import annotations

import hashlib
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from api.app import create_app
from league.running.replays import register_replay
from league.store.db import write_session
from league.store.models import Replay
from league.store.registry import create_run
from tests.api.conftest import TestClient
from tests.api.seed import record_point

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


@pytest.fixture(scope="module")
def point_mcap(tmp_path_factory) -> bytes:
    """The bytes of one real point recorded as MCAP (hovering drones until the ball lands)."""
    return record_point(tmp_path_factory.mktemp("point"))[0]


def _served_replay(engine, league, workdir: Path, name: str, content: bytes) -> int:
    """``content`` as a registered replay of the seeded run, in its artifact directory under the
    served root (registered as it is: its sha256 is the recorded one)."""
    artifacts = workdir / "runs" / "hcsp-demo" / "artifacts"
    (artifacts / "replays").mkdir(parents=True, exist_ok=True)
    path = artifacts / "replays" / name
    path.write_bytes(content)
    return register_replay(engine, path, artifacts, metadata={}, duration_s=1.0, run_id=league.run_id)


def _refusal(response, replay_id: int, name: str, workdir: Path) -> str:
    message = response.json()["message"]
    assert f"replay {replay_id}'s file {name} " in message and "\n" not in message
    assert str(workdir) not in response.text and "/runs/" not in response.text  # no path, only the name
    return message


def test_the_frames_of_a_whole_recording_decode(replay_client, engine, league, workdir, point_mcap):
    replay_id = _served_replay(engine, league, workdir, "whole.mcap", point_mcap)
    frames = replay_client.get(f"/replays/{replay_id}/frames").json()
    assert len(frames["times_s"]) > 10 and len(frames["positions"][0]) == 7


@pytest.mark.parametrize("kept", [0.999, 0.75, 0.5, 0.1, 0.01])
def test_a_truncated_replay_is_a_422_naming_it(replay_client, engine, league, workdir, point_mcap, kept):
    name = f"truncated-{kept}.mcap"
    replay_id = _served_replay(engine, league, workdir, name, point_mcap[: int(len(point_mcap) * kept)])
    response = replay_client.get(f"/replays/{replay_id}/frames")
    assert response.status_code == 422
    assert "is not a readable hcsp MCAP replay (truncated or corrupted)" in _refusal(response, replay_id, name, workdir)


@pytest.mark.parametrize("where", [0.02, 0.3, 0.6, 0.9])
def test_a_replay_that_changed_since_it_was_recorded_is_a_422(replay_client, engine, league, workdir, point_mcap,
                                                              where):
    replay_id = _served_replay(engine, league, workdir, "flipped.mcap", point_mcap)
    path = workdir / "runs" / "hcsp-demo" / "artifacts" / "replays" / "flipped.mcap"
    flipped = bytearray(point_mcap)
    flipped[int(len(flipped) * where)] ^= 0x10
    path.write_bytes(bytes(flipped))
    response = replay_client.get(f"/replays/{replay_id}/frames")
    assert response.status_code == 422
    assert "changed since the league recorded it" in _refusal(response, replay_id, "flipped.mcap", workdir)


def test_a_bit_flipped_recording_is_a_422_or_decodes_never_a_500(replay_client, engine, league, workdir, point_mcap):
    """Files damaged before they were registered (their sha256 is the recorded one): each one
    decodes or is a 422; one that raised (OSError, protobuf, zstd, OverflowError) would be a 500."""
    rng = np.random.default_rng(0)
    statuses, failures = [], set()
    for k, offset in enumerate(rng.integers(0, len(point_mcap), 120)):
        flipped = bytearray(point_mcap)
        flipped[offset] ^= 1 << int(rng.integers(8))
        replay_id = _served_replay(engine, league, workdir, f"flip-{k}.mcap", bytes(flipped))
        response = replay_client.get(f"/replays/{replay_id}/frames")
        statuses.append(response.status_code)
        if response.status_code == 422:
            message = _refusal(response, replay_id, f"flip-{k}.mcap", workdir)
            failures.add(message.split("(truncated or corrupted): ")[1].split(":")[0])
    assert set(statuses) <= {200, 422} and statuses.count(422) >= 10
    assert len(failures) >= 2, failures  # several kinds of decode failure were met


def test_frames_say_which_replay_is_missing_or_outside(replay_client, replay_ids, engine, league):
    missing = replay_client.get(f"/replays/{replay_ids['missing']}/frames")
    assert missing.status_code == 404
    assert missing.json()["message"] == (f"replay {replay_ids['missing']}'s file is missing from its artifact "
                                         "directory (looked for from the folder hcsp api runs in and from the "
                                         "database's folder)")
    outside = _replay_of_a_run(engine, {"run": {"artifacts": "/etc"}}, "passwd")
    refused = replay_client.get(f"/replays/{outside}/frames")
    assert refused.status_code == 404
    assert refused.json()["message"] == (f"replay {outside}'s file lies outside the directories this API serves; "
                                         "serve its run's artifact folder with hcsp api --artifacts DIR")
    climbing = _replay_of_a_run(engine, {"run": {"artifacts": "../../../etc"}}, "group")  # relative, leaving
    assert "outside the directories" in replay_client.get(f"/replays/{climbing}/frames").json()["message"]


def test_a_copied_database_beside_its_copied_folders_plays_its_replays(engine, league, workdir, tmp_path):
    """A run's artifact folder recorded relative is found from the database file's folder when the
    API runs elsewhere (a database and its folders copied together), with no --artifacts."""
    replay_id = _replay_of_a_run(engine, {"run": {"artifacts": "checkpoints/league/training/r"}}, "job1/point.mcap")
    with TestClient(create_app(engine, token="", workdir=workdir)) as client:  # not found from where it runs
        assert "missing from its artifact directory" in client.get(f"/replays/{replay_id}/file").json()["message"]
    # the whole tree copied, and the database's own folder copied (results.db beside training/)
    for copied, layout in [(tmp_path / "tree", "checkpoints/league/training/r"), (tmp_path / "folder", "training/r")]:
        (copied / layout / "job1").mkdir(parents=True)
        (copied / layout / "job1/point.mcap").write_bytes(f"mcap bytes in {layout}".encode())
        with TestClient(create_app(engine, token="", workdir=workdir, database_dir=copied)) as client:
            got = client.get(f"/replays/{replay_id}/file")
            assert got.status_code == 200 and got.content == f"mcap bytes in {layout}".encode()
