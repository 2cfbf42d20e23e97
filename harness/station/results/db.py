"""Which results database, and a ready engine for it: ``--db URL``, else ``HARNESS_DB``, else
the station file's ``[results] url``, else the SQLite file ``<reports>/results.sqlite``.
:func:`init_db` runs the package's Alembic migrations to ``head`` (``harness db init``, and
before every upload: a new SQLite file needs no setting up).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from harness.core.errors import InputError

DB_ENV = "HARNESS_DB"
DB_FILE = "results.sqlite"
#: the PostgreSQL advisory lock that serializes concurrent migrations of one database
_MIGRATION_LOCK = 1_600_016
_SCHEMES = ("sqlite", "postgresql")


def default_url(reports_dir: Path) -> str:
    """The SQLite file of a reports root."""
    return f"sqlite:///{(reports_dir / DB_FILE).resolve()}"


def resolve_url(option: str | None, reports_dir: Path, station_url: str | None = None,
                env: Mapping[str, str] | None = None) -> str:
    """The database URL in force (see the module's docstring); checked for its scheme."""
    environ = os.environ if env is None else env
    url = option or environ.get(DB_ENV) or station_url or default_url(reports_dir)
    check_url(url, "--db" if option else DB_ENV if environ.get(DB_ENV) else
              "[results] url" if station_url else "the default database")
    return url


def check_url(url: str, what: str) -> str:
    """``url`` parses as an SQLAlchemy URL of SQLite or PostgreSQL (``postgresql+psycopg``)."""
    from sqlalchemy.engine import make_url
    from sqlalchemy.exc import ArgumentError

    try:
        parsed = make_url(url)
    except (ArgumentError, ValueError):
        raise InputError(f"{what} {url!r}: not a database URL; expected sqlite:///FILE or "
                         "postgresql+psycopg://USER@HOST/DB") from None
    if parsed.get_backend_name() not in _SCHEMES:
        raise InputError(f"{what} {url!r}: expected an sqlite:// or postgresql+psycopg:// URL")
    if parsed.get_backend_name() == "postgresql" and parsed.drivername != "postgresql+psycopg":
        raise InputError(f"{what} {url!r}: PostgreSQL through psycopg 3: expected "
                         "postgresql+psycopg://")
    return url


def shown(url: str) -> str:
    """The URL as messages show it: never its password."""
    try:
        from sqlalchemy.engine import make_url

        return make_url(url).render_as_string(hide_password=True)
    except Exception:  # a URL that does not parse is shown as given, without a password
        return url.split("@")[-1]


def make_engine(url: str) -> Any:
    """An engine for ``url``: SQLite waits up to 30 s for a writer's lock (stations write one
    file at once) and runs in WAL mode; PostgreSQL connections time out after 5 s so an
    unreachable server does not hold the station up."""
    from sqlalchemy import create_engine, event

    check_url(url, "--db")
    if url.startswith("sqlite"):
        engine = create_engine(url, connect_args={"timeout": 30.0})

        @event.listens_for(engine, "connect")
        def _pragmas(dbapi_conn: Any, _record: Any) -> None:
            cur = dbapi_conn.cursor()
            cur.execute("PRAGMA journal_mode=WAL")
            cur.execute("PRAGMA foreign_keys=ON")
            cur.close()

        return engine
    return create_engine(url, connect_args={"connect_timeout": 5}, pool_pre_ping=True)


def migrations_dir() -> Path:
    return Path(__file__).resolve().parent / "migrations"


def init_db(engine: Any) -> None:
    """``alembic upgrade head`` on ``engine``'s database, in one transaction; concurrent
    stations migrating one PostgreSQL wait for each other (an advisory lock)."""
    from alembic import command
    from alembic.config import Config
    from sqlalchemy import text

    cfg = Config()
    cfg.set_main_option("script_location", str(migrations_dir()))
    with engine.begin() as conn:
        if conn.dialect.name == "postgresql":
            conn.execute(text("SELECT pg_advisory_xact_lock(:k)"), {"k": _MIGRATION_LOCK})
        cfg.attributes["connection"] = conn
        command.upgrade(cfg, "head")


def current_revision(engine: Any) -> str | None:
    """The revision the database is at (None: never migrated)."""
    from alembic.runtime.migration import MigrationContext

    with engine.connect() as conn:
        rev: str | None = MigrationContext.configure(conn).get_current_revision()
        return rev
