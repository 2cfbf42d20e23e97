"""The revisions, oldest first. They import only ``alembic`` and ``sqlalchemy``: a revision
states its schema, never the models of today."""
