"""The station application: configuration files, building a station and acquiring a plate,
the journal, passports and their seals, the station lock, the decision rule, the plate run
behind ``harness accept`` and its checks of the options beforehand, progress, reports and
the passport schema.

May import ``harness.core`` and the version in ``harness``; of ``drivers`` only
``drivers.base``, ``drivers.errors`` and ``drivers.registry``: concrete drivers and the
simulators, the real station's and the simulated one's, are reached through the registry,
never by name. Never ``harness.cli``, ``fixtures`` or ``suites``.
"""
