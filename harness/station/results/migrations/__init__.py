"""Alembic migrations of the results database (``harness db init`` runs them to head). May
import ``harness.station.results`` (the models), ``alembic`` and ``sqlalchemy``."""
