"""safefilter: keep robots safe by filtering their commands through a convex QP
over pluggable control barrier functions (T-CBF for vertically challenging terrain).
"""

from safefilter import errors
from safefilter._version import __version__
from safefilter.barriers import (
    Barrier,
    ControlAffineBarrier,
    FunctionBarrier,
    Linearization,
    UnicycleCircleBarrier,
    check_barrier,
)
from safefilter.errors import *  # noqa: F403
from safefilter.filter import BatchFilterResult, FilterResult, FilterStatus, SafetyFilter, SafetyLayer
from safefilter.loop.episode import EpisodeResult, run_episode  # MuJoCo-free: the env is imported by the caller

__all__ = [
    "__version__",
    *errors.__all__,
    "SafetyFilter",
    "SafetyLayer",
    "FilterResult",
    "BatchFilterResult",
    "FilterStatus",
    "Barrier",
    "FunctionBarrier",
    "ControlAffineBarrier",
    "Linearization",
    "UnicycleCircleBarrier",
    "check_barrier",
    "run_episode",
    "EpisodeResult",
]
