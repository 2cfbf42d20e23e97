"""The operator station in a browser (``harness serve``): an entry point over the same plate
run as ``harness accept`` (docs/operator-station.md)."""
