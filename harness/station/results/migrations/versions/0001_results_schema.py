"""The results schema: attempt, attempt_axis, attempt_check.

Revision ID: 0001
Revises:
Create Date: 2026-12-18
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0001"
down_revision = None
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "attempt",
        sa.Column("id", sa.Integer(), primary_key=True, autoincrement=True),
        sa.Column("unit", sa.String(64), nullable=False),
        sa.Column("attempt", sa.Integer(), nullable=False),
        sa.Column("resumed", sa.Integer(), nullable=False),
        sa.Column("lot", sa.String(64), nullable=False),
        sa.Column("product", sa.Text(), nullable=False),
        sa.Column("spec_sha256", sa.String(64), nullable=False),
        sa.Column("station_id", sa.String(64), nullable=False),
        sa.Column("simulated", sa.Boolean(), nullable=False),
        sa.Column("key_id", sa.String(128), nullable=False),
        sa.Column("operator", sa.Text(), nullable=False),
        sa.Column("started_utc_ms", sa.BigInteger(), nullable=True),
        sa.Column("finished_utc_ms", sa.BigInteger(), nullable=True),
        sa.Column("verdict", sa.String(16), nullable=False),
        sa.Column("reason", sa.Text(), nullable=False),
        sa.Column("station_time_s", sa.Float(), nullable=True),
        sa.Column("retries", sa.Integer(), nullable=True),
        sa.Column("passport_sha256", sa.String(64), nullable=False, unique=True),
        sa.Column("passport_path", sa.Text(), nullable=False),
        sa.Column("limits_json", sa.Text(), nullable=False),
        sa.Column("passport_json", sa.Text(), nullable=False),
        sa.Column("ingested_utc_ms", sa.BigInteger(), nullable=False),
    )
    op.create_index("ix_attempt_unit", "attempt", ["unit", "attempt"])
    op.create_index("ix_attempt_lot", "attempt", ["lot"])
    op.create_index("ix_attempt_product_station", "attempt", ["product", "station_id"])
    op.create_index("ix_attempt_started", "attempt", ["started_utc_ms"])
    op.create_table(
        "attempt_axis",
        sa.Column("id", sa.Integer(), primary_key=True, autoincrement=True),
        sa.Column("attempt_id", sa.Integer(),
                  sa.ForeignKey("attempt.id", ondelete="CASCADE"), nullable=False),
        sa.Column("axis", sa.String(32), nullable=False),
        *(sa.Column(name, sa.Float(), nullable=True) for name in (
            "bias_mps2", "bias_mps2_u", "scale_error_ppm", "scale_error_ppm_u",
            "misalignment_deg", "misalignment_deg_u", "residual_rms_mps2", "table_zero_deg",
            "direction_x", "direction_y", "direction_z", "direction_error_deg",
            "direction_u_deg")),
        sa.UniqueConstraint("attempt_id", "axis", name="uq_attempt_axis"),
    )
    op.create_table(
        "attempt_check",
        sa.Column("id", sa.Integer(), primary_key=True, autoincrement=True),
        sa.Column("attempt_id", sa.Integer(),
                  sa.ForeignKey("attempt.id", ondelete="CASCADE"), nullable=False),
        sa.Column("seq", sa.Integer(), nullable=False),
        sa.Column("axis", sa.String(32), nullable=True),
        sa.Column("name", sa.String(128), nullable=False),
        sa.Column("value", sa.Float(), nullable=True),
        sa.Column("limit", sa.Float(), nullable=True),
        sa.Column("verdict", sa.String(16), nullable=False),
        sa.UniqueConstraint("attempt_id", "seq", name="uq_attempt_check"),
    )
    op.create_index("ix_attempt_check_attempt", "attempt_check", ["attempt_id"])


def downgrade() -> None:
    op.drop_table("attempt_check")
    op.drop_table("attempt_axis")
    op.drop_table("attempt")
