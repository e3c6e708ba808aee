"""Keyset pagination: every list is newest first, and a page's cursor is the key of its last row."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Annotated, Any, TypeVar

import sqlalchemy as sa
from fastapi import Query
from pydantic import BaseModel
from sqlalchemy.orm import Session

from api.schemas import ID_MAX, Page

DEFAULT_LIMIT = 50
MAX_LIMIT = 200

R = TypeVar("R")
T = TypeVar("T")

Limit = Annotated[
    int, Query(ge=1, le=MAX_LIMIT, description=f"page size, at most {MAX_LIMIT} (more is refused with 422)")
]
Cursor = Annotated[int | None, Query(ge=0, le=ID_MAX, description="`next_cursor` of the previous page")]


def each(model: type[BaseModel]) -> Callable[[Sequence[Any]], list[Any]]:
    """``to_item`` for ``fetch_page`` when each row maps to one response model by its attributes."""
    return lambda rows: [model.model_validate(row) for row in rows]


def fetch_page(
    session: Session,
    statement: sa.Select,
    key: sa.orm.InstrumentedAttribute[int],
    limit: int,
    cursor: int | None,
    to_item: Callable[[Sequence[R]], list[T]],
) -> Page[T]:
    """Rows of ``statement`` with ``key`` below ``cursor``, ``limit`` of them, newest first.
    ``to_item`` turns the page's rows into items in one go (so it can batch look-ups)."""
    if cursor is not None:
        statement = statement.where(key < cursor)
    rows: list[Any] = list(session.scalars(statement.order_by(key.desc()).limit(limit + 1)))
    more = len(rows) > limit
    rows = rows[:limit]
    next_cursor = getattr(rows[-1], key.key) if more else None
    return Page(items=to_item(rows), limit=limit, next_cursor=next_cursor)
