"""Every docstring example in the package runs and gives what it shows (the test command runs them)."""

from __future__ import annotations

import doctest
import importlib
import pkgutil

import pytest

import safefilter


def _modules() -> list[str]:
    names = [safefilter.__name__]
    for info in pkgutil.walk_packages(safefilter.__path__, prefix="safefilter."):
        names.append(info.name)
    return sorted(names)


MODULES = _modules()


def test_the_package_has_docstring_examples():
    found = 0
    finder = doctest.DocTestFinder()
    for name in MODULES:
        try:
            module = importlib.import_module(name)
        except ImportError:
            continue
        found += sum(len(t.examples) for t in finder.find(module))
    assert found >= 10


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name):
    try:
        module = importlib.import_module(name)
    except ImportError as exc:  # an optional extra that is not installed
        pytest.skip(f"{name}: {exc}")
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE, verbose=False)
    assert result.failed == 0, f"{result.failed} of {result.attempted} docstring examples of {name} failed"
