"""One check of what a backend hands back, for every user of the backends.

A backend is trusted to report a status, not to be right: an OPTIMAL answer is
accepted only if it is ``n`` finite numbers, inside the box (within
``BOX_TOL·(1 + |bound|)``) and satisfies its own rows within
``ROW_TOL·(1 + |b| + Σ|aⱼxⱼ|)``. Anything else — an exception, something that is
not a :class:`~safefilter.qp.problem.QPSolution`, NaN, a point outside the box
or one that violates its rows — becomes "unusable" with a reason, never an
exception.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from safefilter.qp.problem import QP, QPSolution, QPStatus

__all__ = ["ROW_TOL", "BOX_TOL", "solve_checked", "validate_points"]

ROW_TOL = 1e-6
"""Relative tolerance of the check that an OPTIMAL point satisfies its own rows."""
BOX_TOL = 1e-6
"""Relative tolerance of the check that an OPTIMAL point lies in the box."""

_OPTIMAL = QPStatus.OPTIMAL


def solve_checked(backend: Any, qp: QP, *, name: str | None = None) -> tuple[np.ndarray | None, QPStatus, str]:
    """Solve ``qp`` with ``backend`` and check the answer (``name``: how messages call the
    backend, default its ``name`` attribute).

    Returns
    -------
    x : ndarray (n,) or None
        The solution clipped into the box, None when unusable.
    status : QPStatus
        The backend's status (SOLVER_ERROR when it raised or returned junk).
    reason : str
        Why the answer is unusable ("" when it is usable).
    """
    if name is None:
        name = getattr(backend, "name", type(backend).__name__)
    try:
        sol = backend.solve(qp)
    except (KeyboardInterrupt, SystemExit):
        raise
    except Exception as exc:  # noqa: BLE001 - a failing backend is a status, not a crash
        return None, QPStatus.SOLVER_ERROR, f"QP solver {name!r} raised {type(exc).__name__}: {exc}"
    if not isinstance(sol, QPSolution) or not isinstance(sol.status, QPStatus):
        return (
            None,
            QPStatus.SOLVER_ERROR,
            (f"QP solver {name!r} returned {type(sol).__name__}, not a QPSolution with a QPStatus"),
        )
    status = sol.status
    if status is not _OPTIMAL:
        detail = sol.info.get("message", "") if isinstance(sol.info, dict) else ""
        return None, status, f"QP solver {name!r} returned {status.value}" + (f" ({detail})" if detail else "")
    n = qp.q.shape[0]
    try:
        x = np.asarray(sol.x, dtype=np.float64).reshape(-1) if sol.x is not None else None
    except (TypeError, ValueError):
        x = None
    if x is None or x.shape != (n,) or np.asarray(sol.x).dtype.kind != "f":
        return (
            None,
            status,
            (f"QP solver {name!r} returned optimal with an unusable solution (not {n} finite numbers inside the box)"),
        )
    X, why = validate_points(x[None, :], qp.A[None], qp.b[None], qp.lb, qp.ub)
    if why:
        return None, status, f"QP solver {name!r} returned optimal with an unusable solution {why[0]}"
    return X[0], status, ""


def validate_points(
    X: np.ndarray, A: np.ndarray, b: np.ndarray, lb: np.ndarray, ub: np.ndarray
) -> tuple[np.ndarray, dict[int, str]]:
    """Check k candidate points against their box and rows, vectorized.

    Parameters
    ----------
    X : ndarray, shape (k, n)
        Candidate solutions (NaN rows allowed: they are unusable).
    A : ndarray, shape (k, m, n)
    b : ndarray, shape (k, m)
        Rows ``A x ≥ b`` of each problem.
    lb, ub : ndarray, shape (n,)

    Returns
    -------
    X : ndarray, shape (k, n)
        The points clipped into the box, NaN rows where unusable.
    reasons : dict of int → str
        Why each unusable row is unusable (the wording of :func:`solve_checked`); usable rows are absent.
    """
    X = np.asarray(X, dtype=np.float64)
    k = X.shape[0]
    ok = np.isfinite(X).all(axis=1)
    ok &= (X >= lb - BOX_TOL * (1 + np.abs(lb))).all(axis=1) & (X <= ub + BOX_TOL * (1 + np.abs(ub))).all(axis=1)
    rows_ok = np.ones(k, dtype=bool)
    res = None
    if k and A.shape[1]:
        Xs = np.where(np.isfinite(X), X, 0.0)
        res = (A * Xs[:, None, :]).sum(axis=2) - b
        scale = 1.0 + np.abs(b) + (np.abs(A) * np.abs(Xs)[:, None, :]).sum(axis=2)
        rows_ok = (res + ROW_TOL * scale >= 0).all(axis=1)
    usable = ok & rows_ok
    reasons: dict[int, str] = {}
    for i in np.flatnonzero(~usable).tolist():
        if not ok[i]:
            reasons[i] = f"(not {X.shape[1]} finite numbers inside the box)"
        else:
            assert res is not None
            reasons[i] = f"that violates its linearized rows (by {-float(res[i].min()):.3g})"
    X = np.minimum(np.maximum(X, lb), ub)
    X[~usable] = np.nan
    return X, reasons
