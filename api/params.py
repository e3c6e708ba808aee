"""Path and query parameters that several routes share, with the bounds that keep them valid
for the database (ids are 32-bit on PostgreSQL; names are short identifiers)."""

from __future__ import annotations

from typing import Annotated

from fastapi import Path, Query

from api.schemas import ID_MAX

NAME_PATTERN = r"^[A-Za-z0-9_.:-]{1,64}$"

IdPath = Annotated[int, Path(ge=1, le=ID_MAX)]
RunFilter = Annotated[int | None, Query(ge=1, le=ID_MAX, description="only this run's")]
NameFilter = Annotated[str | None, Query(pattern=NAME_PATTERN, description="an exact name")]
