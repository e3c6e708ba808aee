"""The service itself: health, Prometheus metrics, and the dashboard page with its two assets."""

from __future__ import annotations

from importlib.resources import files

import anyio
import sqlalchemy as sa
from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse, Response
from sqlalchemy.engine import Engine
from sqlalchemy.exc import SQLAlchemyError

from api.deps import MetricsDep
from api.health import database_unavailable
from api.metrics import CONTENT_TYPE, Gauges
from api.schemas import Health
from league.store.db import head_version, read_session
from league.store.models import JOB_STATES, Job, MatchResult, Policy, Population, Run

router = APIRouter()

# The dashboard's files, by fixed name: no route turns a client's path into a file path.
STATIC = files("api") / "static"
ASSETS = {
    "index.html": "text/html; charset=utf-8",
    "app.js": "text/javascript; charset=utf-8",
    "pages.js": "text/javascript; charset=utf-8",
    "style.css": "text/css; charset=utf-8",
    "favicon.svg": "image/svg+xml",
}


@router.get(
    "/health", response_model=Health, responses={503: {"description": "the database is unreachable"}}, tags=["service"]
)
async def health(request: Request) -> Health | JSONResponse:
    """Whether the database answers, and the schema version it is at (not where the database is:
    that is the operator's, and the console of `hcsp api` shows it). A check of the last half
    second stands, so a busy server answers at once."""
    checks = request.app.state.database_check
    fresh, version = checks.recent()
    if not fresh:
        try:
            version = await anyio.to_thread.run_sync(checks.check)
        except SQLAlchemyError as exc:
            return JSONResponse({"status": "unavailable", **database_unavailable(exc)}, status_code=503)
    return Health(status="ok", schema_version=version, schema_head=head_version())


@router.get("/metrics", response_class=Response, responses={200: {"content": {CONTENT_TYPE: {}}}}, tags=["service"])
def metrics(registry: MetricsDep) -> Response:
    """Prometheus text: request counts and latencies per route, and gauges of the league's state."""
    return Response(registry.render(), media_type=CONTENT_TYPE)


def league_gauges(engine: Engine) -> Gauges:
    """The league's state for /metrics, read at each scrape."""
    with read_session(engine) as session:

        def count(model) -> int:
            return session.scalar(sa.select(sa.func.count()).select_from(model))

        by_state = dict(session.execute(sa.select(Job.state, sa.func.count()).group_by(Job.state)).all())
        episodes = session.scalar(sa.select(sa.func.coalesce(sa.func.sum(MatchResult.episodes), 0)))
        return {
            "hcsp_runs": ("Runs in the database.", [({}, count(Run))]),
            "hcsp_policies": ("Policies registered.", [({}, count(Policy))]),
            "hcsp_populations": ("Populations.", [({}, count(Population))]),
            "hcsp_match_results": ("Match results recorded.", [({}, count(MatchResult))]),
            "hcsp_match_episodes": ("Episodes over all recorded match results.", [({}, episodes)]),
            "hcsp_jobs": ("Jobs by state.", [({"state": s}, by_state.get(s, 0)) for s in JOB_STATES]),
        }


def _asset(name: str) -> Response:
    return Response((STATIC / name).read_bytes(), media_type=ASSETS[name], headers={"Cache-Control": "no-cache"})


@router.get("/", include_in_schema=False)
def dashboard() -> Response:
    return _asset("index.html")


@router.get("/static/app.js", include_in_schema=False)
def dashboard_script() -> Response:
    return _asset("app.js")


@router.get("/static/pages.js", include_in_schema=False)
def dashboard_pages() -> Response:
    return _asset("pages.js")


@router.get("/static/style.css", include_in_schema=False)
def dashboard_style() -> Response:
    return _asset("style.css")


@router.get("/static/favicon.svg", include_in_schema=False)
@router.get("/favicon.ico", include_in_schema=False)  # what a browser asks for when a page names none
def dashboard_icon() -> Response:
    return _asset("favicon.svg")
