"""`hcsp league relocate`: point each policy whose checkpoint file is missing at a file with the
same content found under the search folders. Checkpoints are content-addressed (their file name
is their sha256, `workers.checkpoint.store_file`), and an exported population copies its members
as `<sha256>.pt`: so a database whose runs' artifact folders were not shipped finds its members in
the populations that were (`checkpoints/`)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import sqlalchemy as sa

from league.store.db import with_retry, write_session
from league.store.locations import stored
from league.store.models import Policy
from workers.checkpoint import file_sha256

DEFAULT_SEARCH = ("checkpoints",)


def by_sha256(roots: Sequence[str | Path]) -> dict[str, Path]:
    """Every ``<sha256>.pt`` file under ``roots`` whose content has that sha256, by sha256."""
    found: dict[str, Path] = {}
    for root in roots:
        for path in sorted(Path(root).rglob("*.pt")):
            if len(path.stem) == 64 and path.stem not in found and file_sha256(path) == path.stem:
                found[path.stem] = path
    return found


def relocate(engine: sa.Engine, roots: Sequence[str | Path] = DEFAULT_SEARCH) -> dict[str, list[str]]:
    """Repoints the policies whose checkpoint is missing; returns the names moved and those still
    missing (no file with their content under ``roots``)."""
    files = by_sha256(roots)
    moved: list[str] = []
    missing: list[str] = []

    def attempt() -> None:
        moved.clear()
        missing.clear()
        with write_session(engine) as s:
            for policy in s.scalars(sa.select(Policy).where(Policy.checkpoint_path.is_not(None)).order_by(Policy.id)):
                if Path(policy.checkpoint_path).is_file():
                    continue
                found = files.get(policy.checkpoint_sha256 or "")
                if found is None:
                    missing.append(f"{policy.name} (run {policy.run_id}): {policy.checkpoint_path}")
                    continue
                policy.checkpoint_path = stored(str(found.resolve()))
                moved.append(f"{policy.name} (run {policy.run_id}): {policy.checkpoint_path}")

    with_retry(attempt)
    return {"moved": moved, "missing": missing}
