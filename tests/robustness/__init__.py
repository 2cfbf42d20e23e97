"""Robustness studies of the model and the decision rule against the simulated chain."""
