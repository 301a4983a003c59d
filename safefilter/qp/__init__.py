"""Convex QPs for the safety filter: data types, backends and their registry.

See :mod:`safefilter.qp.problem` for the sign convention (rows are ``A x ≥ b``).
"""

from safefilter.qp import backends as _backends  # noqa: F401  (registers the built-ins)
from safefilter.qp.capabilities import SolverCapabilities, capabilities_of
from safefilter.qp.problem import QP, QPSolution, QPStatus
from safefilter.qp.registry import (
    SOLVERS,
    QPBackend,
    available_solvers,
    make_solver,
    register_solver,
    solve_qp,
)

__all__ = [
    "QP",
    "QPSolution",
    "QPStatus",
    "QPBackend",
    "SolverCapabilities",
    "capabilities_of",
    "SOLVERS",
    "available_solvers",
    "make_solver",
    "register_solver",
    "solve_qp",
]
