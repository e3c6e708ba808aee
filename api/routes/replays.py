"""Replays: the MCAP files the league registered, listed, downloaded by id, and decoded for the
dashboard's viewer. Each reason a replay cannot be shown is its own answer with a one-line
message that names the replay and its file (never the file's absolute path): an unknown id or a
missing file (404), a file outside the directories served (404), a file that changed since the
league recorded it or does not decode (422)."""

from __future__ import annotations

import hashlib
from pathlib import Path, PurePath
from typing import Annotated

import sqlalchemy as sa
from fastapi import APIRouter, Query, Request
from fastapi.responses import FileResponse
from google.protobuf.message import DecodeError
from zstandard import ZstdError

from api.deps import EngineDep
from api.pagination import Cursor, Limit, fetch_page
from api.params import IdPath, RunFilter
from api.schemas import ID_MAX, Page, ReplayFrames, ReplayOut
from league.store.db import read_session
from league.store.errors import UserError
from league.store.models import Replay
from league.store.registry import get_row
from league.store.replay_files import replay_file, replay_frames

router = APIRouter(tags=["replays"])

MCAP = {
    200: {"content": {"application/octet-stream": {}}, "description": "the MCAP file"},
    404: {"description": "no such replay, or its file is not where the league recorded it"},
}
FRAMES = {
    404: {"description": "no such replay, its file is missing, or it lies outside the directories served"},
    422: {"description": "the file changed since the league recorded it, or it does not decode"},
}
# What decoding a damaged MCAP file raises beside the reader's own UserError: a seek past a
# truncated end (OSError), a corrupt message (protobuf), a corrupt chunk (zstd), a length field
# too large for an index (OverflowError) or for one read's buffer (MemoryError: the allocation
# failed, nothing was held). A file that changed after it was recorded never gets this far.
UNREADABLE = (UserError, OSError, DecodeError, ZstdError, OverflowError, MemoryError)
DETAIL_CHARS = 200


def _out(replay: Replay) -> ReplayOut:
    return ReplayOut(
        id=replay.id,
        run_id=replay.run_id,
        job_id=replay.job_id,
        name=PurePath(replay.path).name,
        sha256=replay.sha256,
        size_bytes=replay.size_bytes,
        episodes=replay.episodes,
        duration_s=replay.duration_s,
        meta=replay.meta,
        created_at=replay.created_at,
        download_url=f"/replays/{replay.id}/file",
    )


@router.get("/replays", response_model=Page[ReplayOut])
def list_replays(
    engine: EngineDep,
    limit: Limit = 50,
    cursor: Cursor = None,
    run_id: RunFilter = None,
    job_id: Annotated[int | None, Query(ge=1, le=ID_MAX, description="only this job's")] = None,
) -> Page[ReplayOut]:
    statement = sa.select(Replay)
    if run_id is not None:
        statement = statement.where(Replay.run_id == run_id)
    if job_id is not None:
        statement = statement.where(Replay.job_id == job_id)
    with read_session(engine) as session:
        return fetch_page(session, statement, Replay.id, limit, cursor, lambda rows: [_out(r) for r in rows])


@router.get("/replays/{replay_id}", response_model=ReplayOut)
def show_replay(engine: EngineDep, replay_id: IdPath) -> ReplayOut:
    with read_session(engine) as session:
        return _out(get_row(session, Replay, replay_id, "replay"))


@router.get("/replays/{replay_id}/file", response_class=FileResponse, responses=MCAP)
def download_replay(engine: EngineDep, request: Request, replay_id: IdPath) -> FileResponse:
    """The file by the replay's id; its sha256 (as recorded) is the ETag."""
    with read_session(engine) as session:
        replay, path = replay_file(session, replay_id, request.app.state.workdir, request.app.state.artifact_roots,
                                   request.app.state.database_dir)
        return FileResponse(
            path,
            media_type="application/octet-stream",
            filename=PurePath(replay.path).name,
            headers={"ETag": f'"{replay.sha256}"'},
        )


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _decoded(replay: Replay, path: Path, every: int) -> dict:
    """The file's frames, once its content is the one the league recorded and it decodes; every
    other case is a ``UserError`` (a 422) naming the replay, the file's name and what failed."""
    name = f"replay {replay.id}'s file {path.name}"
    try:
        found = _sha256(path)
        if found != replay.sha256:
            raise UserError(f"{name} changed since the league recorded it (sha256 {found[:12]}…, recorded "
                            f"{replay.sha256[:12]}…): it was truncated, corrupted or replaced")
        return replay_frames(path, every)
    except FileNotFoundError:
        raise FileNotFoundError(f"replay {replay.id}'s file is missing from its artifact directory") from None
    except UserError as exc:
        if exc.__context__ is None:  # the check above, or a reader's message with nothing under it
            raise UserError(str(exc).replace(str(path), path.name)) from None
        failure = exc.__context__  # the reader's UserError is raised from None over the decode error
    except UNREADABLE as exc:
        failure = exc
    detail = " ".join(str(failure).replace(str(path), path.name).split())[:DETAIL_CHARS]
    raise UserError(f"{name} is not a readable hcsp MCAP replay (truncated or corrupted): "
                    f"{type(failure).__name__}: {detail}") from None


@router.get("/replays/{replay_id}/frames", response_model=ReplayFrames, responses=FRAMES)
def show_replay_frames(
    engine: EngineDep,
    request: Request,
    replay_id: IdPath,
    every: Annotated[int, Query(ge=1, le=100, description="keep every n-th control step")] = 1,
) -> ReplayFrames:
    """The replay's ball and drone positions per control step and its events, decoded from the
    MCAP file for the dashboard's viewer. A file that changed since the league recorded it (its
    sha256), or that does not decode, is a 422 naming it."""
    with read_session(engine) as session:
        replay, path = replay_file(session, replay_id, request.app.state.workdir, request.app.state.artifact_roots,
                                   request.app.state.database_dir)
    return ReplayFrames(id=replay_id, **_decoded(replay, path, every))
