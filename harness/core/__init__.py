"""The hardware-free core: the sensor model, the estimators (single and batched), statistics,
layout designs, the planner's mathematics, the chain's noise model, station-time prediction,
the sweep CSV readers, rounding to the uncertainty, the configuration values they compute on
and the error base classes."""
