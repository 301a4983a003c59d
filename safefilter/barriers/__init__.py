"""Control barrier functions (``h ≥ 0`` is safe) for the safety filter.

* :class:`Barrier` — the protocol (abstract base): ``h_now``, ``h_next``,
  ``linearize`` (autograd by default), ``evaluate_next``, ``linearize_batch``.
* :class:`FunctionBarrier` — a barrier from two callables.
* :class:`UnicycleCircleBarrier` — an analytic distance barrier with its own gradient.
* :func:`check_barrier` — a checker for plug-ins.
"""

from safefilter.barriers.analytic import UnicycleCircleBarrier
from safefilter.barriers.base import Barrier, Linearization, check_barrier
from safefilter.barriers.function import FunctionBarrier

__all__ = [
    "Barrier",
    "Linearization",
    "FunctionBarrier",
    "UnicycleCircleBarrier",
    "check_barrier",
]
