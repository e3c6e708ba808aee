"""portable locations: absolute file locations made relative to the repository

Every location a database holds (checkpoint paths, a run's artifact folder, the sides of an
experiment, the files in a job's payload and result, a report's path and text) that passes
through a ``checkpoints/`` or ``runs/`` folder becomes relative from that folder
(`league.store.locations.legacy`), so a database made on one machine opens on another. Locations
elsewhere are left as they are. The schema does not change.

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-20 17:20:00
"""

import sqlalchemy as sa
from alembic import op

from league.store.locations import legacy

revision = "0004"
down_revision = "0003"
branch_labels = None
depends_on = None

JSON_COLUMNS = {"config", "meta", "payload", "result"}
# (table, its key column, the columns that can hold locations)
COLUMNS = (
    ("runs", "id", ("config",)),
    ("policies", "id", ("checkpoint_path", "meta")),
    ("jobs", "id", ("payload", "result")),
    ("reports", "id", ("path", "markdown")),
)


def upgrade() -> None:
    bind = op.get_bind()
    json_value = "CAST(:{} AS JSON)" if bind.dialect.name == "postgresql" else ":{}"  # SQLite keeps JSON as text
    for table, key, columns in COLUMNS:
        # as text, whatever the column's type (JSON is text on SQLite, json on PostgreSQL)
        texts = ", ".join(f"CAST({c} AS TEXT)" for c in columns)
        rows = bind.execute(sa.text(f"SELECT {key}, {texts} FROM {table}")).all()
        for row in rows:
            changed = {c: legacy(v) for c, v in zip(columns, row[1:], strict=True) if v is not None and legacy(v) != v}
            if not changed:
                continue
            sets = ", ".join(f"{c} = " + (json_value if c in JSON_COLUMNS else ":{}").format(c) for c in changed)
            bind.execute(sa.text(f"UPDATE {table} SET {sets} WHERE {key} = :key"), {**changed, "key": row[0]})


def downgrade() -> None:
    """Nothing to undo: a relative location is read from the repository's root."""
