"""Shared test configuration: Hypothesis profiles.

- ``default`` / ``ci``: 60 derandomized examples per property, no deadline (stable in CI);
- ``robustness``: 5000 examples for fuzzing the estimator (``HYPOTHESIS_PROFILE=robustness`` or
  ``--hypothesis-profile robustness``; Hypothesis's own pytest plugin handles the option).
"""

from __future__ import annotations

import os

from hypothesis import settings

settings.register_profile("default", deadline=None, max_examples=60, derandomize=True)
settings.register_profile("ci", deadline=None, max_examples=60, derandomize=True)
settings.register_profile("robustness", deadline=None, max_examples=5000)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "default"))
