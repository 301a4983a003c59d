"""safefilter: keep robots safe by filtering their commands through a convex QP
over pluggable control barrier functions (T-CBF for vertically challenging terrain).
"""

from safefilter.errors import (
    BarrierError,
    ConfigError,
    FileFormatError,
    InfeasibleError,
    InputError,
    SafeFilterError,
    SimulationError,
    SolverError,
    SolverNotFoundError,
    TerrainError,
)

__version__ = "0.1.0"

__all__ = [
    "__version__",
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
