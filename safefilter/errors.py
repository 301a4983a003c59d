"""The library's exceptions.

Every error raised on purpose by safefilter derives from :class:`SafeFilterError`,
and every backend error (a QP solver, MuJoCo, a file reader) is re-raised as one
of these, so a caller needs a single ``except SafeFilterError``.
"""

from __future__ import annotations

__all__ = [
    "SafeFilterError",
    "InputError",
    "ConfigError",
    "BarrierError",
    "SolverError",
    "SolverNotFoundError",
    "InfeasibleError",
    "FileFormatError",
    "TerrainError",
    "SimulationError",
]


class SafeFilterError(Exception):
    """Base class of every error safefilter raises."""


class InputError(SafeFilterError, ValueError):
    """A command, observation or array has the wrong shape, dtype or non-finite values."""


class ConfigError(SafeFilterError, ValueError):
    """A constructor argument or configuration value is invalid (e.g. ``u_min > u_max``)."""


class BarrierError(SafeFilterError):
    """A barrier raised, returned a non-finite value, or returned the wrong shape."""


class SolverError(SafeFilterError):
    """A QP backend failed or returned an unusable answer."""


class SolverNotFoundError(SolverError, ImportError):
    """The requested QP backend is not installed; the message says what to install."""


class InfeasibleError(SafeFilterError):
    """No command satisfies the barriers and the policy is ``on_infeasible="raise"``."""


class FileFormatError(SafeFilterError, ValueError):
    """A model or dataset file is corrupted, truncated, of the wrong version or shape."""


class TerrainError(SafeFilterError, ValueError):
    """A height map or terrain request is invalid."""


class SimulationError(SafeFilterError):
    """The physics world failed (MuJoCo error, unstable state, missing dependency)."""
