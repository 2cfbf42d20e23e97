"""The accelerometer passport harness, in three subpackages whose imports run one way.

- :mod:`harness.core`: the hardware-free numerics (model, estimators, statistics, designs,
  planner, station time); imports nothing of the project outside ``harness.core``.
- :mod:`harness.station`: the station application (configuration, acquisition, journal,
  passport, seal, lock, plate run, reports); imports ``harness.core``, and ``drivers`` only
  through ``drivers.base``, ``drivers.errors`` and ``drivers.registry``.
- :mod:`harness.cli`: the ``harness`` command, one module per sub-command; imports anything
  but ``fixtures`` and ``suites``.

This module holds only the version and imports nothing; docs/design.md has the whole table,
and tests/test_house.py holds every import to it.
"""

__version__ = "0.1.0"
