"""Hardware drivers (ADS1100, serial and CANopen stages, manual stage), the registry that
builds them from a station file, and their simulators (:mod:`drivers.sim`).

May import ``harness.core`` only (errors, the sensor model's constants, the chain's noise
model), never the station application, the command line, ``fixtures`` or ``suites``.
"""
