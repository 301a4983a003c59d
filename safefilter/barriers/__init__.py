"""Control barrier functions (``h ≥ 0`` is safe) for the safety filter.

* :class:`Barrier` — the protocol (abstract base): ``h_now``, ``h_next``,
  ``linearize`` (autograd by default), ``evaluate_next``, ``linearize_batch``.
* :class:`FunctionBarrier` — a barrier from two callables.
* :class:`UnicycleCircleBarrier` — an analytic distance barrier with its own gradient.
* :class:`WorkspaceBarrier` — a geofence: the robot's centre stays inside a rectangle.
* :class:`RollPitchBarrier` — analytic roll/pitch limits at the pose the kinodynamic model predicts.
* :class:`TerrainObservation` — what terrain barriers read (state, elevation map, last command, dt).
* :func:`check_barrier` — a checker for plug-ins.

The learned T-CBF lives in :mod:`safefilter.barriers.tcbf`.
"""

from safefilter.barriers.analytic import UnicycleCircleBarrier
from safefilter.barriers.base import Barrier, Linearization, check_barrier
from safefilter.barriers.function import FunctionBarrier
from safefilter.barriers.observation import HeightFieldCache, TerrainObservation
from safefilter.barriers.terrain import RollPitchBarrier
from safefilter.barriers.workspace import WorkspaceBarrier

__all__ = [
    "Barrier",
    "Linearization",
    "FunctionBarrier",
    "UnicycleCircleBarrier",
    "WorkspaceBarrier",
    "RollPitchBarrier",
    "TerrainObservation",
    "HeightFieldCache",
    "check_barrier",
]
