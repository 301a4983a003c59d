"""cvxpy backend: the slow, independent reference.

One parametrized cvxpy problem is cached per structure ``(n, m, finite lb, finite
ub)``::

    minimize   ½‖F x‖² + qᵀx        with F = Lᵀ, P = L Lᵀ (Cholesky)
    subject to A x ≥ b,   x[i_ub] ≤ ub[i_ub],   x[i_lb] ≥ lb[i_lb]

(``½‖Lᵀx‖² = ½xᵀPx``; writing the cost with the factor keeps the problem DPP so
cvxpy compiles it once per structure and only re-binds parameter values.) Only
finite bounds become constraints.

Solver: Clarabel through cvxpy by default, with ``tol_gap_abs = tol_gap_rel =
tol_feas = 1e-10`` (as the ``clarabel`` backend; Clarabel's 1e-8 defaults leave
errors of a few 1e-6); pass ``solver=`` (a cvxpy solver name) and any solver
options by keyword (they replace these defaults).

Duals: cvxpy's multipliers of ``A x ≥ b`` are ``λ ≥ 0``; the box multipliers are
returned as ``μ = μ_upper − μ_lower``, so ``P x + q = Aᵀλ − μ``.

Statuses: optimal → OPTIMAL; optimal_inaccurate → INACCURATE; infeasible and
infeasible_inaccurate → INFEASIBLE; user_limit → ITERATION_LIMIT; unbounded,
infeasible_or_unbounded and anything else → SOLVER_ERROR. A failing ``P``
Cholesky (not positive definite) or a cvxpy ``SolverError`` becomes SOLVER_ERROR.
"""

from __future__ import annotations

import numpy as np

from safefilter.qp.backends._common import Backend
from safefilter.qp.problem import QP, QPSolution, QPStatus

__all__ = ["CvxpySolver"]

_STATUS_BY_NAME = {
    "optimal": QPStatus.OPTIMAL,
    "optimal_inaccurate": QPStatus.INACCURATE,
    "infeasible": QPStatus.INFEASIBLE,
    "infeasible_inaccurate": QPStatus.INFEASIBLE,
    "user_limit": QPStatus.ITERATION_LIMIT,
}


_CLARABEL_OPTIONS = {"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10}


class _Template:
    """The parametrized cvxpy problem of one structure."""

    def __init__(self, cp, n: int, m: int, fin_lb: np.ndarray, fin_ub: np.ndarray):
        self.n, self.m = n, m
        self.iu = np.flatnonzero(fin_ub)
        self.il = np.flatnonzero(fin_lb)
        self.x = cp.Variable(n)
        self.F = cp.Parameter((n, n))
        self.q = cp.Parameter(n)
        cons = []
        self.A = self.b = self.ubp = self.lbp = None
        self.c_rows = self.c_ub = self.c_lb = None
        if m:
            self.A = cp.Parameter((m, n))
            self.b = cp.Parameter(m)
            self.c_rows = self.A @ self.x >= self.b
            cons.append(self.c_rows)
        if self.iu.size:
            self.ubp = cp.Parameter(self.iu.size)
            self.c_ub = self.x[self.iu] <= self.ubp
            cons.append(self.c_ub)
        if self.il.size:
            self.lbp = cp.Parameter(self.il.size)
            self.c_lb = self.x[self.il] >= self.lbp
            cons.append(self.c_lb)
        cost = 0.5 * cp.sum_squares(self.F @ self.x) + self.q @ self.x
        self.problem = cp.Problem(cp.Minimize(cost), cons)

    def bind(self, qp: QP) -> None:
        self.F.value = np.linalg.cholesky(qp.P).T
        self.q.value = qp.q
        if self.m:
            assert self.A is not None and self.b is not None  # built for m > 0
            self.A.value = qp.A
            self.b.value = qp.b
        if self.ubp is not None:
            self.ubp.value = qp.ub[self.iu]
        if self.lbp is not None:
            self.lbp.value = qp.lb[self.il]


class CvxpySolver(Backend):
    """Reference backend through cvxpy, one compiled problem cached per structure.

    Parameters
    ----------
    solver : str
        cvxpy solver name (default ``"CLARABEL"``).
    **solver_options
        Passed to ``cvxpy.Problem.solve`` (default for Clarabel: the 1e-10
        tolerances above).
    """

    name = "cvxpy"

    def __init__(self, solver: str = "CLARABEL", **solver_options):
        import cvxpy

        self._cp = cvxpy
        self.solver = solver
        if solver.upper() == "CLARABEL" and not solver_options:
            solver_options = dict(_CLARABEL_OPTIONS)
        self.solver_options = solver_options
        self._templates: dict[tuple, _Template] = {}

    def __repr__(self) -> str:
        return f"CvxpySolver(solver={self.solver!r}, cached={len(self._templates)})"

    def _solve(self, qp: QP) -> QPSolution:
        n, m = qp.q.shape[0], qp.b.shape[0]
        fin_lb = np.isfinite(qp.lb)
        fin_ub = np.isfinite(qp.ub)
        key = (n, m, fin_lb.tobytes(), fin_ub.tobytes())
        tpl = self._templates.get(key)
        if tpl is None:
            tpl = self._templates[key] = _Template(self._cp, n, m, fin_lb, fin_ub)
        try:
            tpl.bind(qp)
        except np.linalg.LinAlgError:
            return QPSolution(x=None, status=QPStatus.SOLVER_ERROR, info={"message": "P is not positive definite"})
        tpl.problem.solve(solver=self.solver, **self.solver_options)
        raw = tpl.problem.status
        status = _STATUS_BY_NAME.get(raw, QPStatus.SOLVER_ERROR)
        extra = {"cvxpy_status": raw}
        stats = tpl.problem.solver_stats
        iters = int(stats.num_iters) if stats is not None and stats.num_iters is not None else 0
        if status in (QPStatus.OPTIMAL, QPStatus.INACCURATE) and tpl.x.value is not None:
            x = np.array(tpl.x.value, dtype=np.float64).reshape(n)
            if m:
                assert tpl.c_rows is not None  # built for m > 0
                lam = np.asarray(tpl.c_rows.dual_value, dtype=np.float64).reshape(m)
            else:
                lam = np.zeros(0)
            mu = np.zeros(n)
            if tpl.c_ub is not None:
                mu[tpl.iu] += np.asarray(tpl.c_ub.dual_value, dtype=np.float64).reshape(-1)
            if tpl.c_lb is not None:
                mu[tpl.il] -= np.asarray(tpl.c_lb.dual_value, dtype=np.float64).reshape(-1)
            return QPSolution(
                x=x,
                status=status,
                objective=qp.objective(x),
                duals_rows=lam,
                duals_box=mu,
                iterations=iters,
                info=extra,
            )
        if status is QPStatus.SOLVER_ERROR:
            extra["message"] = f"cvxpy status {raw!r}"
        if status in (QPStatus.OPTIMAL, QPStatus.INACCURATE):  # no point came back
            status = QPStatus.SOLVER_ERROR
            extra["message"] = f"cvxpy status {raw!r} without a solution"
        return QPSolution(x=None, status=status, iterations=iters, info=extra)
