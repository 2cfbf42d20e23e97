"""Typed errors of the core. Each carries a one-line message meant for an operator."""

from __future__ import annotations


class HarnessError(Exception):
    """Base of every error the harness reports to a user; ``exit_code`` follows docs/design.md."""

    exit_code = 2


class InputError(HarnessError):
    """Bad user input: a CSV cell, a configuration key, a command-line value."""


class DesignError(HarnessError):
    """The measurement design cannot identify the model's parameters."""


class IdentifiabilityError(DesignError):
    """A quantity was asked for that the data cannot separate from another one."""
