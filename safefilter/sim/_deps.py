"""Import guard for the optional simulation dependencies (the ``sim`` extra)."""

from __future__ import annotations

import importlib
from types import ModuleType

from safefilter.errors import SimulationError

__all__ = ["require"]


def require(module: str) -> ModuleType:
    """Import ``module`` or raise :class:`SimulationError` saying how to install it."""
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise SimulationError(
            f"safefilter.sim needs the '{module}' package, which is not installed: pip install 'safefilter[sim]'"
        ) from exc
