"""Faithful simulators of the station's hardware; drivers run unchanged on top of them.

Part of ``drivers``, under its rule: may import ``drivers`` and ``harness.core`` only. The
station application builds the simulated station through :mod:`drivers.registry`.
"""
