"""The acceptance suites: plain pytest tests, parametrized by unit by the plugin, that assert
on a unit's acquired data.

May import ``fixtures`` and ``harness``; never ``drivers``.
"""
