"""What every built-in backend shares: the error wrapper and the dual convention.

Dual (multiplier) convention of every backend, for the QP of
:mod:`safefilter.qp.problem` (``min ½xᵀPx + qᵀx  s.t.  A x ≥ b,  lb ≤ x ≤ ub``)::

    P x + q = Aᵀ λ − μ        (stationarity)
    λ ≥ 0,  λᵢ (Aᵢ x − bᵢ) = 0
    μⱼ > 0 only where xⱼ = ubⱼ,  μⱼ < 0 only where xⱼ = lbⱼ

``λ`` is ``QPSolution.duals_rows`` and ``μ`` is ``QPSolution.duals_box``
(``μ = μ_upper − μ_lower`` with both parts ≥ 0), which matches OSQP's sign for
a box row ``lb ≤ x ≤ ub``.
"""

from __future__ import annotations

import math
import time

import numpy as np

from safefilter.qp.problem import QP, QPSolution, QPStatus

__all__ = ["Backend", "finite_data"]


def finite_data(qp: QP) -> bool:
    """True when P, q, A, b are finite and the box has no NaN (``QP.build`` ensures it;
    a ``QP`` built by hand may not)."""
    return bool(
        np.isfinite(qp.P).all()
        and np.isfinite(qp.q).all()
        and np.isfinite(qp.A).all()
        and np.isfinite(qp.b).all()
        and not np.isnan(qp.lb).any()
        and not np.isnan(qp.ub).any()
    )


_PASS_THROUGH = (KeyboardInterrupt, SystemExit, GeneratorExit)


def _error(message: str, info: dict | None = None) -> QPSolution:
    return QPSolution(x=None, status=QPStatus.SOLVER_ERROR, info={**(info or {}), "message": message})


class Backend:
    """Base class: ``solve`` times ``_solve`` and turns any exception it raises into
    ``QPStatus.SOLVER_ERROR`` (message in ``info["message"]``), so a backend never
    raises for a failed problem and never returns ``None``. Rust panics of the
    Clarabel bindings (``BaseException`` subclasses) are caught too; only
    ``KeyboardInterrupt``, ``SystemExit`` and ``GeneratorExit`` pass.

    Two guards follow every solve: a returned ``x`` with NaN/inf becomes
    SOLVER_ERROR ("non-finite solution"), and a failed solve of a QP with
    non-finite data (a ``QP`` built by hand, bypassing ``QP.build``) is reported as
    SOLVER_ERROR ("non-finite QP data") whatever the backend said.

    Subclasses set ``name`` and implement ``_solve(qp) -> QPSolution``; a capability
    check that should raise (e.g. too many variables) goes in ``_check(qp)``.
    """

    name: str = ""

    def _check(self, qp: QP) -> None:
        """Raise a :class:`~safefilter.errors.SolverError` if this backend cannot take ``qp``."""

    def _solve(self, qp: QP) -> QPSolution:  # pragma: no cover - abstract
        raise NotImplementedError

    def solve(self, qp: QP) -> QPSolution:
        """Solve ``qp``; see :mod:`safefilter.qp.backends._common` for the dual signs."""
        self._check(qp)
        t0 = time.perf_counter()
        try:
            sol = self._solve(qp)
        except _PASS_THROUGH:
            raise
        except BaseException as exc:  # noqa: BLE001 - every backend failure becomes a status
            sol = _error(f"{type(exc).__name__}: {exc}")
        if sol.x is not None and not math.isfinite(float(sol.x.sum())):
            sol = _error("backend returned a non-finite solution", sol.info)
        elif sol.status is not QPStatus.OPTIMAL and not finite_data(qp):
            sol = _error("non-finite QP data (NaN/inf in P, q, A, b or NaN in the box)", sol.info)
        sol.solve_time = time.perf_counter() - t0
        sol.solver = self.name
        return sol

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"
