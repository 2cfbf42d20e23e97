"""The results database: every sealed attempt as rows (SQLAlchemy 2, migrations with Alembic),
an SQLite file by default (``<reports>/results.sqlite``) or PostgreSQL for a line of stations.

- :mod:`.models`: the schema (attempt, per-axis numbers with their ``_u``, per-check outcomes);
- :mod:`.db`: the database URL in force, the engine, ``alembic upgrade head``;
- :mod:`.ingest`: a verified passport into rows, idempotent by the passport's digest;
- :mod:`.queue`: the on-disk queue beside a lot that holds what waits for the database;
- :mod:`.query`: attempts back as the attempt record (docs/results.md), tables, CSV.

Part of ``harness.station``: imports ``harness.core`` and ``harness.station`` only.
"""
