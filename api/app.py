"""The FastAPI application over a league database: ``create_app(engine)``."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

from fastapi import FastAPI, Request
from fastapi.encoders import jsonable_encoder
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from sqlalchemy.engine import Engine
from sqlalchemy.exc import OperationalError

from api.auth import TOKEN_ENV
from api.body_limit import DEFAULT_MAX_BODY_BYTES, BodyLimitMiddleware, BodyTooLarge, BodyTooSlow, body_too_large
from api.browser_safety import AllowedHostsMiddleware, SecurityHeadersMiddleware
from api.health import DatabaseCheck, database_unavailable
from api.matrices import MatrixCache
from api.metrics import Metrics, MetricsMiddleware
from api.routes import docs, league_state, matrices, replays, reports, service, work
from league.store.errors import UnknownId, UserError
from league.store.replay_files import RUNS_FOLDER

DESCRIPTION = """Read the state of a league while it trains: runs, policies, populations and their
meta-strategies, the win-rate matrix (JSON and PNG), jobs, results and Nash-averaging evaluations.
Routes that queue work need `Authorization: Bearer $HCSP_API_TOKEN`; without a configured token
they are disabled (403). Lists are newest first and paged by `limit` and `cursor`. Request bodies
are capped (413 past the cap)."""


def create_app(
    engine: Engine,
    token: str | None = None,
    workdir: Path | None = None,
    artifact_roots: Sequence[Path] | None = None,
    max_body_bytes: int = DEFAULT_MAX_BODY_BYTES,
    allowed_hosts: Sequence[str] | None = None,
    database_dir: Path | None = None,
) -> FastAPI:
    """The app serving ``engine``'s database. ``token`` guards the write routes (default:
    ``$HCSP_API_TOKEN``; empty or unset disables them). Replay files lie in their run's artifact
    directory, relative to ``workdir`` (where the league ran; default the current directory), and
    are served only from inside ``artifact_roots`` (default: the runs folder in ``workdir``); a
    run's artifact folder named relative is looked for from ``workdir``, then from ``database_dir``
    (a SQLite file's folder), and served from inside either.
    Request bodies over
    ``max_body_bytes`` are refused; with ``allowed_hosts``, so is a Host header naming another."""
    app = FastAPI(title="hcsp league API", version="1", description=DESCRIPTION, docs_url=None, redoc_url=None)
    app.state.engine = engine
    app.state.token = token if token is not None else os.environ.get(TOKEN_ENV) or None
    app.state.workdir = (workdir or Path.cwd()).resolve()
    app.state.database_dir = database_dir
    app.state.artifact_roots = [
        (app.state.workdir / root).resolve() for root in (artifact_roots or [Path(RUNS_FOLDER)])
    ]
    app.state.metrics = Metrics()
    app.state.metrics.add_gauges(lambda: service.league_gauges(engine))
    app.state.matrices = MatrixCache(engine, app.state.metrics)
    app.state.database_check = DatabaseCheck(engine)
    for module in (service, league_state, matrices, work, replays, reports):
        app.include_router(module.router)
    app.include_router(work.writes)
    app.include_router(docs.router)
    app.mount(docs.ASSETS_URL, docs.assets(), name="docs-assets")
    # add_middleware wraps what is there: the last added sees a request first.
    app.add_middleware(BodyLimitMiddleware, max_bytes=max_body_bytes)
    if allowed_hosts is not None:
        app.add_middleware(AllowedHostsMiddleware, hosts=allowed_hosts)
    app.add_middleware(SecurityHeadersMiddleware)
    app.add_middleware(MetricsMiddleware, metrics=app.state.metrics)
    app.add_exception_handler(BodyTooLarge, body_too_large)
    app.add_exception_handler(BodyTooSlow, body_too_large)
    app.add_exception_handler(RequestValidationError, _invalid_parameters)
    app.add_exception_handler(UnknownId, _unknown_id)
    app.add_exception_handler(FileNotFoundError, _missing_file)
    app.add_exception_handler(UserError, _bad_input)
    app.add_exception_handler(OperationalError, _database_unavailable)
    return app


async def _invalid_parameters(_request: Request, exc: RequestValidationError) -> JSONResponse:
    # Never the input itself: it can be as large as the body cap, and it is the client's own.
    errors = jsonable_encoder([{k: v for k, v in e.items() if k != "input"} for e in exc.errors()])
    named = "; ".join(f"{'.'.join(str(p) for p in e['loc'][1:]) or e['loc'][0]}: {e['msg']}" for e in errors)
    return JSONResponse({"message": f"invalid parameters: {named}", "detail": errors}, status_code=422)


async def _unknown_id(_request: Request, exc: UnknownId) -> JSONResponse:
    return JSONResponse({"message": str(exc), "detail": str(exc), "ids": exc.ids}, status_code=404)


async def _missing_file(_request: Request, exc: FileNotFoundError) -> JSONResponse:
    return JSONResponse({"message": str(exc), "detail": str(exc)}, status_code=404)


async def _bad_input(_request: Request, exc: UserError) -> JSONResponse:
    detail = [{"loc": [], "msg": str(exc), "type": "value_error"}]  # shaped as validation errors are
    return JSONResponse({"message": str(exc), "detail": detail}, status_code=422)


async def _database_unavailable(_request: Request, exc: OperationalError) -> JSONResponse:
    return JSONResponse(database_unavailable(exc), status_code=503)
