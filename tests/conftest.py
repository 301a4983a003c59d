"""Test-suite configuration.

Hypothesis runs derandomized (examples derived from each test's name), so CI and
local runs see the same examples and a failure reproduces exactly. Set
``HYPOTHESIS_PROFILE=explore`` to draw fresh random examples instead.
"""

import os

from hypothesis import settings

settings.register_profile("deterministic", derandomize=True, database=None)
settings.register_profile("explore", derandomize=False)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "deterministic"))
