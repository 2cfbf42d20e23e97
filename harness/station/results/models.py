"""The results database's schema (SQLAlchemy 2 declarative models).

One ``attempt`` row per sealed passport (its seal's SHA-256 is UNIQUE: an ingest that meets it
again does nothing), one ``attempt_axis`` row per axis with the passport's number names and
their ``_u`` standard uncertainties (SI units in the names), and one ``attempt_check`` row per
acceptance check. The migrations in ``migrations/`` create exactly this schema (the tests
compare them).
"""

from __future__ import annotations

from sqlalchemy import (
    BigInteger,
    Boolean,
    Float,
    ForeignKey,
    Index,
    Integer,
    String,
    Text,
    UniqueConstraint,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, relationship


class Base(DeclarativeBase):
    """Declarative base of the results schema."""


class Attempt(Base):
    """One sealed passport of one attempt of a unit (a retest is a new row, never an update)."""

    __tablename__ = "attempt"

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    unit: Mapped[str] = mapped_column(String(64), nullable=False)
    attempt: Mapped[int] = mapped_column(Integer, nullable=False)
    #: how many times ``--resume`` continued the attempt before this passport
    resumed: Mapped[int] = mapped_column(Integer, nullable=False)
    lot: Mapped[str] = mapped_column(String(64), nullable=False)
    product: Mapped[str] = mapped_column(Text, nullable=False)
    spec_sha256: Mapped[str] = mapped_column(String(64), nullable=False)
    station_id: Mapped[str] = mapped_column(String(64), nullable=False)
    simulated: Mapped[bool] = mapped_column(Boolean, nullable=False)
    key_id: Mapped[str] = mapped_column(String(128), nullable=False)
    operator: Mapped[str] = mapped_column(Text, nullable=False)
    #: UTC milliseconds since the epoch (the passport's traceability)
    started_utc_ms: Mapped[int | None] = mapped_column(BigInteger, nullable=True)
    finished_utc_ms: Mapped[int | None] = mapped_column(BigInteger, nullable=True)
    verdict: Mapped[str] = mapped_column(String(16), nullable=False)
    reason: Mapped[str] = mapped_column(Text, nullable=False)
    #: the journal's end ``t_s``: station-clock seconds the acquisition took
    station_time_s: Mapped[float | None] = mapped_column(Float, nullable=True)
    retries: Mapped[int | None] = mapped_column(Integer, nullable=True)
    passport_sha256: Mapped[str] = mapped_column(String(64), nullable=False, unique=True)
    passport_path: Mapped[str] = mapped_column(Text, nullable=False)
    #: the spec's symmetric limits {name: limit} as JSON text
    limits_json: Mapped[str] = mapped_column(Text, nullable=False)
    #: the sealed passport, whole, as JSON text (its seal verifies from this alone)
    passport_json: Mapped[str] = mapped_column(Text, nullable=False)
    ingested_utc_ms: Mapped[int] = mapped_column(BigInteger, nullable=False)

    axes: Mapped[list[AttemptAxis]] = relationship(back_populates="attempt_row",
                                                   cascade="all, delete-orphan")
    checks: Mapped[list[AttemptCheck]] = relationship(back_populates="attempt_row",
                                                      cascade="all, delete-orphan")

    __table_args__ = (
        Index("ix_attempt_unit", "unit", "attempt"),
        Index("ix_attempt_lot", "lot"),
        Index("ix_attempt_product_station", "product", "station_id"),
        Index("ix_attempt_started", "started_utc_ms"),
    )


class AttemptAxis(Base):
    """One axis of an attempt: the pooled numbers (per-axis unit) or the 3-D fit's (assembly).
    Numbers absent from the passport (an ERROR/INCOMPLETE unit) are NULL."""

    __tablename__ = "attempt_axis"

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    attempt_id: Mapped[int] = mapped_column(ForeignKey("attempt.id", ondelete="CASCADE"),
                                            nullable=False)
    axis: Mapped[str] = mapped_column(String(32), nullable=False)
    bias_mps2: Mapped[float | None] = mapped_column(Float, nullable=True)
    bias_mps2_u: Mapped[float | None] = mapped_column(Float, nullable=True)
    scale_error_ppm: Mapped[float | None] = mapped_column(Float, nullable=True)
    scale_error_ppm_u: Mapped[float | None] = mapped_column(Float, nullable=True)
    misalignment_deg: Mapped[float | None] = mapped_column(Float, nullable=True)
    misalignment_deg_u: Mapped[float | None] = mapped_column(Float, nullable=True)
    residual_rms_mps2: Mapped[float | None] = mapped_column(Float, nullable=True)
    #: the reversal fit's table-zero component (reversal plans only), degrees
    table_zero_deg: Mapped[float | None] = mapped_column(Float, nullable=True)
    #: the measured unit direction of a 3-D assembly's axis (unit frame)
    direction_x: Mapped[float | None] = mapped_column(Float, nullable=True)
    direction_y: Mapped[float | None] = mapped_column(Float, nullable=True)
    direction_z: Mapped[float | None] = mapped_column(Float, nullable=True)
    direction_error_deg: Mapped[float | None] = mapped_column(Float, nullable=True)
    direction_u_deg: Mapped[float | None] = mapped_column(Float, nullable=True)

    attempt_row: Mapped[Attempt] = relationship(back_populates="axes")

    __table_args__ = (UniqueConstraint("attempt_id", "axis", name="uq_attempt_axis"),)


class AttemptCheck(Base):
    """One acceptance check of an attempt, in the passport's order (``seq``)."""

    __tablename__ = "attempt_check"

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    attempt_id: Mapped[int] = mapped_column(ForeignKey("attempt.id", ondelete="CASCADE"),
                                            nullable=False)
    seq: Mapped[int] = mapped_column(Integer, nullable=False)
    axis: Mapped[str | None] = mapped_column(String(32), nullable=True)
    name: Mapped[str] = mapped_column(String(128), nullable=False)
    value: Mapped[float | None] = mapped_column(Float, nullable=True)
    limit: Mapped[float | None] = mapped_column(Float, nullable=True)
    verdict: Mapped[str] = mapped_column(String(16), nullable=False)

    attempt_row: Mapped[Attempt] = relationship(back_populates="checks")

    __table_args__ = (UniqueConstraint("attempt_id", "seq", name="uq_attempt_check"),
                      Index("ix_attempt_check_attempt", "attempt_id"))
