"""Control barrier functions (``h ≥ 0`` is safe) for the safety filter.

* :class:`Barrier` — the autograd barrier (abstract base): implement ``h_now`` and ``h_next`` (torch).
* :class:`GradientBarrier` — a barrier with its own numpy gradient: ``h_now``,
  ``evaluate_next``, ``linearize`` (and optionally ``linearize_batch``).
* :class:`FunctionBarrier` — a barrier from two callables (scalar, or a vector of m rows).
* :class:`ControlAffineBarrier` — a textbook CBF ``h(x)`` on ``ẋ = f(x) + g(x) u``: one exact
  row per call; high-order CBFs for relative degree ≥ 2.
* :class:`UnicycleCircleBarrier` — an analytic distance barrier with its own gradient.
* :class:`WorkspaceBarrier` — a geofence: the robot's centre stays inside a rectangle.
* :class:`KnownGroundBarrier` — reverse only onto known map cells behind the footprint; stopping
  is always allowed.
* :class:`RollPitchBarrier` — analytic roll/pitch limits at the pose the kinodynamic model predicts.
* :class:`TerrainObservation` — what terrain barriers read (state, elevation map, last command, dt).
* :func:`check_barrier` — a checker for plug-ins.
* :mod:`safefilter.barriers.checked` — the checked calls the filter and planners make.

The learned T-CBF lives in :mod:`safefilter.barriers.tcbf`.
"""

from safefilter.barriers.analytic import UnicycleCircleBarrier
from safefilter.barriers.base import Barrier, GradientBarrier
from safefilter.barriers.checker import check_barrier
from safefilter.barriers.control_affine import ControlAffineBarrier, sampled_data_margin
from safefilter.barriers.function import FunctionBarrier
from safefilter.barriers.known_ground import KnownGroundBarrier
from safefilter.barriers.linearization import LazyLinearization, Linearization
from safefilter.barriers.observation import HeightFieldCache, TerrainObservation
from safefilter.barriers.terrain import RollPitchBarrier
from safefilter.barriers.workspace import WorkspaceBarrier

__all__ = [
    "Barrier",
    "GradientBarrier",
    "Linearization",
    "LazyLinearization",
    "FunctionBarrier",
    "ControlAffineBarrier",
    "sampled_data_margin",
    "UnicycleCircleBarrier",
    "WorkspaceBarrier",
    "KnownGroundBarrier",
    "RollPitchBarrier",
    "TerrainObservation",
    "HeightFieldCache",
    "check_barrier",
]
