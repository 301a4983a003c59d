"""Test-suite configuration.

Hypothesis runs derandomized (examples derived from each test's name), so CI and
local runs see the same examples and a failure reproduces exactly. Set
``HYPOTHESIS_PROFILE=explore`` to draw fresh random examples instead.
"""

import os
import sys
from pathlib import Path

from hypothesis import settings

# shared test helpers (tests/synthetic_data.py) import by name under --import-mode=importlib
sys.path.insert(0, str(Path(__file__).resolve().parent))

settings.register_profile("deterministic", derandomize=True, database=None)
settings.register_profile("explore", derandomize=False)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "deterministic"))
