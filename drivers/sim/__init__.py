"""Faithful simulators of the station's hardware; drivers run unchanged on top of them."""
