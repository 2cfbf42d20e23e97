"""Alembic migrations of the results database (``harness db init`` runs them to head)."""
