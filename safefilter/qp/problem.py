"""The QP data types shared by every backend.

Sign convention (one for the whole library)::

    minimize    ½ xᵀ P x + qᵀ x
    subject to  A x ≥ b          (m linear rows, "greater or equal")
                lb ≤ x ≤ ub      (box, entries may be ±inf)

Barrier rows are naturally "≥" rows (∇h·u ≥ rhs), so no sign flips happen
between a barrier and the solver. ``P`` must be symmetric positive definite.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np

from safefilter.errors import InputError

__all__ = ["QP", "QPSolution", "QPStatus"]


class QPStatus(enum.Enum):
    """Outcome of a QP solve. Never ``None``."""

    OPTIMAL = "optimal"
    INFEASIBLE = "infeasible"
    ITERATION_LIMIT = "iteration_limit"
    TIME_LIMIT = "time_limit"
    INACCURATE = "inaccurate"
    SOLVER_ERROR = "solver_error"

    @property
    def ok(self) -> bool:
        """True when ``x`` is a usable optimal point."""
        return self is QPStatus.OPTIMAL


@dataclass(frozen=True)
class QP:
    """A convex QP ``min ½xᵀPx + qᵀx  s.t.  A x ≥ b,  lb ≤ x ≤ ub``.

    Parameters
    ----------
    P : ndarray, shape (n, n)
        Symmetric positive definite cost matrix.
    q : ndarray, shape (n,)
        Linear cost.
    A : ndarray, shape (m, n)
        Inequality rows (``A x ≥ b``); ``m`` may be 0.
    b : ndarray, shape (m,)
        Row lower bounds.
    lb, ub : ndarray, shape (n,)
        Box bounds; ``-inf`` / ``inf`` for unbounded entries.
    """

    P: np.ndarray
    q: np.ndarray
    A: np.ndarray
    b: np.ndarray
    lb: np.ndarray
    ub: np.ndarray

    @staticmethod
    def build(
        P: np.ndarray,
        q: np.ndarray,
        A: np.ndarray | None = None,
        b: np.ndarray | None = None,
        lb: np.ndarray | None = None,
        ub: np.ndarray | None = None,
    ) -> QP:
        """Validate and convert the arrays to float64; missing parts mean "none"."""
        q = np.asarray(q, dtype=np.float64).reshape(-1)
        n = q.shape[0]
        P = np.asarray(P, dtype=np.float64)
        if P.shape != (n, n):
            raise InputError(f"P must have shape ({n}, {n}), got {P.shape}")
        if A is None:
            A = np.zeros((0, n))
            b = np.zeros(0)
        A = np.asarray(A, dtype=np.float64)
        if A.ndim == 1:
            A = A.reshape(1, -1)
        b = np.asarray(b, dtype=np.float64).reshape(-1)
        if A.shape[1:] != (n,) or b.shape != (A.shape[0],):
            raise InputError(f"A must be (m, {n}) and b (m,), got {A.shape} and {b.shape}")
        lb = np.full(n, -np.inf) if lb is None else np.asarray(lb, dtype=np.float64).reshape(-1)
        ub = np.full(n, np.inf) if ub is None else np.asarray(ub, dtype=np.float64).reshape(-1)
        if lb.shape != (n,) or ub.shape != (n,):
            raise InputError(f"lb and ub must have shape ({n},), got {lb.shape} and {ub.shape}")
        for name, arr in (("P", P), ("q", q), ("A", A), ("b", b)):
            if not np.all(np.isfinite(arr)):
                raise InputError(f"QP {name} has non-finite entries")
        if np.any(np.isnan(lb)) or np.any(np.isnan(ub)):
            raise InputError("QP box bounds contain NaN")
        if np.any(lb > ub):
            raise InputError(f"QP box is empty: lb {lb} > ub {ub}")
        if np.any(lb == np.inf) or np.any(ub == -np.inf):
            raise InputError(f"QP box has lb = +inf or ub = -inf (no point satisfies it): lb {lb}, ub {ub}")
        if not np.allclose(P, P.T, rtol=1e-10, atol=1e-12):
            raise InputError("P must be symmetric")
        return QP(P=P, q=q, A=A, b=b, lb=lb, ub=ub)

    @property
    def n(self) -> int:
        """Number of variables."""
        return self.q.shape[0]

    @property
    def m(self) -> int:
        """Number of linear rows (box excluded)."""
        return self.A.shape[0]

    def objective(self, x: np.ndarray) -> float:
        """Cost ``½xᵀPx + qᵀx`` at ``x``."""
        return float(0.5 * x @ self.P @ x + self.q @ x)

    def max_violation(self, x: np.ndarray) -> float:
        """Largest violation of any row or box bound at ``x`` (0 when feasible)."""
        viol = 0.0
        if self.m:
            viol = max(viol, float(np.max(self.b - self.A @ x)))
        viol = max(viol, float(np.max(self.lb - x)), float(np.max(x - self.ub)))
        return max(viol, 0.0)


@dataclass
class QPSolution:
    """What a backend returns.

    Attributes
    ----------
    x : ndarray or None
        The solution, shape (n,); ``None`` unless ``status`` is OPTIMAL (or an
        INACCURATE point a backend still returned).
    status : QPStatus
        Outcome.
    objective : float
        ``½xᵀPx + qᵀx`` at ``x`` (``nan`` without ``x``).
    duals_rows : ndarray or None
        Multipliers of the ``A x ≥ b`` rows (≥ 0), shape (m,), where the backend gives them.
    duals_box : ndarray or None
        Multipliers of the box, shape (n,): positive for an active upper bound,
        negative for an active lower bound.
    iterations : int
        Backend iterations (active sets tried for the closed form).
    solve_time : float
        Wall time of the solve [s].
    solver : str
        Registry name of the backend.
    """

    x: np.ndarray | None
    status: QPStatus
    objective: float = float("nan")
    duals_rows: np.ndarray | None = None
    duals_box: np.ndarray | None = None
    iterations: int = 0
    solve_time: float = 0.0
    solver: str = ""
    info: dict = field(default_factory=dict)
