"""What a backend can do, declared by the backend itself and queried by its users.

A backend class states its :class:`SolverCapabilities` as the class attribute
``capabilities``; a backend without one gets the defaults (any number of
variables, only :meth:`~safefilter.qp.registry.QPBackend.solve`). Users of a
backend ask :func:`capabilities_of`, never the backend's type.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

__all__ = ["SolverCapabilities", "capabilities_of"]


@dataclass(frozen=True, slots=True)
class SolverCapabilities:
    """What a QP backend offers beyond ``solve(qp) -> QPSolution``.

    Attributes
    ----------
    max_variables : int or None
        Most variables a QP may have (None: no limit).
    lists : bool
        The backend has ``solve_lists(P, q, A, b, lb, ub) -> (x | None, QPStatus, message)``
        on plain-Python lists, exact and trusted: no numpy round trip, no further
        validation (the filter's single-command fast path).
    batch : bool
        The backend has ``solve_batch(P, q, A, b, lb, ub) -> BatchQPSolution`` for
        many QPs of one shape at once (q (B, n), A (B, m, n), b (B, m)).
    """

    max_variables: int | None = None
    lists: bool = False
    batch: bool = False

    def fits(self, n_variables: int) -> bool:
        """Whether a QP with ``n_variables`` variables is within :attr:`max_variables`."""
        return self.max_variables is None or n_variables <= self.max_variables


_DEFAULT = SolverCapabilities()


def capabilities_of(backend: Any) -> SolverCapabilities:
    """The capabilities a backend (instance or class) declares, or the defaults.

    A declaration that is not a :class:`SolverCapabilities` is ignored (defaults).
    """
    caps = getattr(backend, "capabilities", None)
    return caps if isinstance(caps, SolverCapabilities) else _DEFAULT
