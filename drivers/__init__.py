"""Hardware drivers (ADS1100, serial and CANopen stages, manual stage) and their simulators."""
