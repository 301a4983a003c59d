"""Test-suite configuration.

Hypothesis runs derandomized (examples derived from each test's name), so CI and
local runs see the same examples and a failure reproduces exactly. Set
``HYPOTHESIS_PROFILE=explore`` to draw fresh random examples instead.
"""

import importlib
import os
import sys
from pathlib import Path

import pytest
from hypothesis import settings

# shared test helpers (tests/synthetic_data.py) import by name under --import-mode=importlib
sys.path.insert(0, str(Path(__file__).resolve().parent))

settings.register_profile("deterministic", derandomize=True, database=None)
settings.register_profile("explore", derandomize=False)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "deterministic"))


# registries restored around the tests that run documentation examples:
# (module, attribute) of every registry an extension may add to
_REGISTRIES = [
    ("safefilter.qp.registry", "SOLVERS"),
    ("safefilter.nominal.registry", "PLANNERS"),
    ("safefilter.filter", "INFEASIBILITY_POLICIES"),
    ("safefilter.filter", "POLICIES"),
]


@pytest.fixture
def restore_registries():
    """Snapshot every registry dict that exists, put it back after the test."""
    saved = []
    for module, attr in _REGISTRIES:
        try:
            reg = getattr(importlib.import_module(module), attr)
        except (ImportError, AttributeError):
            continue
        if isinstance(reg, dict):
            saved.append((reg, dict(reg)))
    yield
    for reg, copy in saved:
        reg.clear()
        reg.update(copy)
