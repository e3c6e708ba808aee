"""What a route needs from the app it runs in, as FastAPI dependencies."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Request
from sqlalchemy.engine import Engine

from api.matrices import MatrixCache
from api.metrics import Metrics


async def _engine(request: Request) -> Engine:
    return request.app.state.engine


async def _matrices(request: Request) -> MatrixCache:
    return request.app.state.matrices


async def _metrics(request: Request) -> Metrics:
    return request.app.state.metrics


# async so that FastAPI resolves them on the event loop instead of a thread hop each.
EngineDep = Annotated[Engine, Depends(_engine)]
MatricesDep = Annotated[MatrixCache, Depends(_matrices)]
MetricsDep = Annotated[Metrics, Depends(_metrics)]
