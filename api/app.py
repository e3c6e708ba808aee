"""The FastAPI application over a league database: ``create_app(engine)``."""

from __future__ import annotations

import os
from pathlib import Path

from fastapi import FastAPI, Request
from fastapi.encoders import jsonable_encoder
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from sqlalchemy.engine import Engine
from sqlalchemy.exc import OperationalError

from api.auth import TOKEN_ENV
from api.matrices import MatrixCache
from api.metrics import Metrics, MetricsMiddleware
from api.routes import league_state, matrices, replays, service, work
from league.errors import UnknownId, UserError

DESCRIPTION = """Read the state of a league while it trains: runs, policies, populations and their
meta-strategies, the win-rate matrix (JSON and PNG), jobs, results and Nash-averaging evaluations.
Routes that queue work need `Authorization: Bearer $HCSP_API_TOKEN`; without a configured token
they are disabled. Lists are newest first and paged by `limit` and `cursor`."""


def create_app(
    engine: Engine, token: str | None = None, workdir: Path | None = None, artifacts: Path | None = None
) -> FastAPI:
    """The app serving ``engine``'s database. ``token`` guards the write routes (default:
    ``$HCSP_API_TOKEN``; empty or unset disables them). Replay files lie in their run's artifact
    directory, relative to ``workdir`` (where the league ran; default the current directory),
    unless ``artifacts`` names one directory for all of them."""
    app = FastAPI(title="hcsp league API", version="1", description=DESCRIPTION)
    app.state.engine = engine
    app.state.token = token if token is not None else os.environ.get(TOKEN_ENV) or None
    app.state.workdir = (workdir or Path.cwd()).resolve()
    app.state.artifacts = artifacts
    app.state.metrics = Metrics()
    app.state.matrices = MatrixCache(engine, app.state.metrics)
    for module in (service, league_state, matrices, work, replays):
        app.include_router(module.router)
    app.add_middleware(MetricsMiddleware, metrics=app.state.metrics)
    app.add_exception_handler(RequestValidationError, _invalid_parameters)
    app.add_exception_handler(UnknownId, _unknown_id)
    app.add_exception_handler(FileNotFoundError, _missing_file)
    app.add_exception_handler(UserError, _bad_input)
    app.add_exception_handler(OperationalError, _database_unavailable)
    return app


async def _invalid_parameters(_request: Request, exc: RequestValidationError) -> JSONResponse:
    errors = jsonable_encoder(exc.errors())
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
    return JSONResponse(
        {"message": f"the database is unavailable: {exc.orig}", "detail": str(exc.orig)}, status_code=503
    )
