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

__all__ = ["ROW_TOL", "BOX_TOL", "solve_checked", "validate_points", "clip_to_box"]

ROW_TOL = 1e-6
"""Relative tolerance of the check that an OPTIMAL point satisfies its own rows."""
BOX_TOL = 1e-6
"""Relative tolerance of the check that an OPTIMAL point lies in the box."""

_OPTIMAL = QPStatus.OPTIMAL
_count = np.count_nonzero

#: :func:`validate_points` and :func:`clip_to_box` work on a batch of at least ``_COLUMNS_FROM``
#: points with at most ``_COLUMNS_UP_TO`` variables (and rows) one column at a time.
_COLUMNS_FROM = 16
_COLUMNS_UP_TO = 4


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
    k, n = X.shape
    if k >= _COLUMNS_FROM and n <= _COLUMNS_UP_TO and A.shape[1] <= _COLUMNS_UP_TO:
        ok, rows_ok, res = _check_by_columns(X, A, b, lb, ub)
    else:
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
    X = clip_to_box(X, lb, ub)
    if _count(usable) != k:
        X[~usable] = np.nan
    return X, reasons


def clip_to_box(X: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> np.ndarray:
    """``minimum(maximum(X, lb), ub)`` for points X (k, n) and a box lb, ub (n,), as a new array.

    Many points with a few variables are clipped one variable at a time (the same numbers:
    numpy broadcasting a box of 2 or 3 over the short last axis is several times slower)."""
    k, n = X.shape
    if k < _COLUMNS_FROM or n > _COLUMNS_UP_TO or np.ndim(lb) != 1 or np.ndim(ub) != 1:
        return np.minimum(np.maximum(X, lb), ub)
    out = np.empty((k, n))
    for j in range(n):
        np.minimum(np.maximum(X[:, j], lb[j]), ub[j], out=out[:, j])
    return out


def _check_by_columns(
    X: np.ndarray, A: np.ndarray, b: np.ndarray, lb: np.ndarray, ub: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """The checks of :func:`validate_points` (``ok``, ``rows_ok``, the residuals) one variable and
    one row at a time: for a few variables numpy's reductions over such a short axis cost more
    than the arithmetic. The sums run left to right, as those reductions do for up to
    ``_COLUMNS_UP_TO`` terms, so every number and flag is the same."""
    k, n = X.shape
    lo = lb - BOX_TOL * (1 + np.abs(lb))
    hi = ub + BOX_TOL * (1 + np.abs(ub))
    ok = np.ones(k, dtype=bool)
    Xs = np.empty_like(X)
    for j in range(n):
        xj = X[:, j]
        fin = np.isfinite(xj)
        ok &= fin
        ok &= xj >= lo[j]
        ok &= xj <= hi[j]
        Xs[:, j] = np.where(fin, xj, 0.0)
    m = A.shape[1]
    if not (k and m):
        return ok, np.ones(k, dtype=bool), None
    ax = A[:, :, 0] * Xs[:, None, 0]
    mag = np.abs(A[:, :, 0]) * np.abs(Xs[:, None, 0])
    for j in range(1, n):
        ax = ax + A[:, :, j] * Xs[:, None, j]
        mag = mag + np.abs(A[:, :, j]) * np.abs(Xs[:, None, j])
    res = ax - b
    holds = res + ROW_TOL * (1.0 + np.abs(b) + mag) >= 0
    rows_ok = holds[:, 0].copy()
    for i in range(1, m):
        rows_ok &= holds[:, i]
    return ok, rows_ok, res
