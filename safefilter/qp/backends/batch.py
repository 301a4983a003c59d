"""Vectorized exact solver for a batch of small QPs (n ≤ 3 variables, same shape).

Every problem ``b`` of the batch is::

    minimize ½ xᵀ P_b x + q_bᵀ x   subject to   A_b x ≥ b_b,   lb_b ≤ x ≤ ub_b

It is the method of :mod:`safefilter.qp.backends.closed_form` (active-set
enumeration with the same exactness argument and the same tolerances), vectorized:
for each active-set size s = 0, 1, ..., n in turn, every candidate set of that size
of every problem not yet solved is evaluated at once in numpy (multipliers by
Cramer's rule), the dual-feasible (problem, set) pairs are checked for primal
feasibility, and each problem takes its first accepted set. The box is always part
of the candidate constraints (``K = m + 2n`` of them); infinite bounds are masked
out. Arrays are stored batch-last so that reductions over the short constraint
axis stay fast.

Sign convention of the duals: ``P x + q = Aᵀλ − μ`` with ``λ ≥ 0`` (rows) and
``μ = μ_upper − μ_lower`` (box), as for the scalar backends.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from itertools import combinations

import numpy as np

from safefilter.errors import InputError, SolverError
from safefilter.qp.backends._linalg import cofactors_3, solve_cofactors_3
from safefilter.qp.problem import QPStatus

__all__ = ["BatchQPSolution", "solve_batch", "STATUS_CODES", "status_code"]

#: ``STATUS_CODES[c]`` is the :class:`QPStatus` of the integer code ``c`` in
#: :attr:`BatchQPSolution.status`.
STATUS_CODES: tuple[QPStatus, ...] = tuple(QPStatus)
_CODE = {s: i for i, s in enumerate(STATUS_CODES)}
_OPT = _CODE[QPStatus.OPTIMAL]
_INFEAS = _CODE[QPStatus.INFEASIBLE]
_ERR = _CODE[QPStatus.SOLVER_ERROR]


def status_code(status: QPStatus) -> int:
    """The integer code of ``status`` used in :attr:`BatchQPSolution.status`."""
    return _CODE[status]


@dataclass
class BatchQPSolution:
    """Solutions of a batch of B QPs with n variables and m rows.

    Attributes
    ----------
    x : ndarray, shape (B, n)
        Minimizers; ``nan`` rows where the status is not OPTIMAL.
    status : ndarray of int8, shape (B,)
        Status codes; ``STATUS_CODES[code]`` is the :class:`QPStatus` (see
        :meth:`statuses`). OPTIMAL, INFEASIBLE, or SOLVER_ERROR (``P`` not positive
        definite) are the only ones this solver produces.
    active_rows : ndarray of bool, shape (B, m)
        Rows in the active set that defines the solution (``Aᵢ x = bᵢ`` there).
    objective : ndarray, shape (B,)
        ``½xᵀPx + qᵀx`` (``nan`` where not OPTIMAL).
    duals_rows : ndarray, shape (B, m)
        Row multipliers ``λ ≥ 0`` (``nan`` where not OPTIMAL).
    duals_box : ndarray, shape (B, n)
        Box multipliers ``μ`` (> 0 at an active upper bound, < 0 at an active lower
        bound; ``nan`` where not OPTIMAL).
    """

    x: np.ndarray
    status: np.ndarray
    active_rows: np.ndarray
    objective: np.ndarray
    duals_rows: np.ndarray
    duals_box: np.ndarray

    @property
    def ok(self) -> np.ndarray:
        """Bool array (B,): True where the status is OPTIMAL."""
        return self.status == _OPT

    def statuses(self) -> list[QPStatus]:
        """The statuses as :class:`QPStatus` values."""
        return [STATUS_CODES[c] for c in self.status.tolist()]


@lru_cache(maxsize=64)
def _subsets(K: int, s: int) -> np.ndarray:
    """All ``s``-subsets of ``range(K)`` as an int array (C, s)."""
    if s > K:
        return np.zeros((0, s), dtype=np.intp)
    return np.array(list(combinations(range(K), s)), dtype=np.intp).reshape(-1, s)


def _checked(name: str, arr, shape_one: tuple, shape_b: tuple) -> np.ndarray:
    """Validate P, lb or ub (checks run on the unbroadcast array) and broadcast it."""
    a = np.asarray(arr, dtype=np.float64)
    if a.shape != shape_one and a.shape != shape_b:
        raise InputError(f"{name} must have shape {shape_one} or {shape_b}, got {a.shape}")
    if name == "P":
        if not np.isfinite(a).all():
            raise InputError("solve_batch: P has non-finite entries")
        asym = np.abs(a - np.swapaxes(a, -1, -2)).max()
        if asym > 1e-12 + 1e-10 * np.abs(a).max():
            raise InputError("solve_batch: P must be symmetric")
    elif np.isnan(a).any():
        raise InputError("solve_batch: box bounds contain NaN")
    return np.broadcast_to(a, shape_b)


def _pd_inverse(P: np.ndarray, gt: float) -> tuple[np.ndarray, np.ndarray]:
    """Inverses of symmetric matrices stored batch-last, (n, n, B), and a mask (B,) of
    the positive definite ones (Sylvester's test with relative thresholds); the
    non-PD ones get the identity so the rest of the computation stays finite."""
    n = P.shape[0]
    p00 = P[0, 0]
    if n == 1:
        pd = p00 > 0.0
        return (1.0 / np.where(pd, p00, 1.0))[None, None], pd
    p01, p11 = P[0, 1], P[1, 1]
    m2 = p00 * p11 - p01 * p01
    pd = (p00 > 0.0) & (p11 > 0.0) & (m2 > gt * p00 * p11)
    if n == 2:
        d = np.where(pd, m2, 1.0)
        inv = np.empty_like(P)
        inv[0, 0] = np.where(pd, p11, 1.0) / d
        inv[1, 1] = np.where(pd, p00, 1.0) / d
        inv[0, 1] = inv[1, 0] = -np.where(pd, p01, 0.0) / d
        return inv, pd
    (a, b_, c), (_, d, e), (_, _, f) = P
    cof = [[d * f - e * e, c * e - b_ * f, b_ * e - c * d], [None, a * f - c * c, b_ * c - a * e], [None, None, m2]]
    det = a * cof[0][0] + b_ * cof[0][1] + c * cof[0][2]
    pd &= (f > 0.0) & (det > gt * a * d * f)
    det = np.where(pd, det, 1.0)
    inv = np.empty_like(P)
    eye = np.eye(3)
    for i in range(3):
        for j in range(i, 3):
            inv[i, j] = inv[j, i] = np.where(pd, cof[i][j] / det, eye[i, j])
    return inv, pd


def _solve_sets(Gs: list, r: list, gt: float):
    """Cramer's rule for batched small SPD systems ``G λ = r`` of size s ∈ {1,2,3}.

    ``Gs[i][j]`` and ``r[i]`` are arrays (C, B). Returns (list of λ arrays, ok mask)."""
    s = len(r)
    if s == 1:
        g = Gs[0][0]
        ok = g > 0.0
        return [r[0] / np.where(ok, g, 1.0)], ok
    if s == 2:
        a, b_, c = Gs[0][0], Gs[0][1], Gs[1][1]
        d = a * c - b_ * b_
        ok = d > gt * a * c
        d = np.where(ok, d, 1.0)
        return [(c * r[0] - b_ * r[1]) / d, (a * r[1] - b_ * r[0]) / d], ok
    a, d, f = Gs[0][0], Gs[1][1], Gs[2][2]
    cof, det = cofactors_3(a, Gs[0][1], Gs[0][2], d, Gs[1][2], f)
    ok = det > gt * a * d * f
    return solve_cofactors_3(cof, np.where(ok, det, 1.0), r), ok


def solve_batch(
    P,
    q,
    A,
    b,
    lb=None,
    ub=None,
    *,
    feas_tol: float = 1e-9,
    dual_tol: float = 1e-9,
    degen_tol: float = 1e-14,
) -> BatchQPSolution:
    """Solve B QPs of the same shape (n ≤ 3 variables, m rows) exactly, vectorized.

    Parameters
    ----------
    P : array, shape (n, n) or (B, n, n)
        Symmetric positive definite cost matrices (one shared, or one per problem).
    q : array, shape (B, n)
        Linear costs.
    A : array, shape (B, m, n)
        Rows ``A x ≥ b``; ``m`` may be 0.
    b : array, shape (B, m)
        Row lower bounds.
    lb, ub : array, shape (n,) or (B, n), optional
        Box bounds (``±inf`` allowed); None means unbounded.
    feas_tol, dual_tol, degen_tol : float
        Tolerances, as in :class:`~safefilter.qp.backends.closed_form.ClosedFormSolver`.

    Returns
    -------
    BatchQPSolution

    Raises
    ------
    SolverError
        If n > 3.
    InputError
        On wrong shapes, non-finite data, NaN or empty box, or non-symmetric P.
    """
    q = np.asarray(q, dtype=np.float64)
    if q.ndim != 2:
        raise InputError(f"q must have shape (B, n), got {q.shape}")
    B, n = q.shape
    if not 1 <= n <= 3:
        raise SolverError(f"solve_batch handles 1..3 variables, got n={n}; use 'osqp' or 'clarabel'")
    A = np.asarray(A, dtype=np.float64)
    if A.ndim != 3 or A.shape[0] != B or A.shape[2] != n:
        raise InputError(f"A must have shape (B={B}, m, n={n}), got {A.shape}")
    m = A.shape[1]
    b = np.asarray(b, dtype=np.float64)
    if b.shape != (B, m):
        raise InputError(f"b must have shape ({B}, {m}), got {b.shape}")
    P = _checked("P", P, (n, n), (B, n, n))
    lb = _checked("lb", np.full(n, -np.inf) if lb is None else lb, (n,), (B, n))
    ub = _checked("ub", np.full(n, np.inf) if ub is None else ub, (n,), (B, n))
    if (lb > ub).any() or (lb == np.inf).any() or (ub == -np.inf).any():
        raise InputError("solve_batch: empty box (lb > ub, lb = +inf or ub = -inf)")
    for name, arr in (("q", q), ("A", A), ("b", b)):
        if not np.isfinite(arr).all():
            raise InputError(f"solve_batch: {name} has non-finite entries")

    gt = degen_tol
    # Internally every array is batch-last, (..., B): reductions over the short
    # constraint axis are then fast slab operations.
    PT = np.moveaxis(P, 0, -1)  # (n, n, B)
    Pinv, pd = _pd_inverse(PT, gt)
    qT = q.T  # (n, B)
    x0 = -sum(Pinv[:, j] * qT[j] for j in range(n))  # (n, B)

    # all K = m + 2n constraints aₖᵀx ≥ dₖ: rows, then x ≥ lb, then −x ≥ −ub
    K = m + 2 * n
    AT = np.moveaxis(A, 0, -1)  # (m, n, B)
    CT = np.zeros((K, n, B))
    CT[:m] = AT
    for j in range(n):
        CT[m + j, j] = 1.0
        CT[m + n + j, j] = -1.0
    lbT = np.ascontiguousarray(lb.T)  # (n, B)
    ubT = np.ascontiguousarray(ub.T)
    bT = np.ascontiguousarray(b.T)  # (m, B)
    d = np.concatenate([bT, lbT, -ubT], axis=0)  # (K, B)
    fin = np.isfinite(d)
    d0 = np.where(fin, d, 0.0)
    W = sum(CT[:, j, None, :] * Pinv[None, j] for j in range(n))  # (K, n, B): P⁻¹aₖ
    Wc = np.ascontiguousarray(np.swapaxes(W, 0, 1))  # (n, K, B)
    G = sum(W[:, None, i] * CT[None, :, i] for i in range(n))  # (K, K, B): aᵢᵀP⁻¹aⱼ
    r = np.where(fin, d0 - sum(CT[:, i] * x0[i] for i in range(n)), 0.0)  # (K, B)
    thr = np.where(fin, feas_tol * (1.0 + np.abs(d0)), np.inf)  # (K, B)
    lo = lbT - thr[m : m + n]  # box with its tolerance, (n, B)
    hi = ubT + thr[m + n :]
    row_thr = -thr[:m]

    xT = x0.copy()
    lam_full = np.zeros((K, B))
    act_full = np.zeros((K, B), dtype=bool)
    done = ~pd | (r <= thr).all(axis=0)  # size 0: x0 is feasible (or P is bad)
    for s in range(1, n + 1):
        todo = np.flatnonzero(~done)
        if todo.size == 0:
            break
        idx = _subsets(K, s)  # (C, s)
        if idx.shape[0] == 0:
            break
        # the problems still open (np.take keeps the batch axis contiguous), and
        # their candidate active sets of size s
        G_t, Wc_t, r_t, fin_t, x0_t, lo_t, hi_t = (np.take(arr, todo, axis=-1) for arr in (G, Wc, r, fin, x0, lo, hi))
        cols = [idx[:, i] for i in range(s)]
        Gs = [[G_t[cols[i], cols[j]] for j in range(s)] for i in range(s)]  # (C, B_t)
        lams, ok = _solve_sets(Gs, [r_t[c] for c in cols], gt)
        tol = -dual_tol * (1.0 + sum(np.abs(l) for l in lams))
        for i in range(s):
            ok &= lams[i] >= tol
            ok &= fin_t[cols[i]]
        # only the dual-feasible (problem, candidate) pairs go on, ordered by problem
        # then candidate, so the first feasible one per problem is easy to pick
        pb, pc = np.nonzero(ok.T)
        if pb.size == 0:
            continue
        lam_p = [lams[i][pc, pb] for i in range(s)]  # (N,)
        mem_p = [cols[i][pc] for i in range(s)]
        x = [x0_t[c, pb] + sum(lam_p[i] * Wc_t[c, mem_p[i], pb] for i in range(s)) for c in range(n)]
        feas = np.ones(pb.size, dtype=bool)
        for c in range(n):
            feas &= x[c] >= lo_t[c, pb]
            feas &= x[c] <= hi_t[c, pb]
        if m:
            ob = todo[pb]
            A_p, b_p, t_p = (np.take(arr, ob, axis=-1) for arr in (AT, bT, row_thr))  # (m, n, N), (m, N)
            for i in range(m):
                feas &= sum(A_p[i, c] * x[c] for c in range(n)) - b_p[i] >= t_p[i]
        hit = np.flatnonzero(feas)
        if hit.size == 0:
            continue
        ph = pb[hit]
        first = hit[np.r_[True, ph[1:] != ph[:-1]]]  # the first feasible candidate per problem
        bs = todo[pb[first]]
        for c in range(n):
            xT[c, bs] = x[c][first]
        for i in range(s):
            k = mem_p[i][first]
            lam_full[k, bs] = np.maximum(lam_p[i][first], 0.0)
            act_full[k, bs] = True
        done[bs] = True

    status = np.full(B, _INFEAS, dtype=np.int8)
    status[done] = _OPT
    status[~pd] = _ERR
    good = status == _OPT
    x = np.minimum(np.maximum(xT.T, lb), ub)
    obj = 0.5 * np.einsum("bi,bij,bj->b", x, P, x) + np.einsum("bi,bi->b", q, x)
    duals_rows = lam_full[:m].T.copy()
    duals_box = (lam_full[m + n :] - lam_full[m : m + n]).T.copy()
    bad = ~good
    x[bad] = np.nan
    obj[bad] = np.nan
    duals_rows[bad] = np.nan
    duals_box[bad] = np.nan
    active = act_full[:m].T & good[:, None]
    return BatchQPSolution(
        x=x,
        status=status,
        active_rows=active,
        objective=obj,
        duals_rows=duals_rows,
        duals_box=duals_box,
    )
