"""The operator station in a browser (``harness serve``): an entry point over the same plate
run as ``harness accept`` (docs/operator-station.md). May import ``harness.core`` and
``harness.station``, and ``drivers`` only through ``drivers.base`` and ``drivers.errors``;
never ``harness.cli`` (the command builds the station's setup and hands it in)."""
