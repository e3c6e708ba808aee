"""job pace: a running job's environment steps, steps per second and estimated time left

A job's heartbeat carries, beside its fraction done (`progress`), the environment steps it has
taken (`steps`), its recent rate (`steps_per_s`) and the seconds it expects still to need
(`eta_s`), where its kind can tell them; each is empty otherwise.

Revision ID: 0006
Revises: 0005
Create Date: 2026-12-24 23:20:00
"""

import sqlalchemy as sa
from alembic import op

revision = "0006"
down_revision = "0005"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("jobs") as batch:
        batch.add_column(sa.Column("steps", sa.BigInteger(), nullable=True))
        batch.add_column(sa.Column("steps_per_s", sa.Float(), nullable=True))
        batch.add_column(sa.Column("eta_s", sa.Float(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("jobs") as batch:
        batch.drop_column("eta_s")
        batch.drop_column("steps_per_s")
        batch.drop_column("steps")
