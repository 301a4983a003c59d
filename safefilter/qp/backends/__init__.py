"""The built-in QP backends, registered in :mod:`safefilter.qp.registry` on import.

============  =========================================  ==================
name          what                                       needs
============  =========================================  ==================
closed_form   exact active-set enumeration, n ≤ 3        (numpy only)
osqp          OSQP native API, updated in place          ``pip install osqp``
clarabel      Clarabel native API, updated in place      ``pip install clarabel``
cvxpy         reference via cvxpy (Clarabel inside)      ``pip install cvxpy``
qpsolvers:*   any solver qpsolvers wraps (``daqp``,       ``pip install
              ``piqp``, ``proxqp``, ``highs``, ...)       qpsolvers daqp``
============  =========================================  ==================

The ``qpsolvers:<name>`` entries are a fixed list (one per solver qpsolvers 4.13
wraps), each shown by :func:`~safefilter.qp.registry.available_solvers` when
qpsolvers and that solver's module are installed; see
:mod:`safefilter.qp.backends.qpsolvers_backend`.

Every backend solves ``min ½xᵀPx + qᵀx  s.t.  A x ≥ b,  lb ≤ x ≤ ub`` and returns
duals with ``P x + q = Aᵀλ − μ`` (``λ ≥ 0`` rows; ``μ > 0`` at an upper bound,
``< 0`` at a lower bound). Third-party packages are imported only when a backend
is built (its ``__init__``), so this module imports without them.

:func:`solve_batch` solves many small QPs (n ≤ 3) of one shape at once, vectorized.
"""

from __future__ import annotations

from safefilter.qp.backends.batch import STATUS_CODES, BatchQPSolution, solve_batch, status_code
from safefilter.qp.backends.clarabel_backend import ClarabelSolver
from safefilter.qp.backends.closed_form import ClosedFormSolver
from safefilter.qp.backends.cvxpy_backend import CvxpySolver
from safefilter.qp.backends.osqp_backend import OSQPSolver
from safefilter.qp.backends.qpsolvers_backend import QPSolversSolver, registry_entries
from safefilter.qp.registry import register_solver

__all__ = [
    "ClosedFormSolver",
    "OSQPSolver",
    "ClarabelSolver",
    "CvxpySolver",
    "QPSolversSolver",
    "BatchQPSolution",
    "solve_batch",
    "STATUS_CODES",
    "status_code",
]

register_solver("closed_form", ClosedFormSolver)
register_solver("osqp", OSQPSolver, requires="osqp", pip_name="osqp")
register_solver("clarabel", ClarabelSolver, requires="clarabel", pip_name="clarabel")
register_solver("cvxpy", CvxpySolver, requires="cvxpy", pip_name="cvxpy")
for _name, _factory, _modules, _pip in registry_entries():
    register_solver(_name, _factory, requires=_modules, pip_name=_pip)
