"""Replays: the MCAP files the league registered, listed, and downloaded by id."""

from __future__ import annotations

from pathlib import PurePath
from typing import Annotated

import sqlalchemy as sa
from fastapi import APIRouter, Query, Request
from fastapi.responses import FileResponse

from api.deps import EngineDep
from api.pagination import Cursor, Limit, fetch_page
from api.params import IdPath, RunFilter
from api.schemas import ID_MAX, Page, ReplayFrames, ReplayOut
from league.db import read_session
from league.models import Replay
from league.registry import get_row
from league.replay_files import replay_file, replay_frames

router = APIRouter(tags=["replays"])

MCAP = {
    200: {"content": {"application/octet-stream": {}}, "description": "the MCAP file"},
    404: {"description": "no such replay, or its file is not where the league recorded it"},
}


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
        replay, path = replay_file(session, replay_id, request.app.state.workdir, request.app.state.artifact_roots)
        return FileResponse(
            path,
            media_type="application/octet-stream",
            filename=PurePath(replay.path).name,
            headers={"ETag": f'"{replay.sha256}"'},
        )


@router.get("/replays/{replay_id}/frames", response_model=ReplayFrames)
def show_replay_frames(
    engine: EngineDep,
    request: Request,
    replay_id: IdPath,
    every: Annotated[int, Query(ge=1, le=100, description="keep every n-th control step")] = 1,
) -> ReplayFrames:
    """The replay's ball and drone positions per control step and its events, decoded from the
    MCAP file for the dashboard's viewer (a file that does not decode is a 422 naming it)."""
    with read_session(engine) as session:
        _, path = replay_file(session, replay_id, request.app.state.workdir, request.app.state.artifact_roots)
    return ReplayFrames(id=replay_id, **replay_frames(path, every))
