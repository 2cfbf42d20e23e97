"""The hardware-free core: the sensor model, the estimators (single and batched), statistics,
layout designs, the planner's mathematics, the chain's noise model, station-time prediction,
the sweep CSV readers, rounding to the uncertainty, the configuration values they compute on
and the error base classes.

May import nothing of the project outside ``harness.core`` (numpy and scipy, yes): the
drivers and the station build on it, never the other way round.
"""
