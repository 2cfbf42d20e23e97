"""Hardware-free core of the accelerometer passport harness: model, estimators, statistics."""

__version__ = "0.1.0"
