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
from safefilter.barriers import Barrier, FunctionBarrier, Linearization, UnicycleCircleBarrier, check_barrier
from safefilter.filter import BatchFilterResult, FilterResult, FilterStatus, SafetyFilter
from safefilter.eval.episode import EpisodeResult, run_episode  # MuJoCo-free: the env is imported by the caller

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
    "SafetyFilter",
    "FilterResult",
    "BatchFilterResult",
    "FilterStatus",
    "Barrier",
    "FunctionBarrier",
    "Linearization",
    "UnicycleCircleBarrier",
    "check_barrier",
    "run_episode",
    "EpisodeResult",
]
