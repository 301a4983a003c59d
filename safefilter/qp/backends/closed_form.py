"""Exact active-set enumeration for QPs with at most 3 variables, in plain Python.

Problem (see :mod:`safefilter.qp.problem`)::

    minimize ½ xᵀ P x + qᵀ x   subject to   A x ≥ b,   lb ≤ x ≤ ub

with ``P`` symmetric positive definite. The box bounds that are finite are treated
as extra rows (``xⱼ ≥ lbⱼ`` and ``−xⱼ ≥ −ubⱼ``); call all ``K`` of them "constraints"
with normals ``aₖ`` and right-hand sides ``bₖ``.

Method
------
Let ``x₀ = −P⁻¹q`` (the unconstrained minimizer), ``wₖ = P⁻¹aₖ``,
``Gᵢⱼ = aᵢᵀP⁻¹aⱼ`` (the Gram matrix of the normals in the metric of ``P⁻¹``) and
``rₖ = bₖ − aₖᵀx₀`` (how much ``x₀`` violates constraint ``k``). For an active set
``S`` the equality-constrained minimizer is ``x_S = x₀ + Σ_{k∈S} λₖ wₖ`` with
``G_SS λ = r_S``. A candidate ``S`` is accepted when ``λ ≥ 0`` and ``x_S``
satisfies every constraint: then ``x_S`` satisfies the KKT conditions of the full
problem, which are sufficient for a convex QP, so it is *the* (unique) minimizer.

Why the enumeration is exact (and why "no candidate" means INFEASIBLE): if the
feasible set is nonempty, the strictly convex QP has a unique minimizer ``x*``, and
since the constraints are linear the KKT conditions hold there:
``P x* + q = Σ λₖ aₖ`` over active ``k`` with ``λ ≥ 0``. By Carathéodory's theorem
for cones, ``P x* + q`` is a nonnegative combination of a *linearly independent*
subset ``S`` of the active normals, so ``|S| ≤ n`` and ``G_SS`` is nonsingular.
That ``S`` is one of the enumerated candidates and yields ``x*``. Moreover, unless
``x* = x₀``, ``S`` contains a constraint with ``rₖ > 0`` (from ``λᵀG_SSλ = λᵀr_S > 0``),
so only sets containing a constraint violated at ``x₀`` are enumerated. Sets whose
normals are (numerically) linearly dependent -- parallel or duplicate rows,
``lbⱼ``/``ubⱼ`` of the same variable -- are skipped; by the argument above that
loses nothing. Hence: feasible ⇔ some candidate is accepted, and the search
reports ``INFEASIBLE`` exactly when none is.

Tolerances
----------
``feas_tol`` (default 1e-9): a constraint counts as satisfied when
``aₖᵀx − bₖ ≥ −feas_tol·(1 + |bₖ|)``. ``dual_tol`` (default 1e-9): a multiplier is
accepted when ``λₖ ≥ −dual_tol·(1 + Σ|λ|)``; accepted multipliers are clipped at 0.
``degen_tol`` (default 1e-14): an active set is skipped as linearly dependent when
``det G_SS ≤ degen_tol · Π (G_SS)ᵢᵢ`` (for two normals: sin² of their angle in the
``P⁻¹`` metric); ``P`` is rejected as not positive definite by the same relative
test on its leading minors. The returned ``x`` is clipped into the box (it moves
by at most ``feas_tol``-sized amounts).

Sign convention of the duals: ``P x + q = Aᵀλ − μ`` (see
:mod:`safefilter.qp.backends._common`).

Cost: sets of size 0, 1, 2, ... are tried in this order with early exit; the
common filter cases (nominal command feasible, one barrier active) cost one or
two candidate checks. The worst case (INFEASIBLE) tries every set:
``O(K^n · K)`` float operations.
"""

from __future__ import annotations

import math
from itertools import chain, combinations

import numpy as np

from safefilter.errors import SolverError
from safefilter.qp.backends._common import Backend
from safefilter.qp.backends._linalg import cofactors_3, solve_cofactors_3
from safefilter.qp.backends.batch import BatchQPSolution, solve_batch
from safefilter.qp.capabilities import SolverCapabilities
from safefilter.qp.problem import QP, QPSolution, QPStatus

__all__ = ["ClosedFormSolver", "MAX_VARIABLES", "solve_batch", "BatchQPSolution"]

MAX_VARIABLES = 3
_INF = math.inf
_NOT_PD = "not_pd"


class ClosedFormSolver(Backend):
    """Exact QP solver for ``n ≤ 3`` variables by active-set enumeration.

    Stateless apart from its tolerances; plain-Python floats (no numpy inside the
    search). See the module docstring for the method, the exactness argument and
    the tolerances.

    Parameters
    ----------
    feas_tol : float
        Relative primal feasibility tolerance (default 1e-9).
    dual_tol : float
        Relative tolerance on the sign of the multipliers (default 1e-9).
    degen_tol : float
        Relative determinant threshold for linearly dependent active normals and for
        the positive definiteness of ``P`` (default 1e-14).

    Raises
    ------
    SolverError
        From :meth:`solve` when the QP has more than 3 variables (or none).
    """

    name = "closed_form"
    capabilities = SolverCapabilities(max_variables=MAX_VARIABLES, lists=True, batch=True)

    def __init__(self, *, feas_tol: float = 1e-9, dual_tol: float = 1e-9, degen_tol: float = 1e-14):
        self.feas_tol = float(feas_tol)
        self.dual_tol = float(dual_tol)
        self.degen_tol = float(degen_tol)
        # the n = 2 search's pieces that depend on P and the box only, for the last (P, lb, ub)
        # seen (compared by value): a filter solves every QP with the same P and box
        self._frame_2: tuple | None = None

    def __repr__(self) -> str:
        return f"ClosedFormSolver(feas_tol={self.feas_tol}, dual_tol={self.dual_tol}, degen_tol={self.degen_tol})"

    def _check(self, qp: QP) -> None:
        n = qp.q.shape[0]
        if not 1 <= n <= MAX_VARIABLES:
            raise SolverError(
                f"closed_form solves QPs with 1..{MAX_VARIABLES} variables, got n={n}; "
                "use 'osqp' or 'clarabel' for larger problems"
            )

    def _solve(self, qp: QP) -> QPSolution:
        P = qp.P.tolist()
        q = qp.q.tolist()
        lb = qp.lb.tolist()
        ub = qp.ub.tolist()
        res = self._search(P, q, qp.A.tolist(), qp.b.tolist(), lb, ub)
        if isinstance(res, QPSolution):
            return res
        y, active, box_map, tried = res
        if y is None:
            return QPSolution(x=None, status=QPStatus.INFEASIBLE, iterations=tried)
        return _assemble(y, active, box_map, P, q, lb, ub, len(q), qp.b.shape[0], tried)

    def _search(self, P: list, q: list, A: list, b: list, lb: list, ub: list):
        """Checks and the active-set search on plain lists: a failed :class:`QPSolution`
        or ``(y, active, box_map, tried)`` (``y`` None when infeasible)."""
        n = len(q)
        total = sum(q) + sum(b) + sum(map(sum, P)) + sum(map(sum, A))
        if total - total != 0.0:  # nan or inf somewhere
            return _error("non-finite QP data (P, q, A or b)")
        for v in lb + ub:
            if v != v:
                return _error("QP box bounds contain NaN")
        if _INF in lb or -_INF in ub:  # only a QP built by hand gets here (QP.build rejects it)
            return QPSolution(x=None, status=QPStatus.INFEASIBLE, info={"message": "lb = +inf or ub = -inf"})
        if n == 2:
            res = _enumerate_2(self._frame_for(P, lb, ub), q, A, b, self.feas_tol, self.dual_tol, self.degen_tol)
        else:
            res = _enumerate(P, q, A, b, lb, ub, n, self.feas_tol, self.dual_tol, self.degen_tol)
        if res is _NOT_PD:
            return _error("P is not positive definite (closed_form needs a strictly convex QP)")
        return res

    def _frame_for(self, P: list, lb: list, ub: list) -> tuple | str:
        """:func:`_frame_2` of (P, lb, ub), kept for the next call with equal values (the numbers
        are the same as computed anew: the cache changes no result)."""
        kept = self._frame_2
        if kept is not None and kept[0] == P and kept[1] == lb and kept[2] == ub:
            return kept[3]
        frame = _frame_2(P, lb, ub, self.feas_tol, self.degen_tol)
        self._frame_2 = ([row[:] for row in P], lb[:], ub[:], frame)
        return frame

    def solve_lists(self, P: list, q: list, A: list, b: list, lb: list, ub: list) -> tuple[list | None, QPStatus, str]:
        """:meth:`solve` on plain-Python data, without building numpy arrays (the filter's fast path).

        Parameters
        ----------
        P : list of n lists of n floats
        q : list of n floats
        A : list of m lists of n floats
            Rows ``A x ≥ b``.
        b : list of m floats
        lb, ub : lists of n floats (±inf allowed)

        Returns
        -------
        x : list of n floats or None
            The minimizer clipped into the box (the same numbers as ``solve(QP(...)).x``),
            None unless the status is OPTIMAL.
        status : QPStatus
        message : str
            Why a solve failed ("" otherwise).
        """
        n = len(q)
        if not 1 <= n <= MAX_VARIABLES:
            raise SolverError(f"closed_form solves QPs with 1..{MAX_VARIABLES} variables, got n={n}")
        try:
            res = self._search(P, q, A, b, lb, ub)
        except (KeyboardInterrupt, SystemExit, GeneratorExit):
            raise
        except Exception as exc:  # noqa: BLE001 - as Backend.solve: a failure is a status
            return None, QPStatus.SOLVER_ERROR, f"{type(exc).__name__}: {exc}"
        if isinstance(res, QPSolution):
            return None, res.status, res.info.get("message", "")
        y = res[0]
        if y is None:
            return None, QPStatus.INFEASIBLE, ""
        x = [hi if v > hi else lo if v < lo else v for v, lo, hi in zip(y, lb, ub)]
        return x, QPStatus.OPTIMAL, ""

    def solve_batch(self, P, q, A, b, lb=None, ub=None) -> BatchQPSolution:
        """Many QPs of one shape at once, exactly (:func:`~safefilter.qp.backends.batch.solve_batch`
        with this solver's tolerances)."""
        return solve_batch(P, q, A, b, lb, ub, feas_tol=self.feas_tol, dual_tol=self.dual_tol, degen_tol=self.degen_tol)


def _error(message: str) -> QPSolution:
    return QPSolution(x=None, status=QPStatus.SOLVER_ERROR, info={"message": message})


def _assemble(y, active, box_map, P, q, lb, ub, n, m, tried) -> QPSolution:
    """Clip into the box, scatter the multipliers, build the solution."""
    if n == 2:
        y0, y1 = y
        l0, l1 = lb
        u0, u1 = ub
        x0 = u0 if y0 > u0 else (l0 if y0 < l0 else y0)
        x1 = u1 if y1 > u1 else (l1 if y1 < l1 else y1)
        x = [x0, x1]
        (p00, p01), (_, p11) = P
        obj = 0.5 * (p00 * x0 * x0 + 2.0 * p01 * x0 * x1 + p11 * x1 * x1) + q[0] * x0 + q[1] * x1
    else:
        x = [min(max(y[j], lb[j]), ub[j]) for j in range(n)]
        obj = 0.0
        for i in range(n):
            row = P[i]
            obj += x[i] * (0.5 * sum(row[j] * x[j] for j in range(n)) + q[i])
    lam = [0.0] * m
    mu = [0.0] * n
    for k, l in active:
        if l < 0.0:
            l = 0.0
        if k < m:
            lam[k] = l
        else:
            j, sign = box_map[k - m]
            mu[j] += sign * l
    return QPSolution(
        x=np.array(x),
        status=QPStatus.OPTIMAL,
        objective=obj,
        duals_rows=np.array(lam),
        duals_box=np.array(mu),
        iterations=tried,
    )


def _box_constraints(lb, ub, n):
    """Finite box bounds as ``(normal, rhs)`` rows plus ``(variable, sign of μ)``."""
    rows, box_map = [], []
    for j in range(n):
        if lb[j] > -_INF:
            e = [0.0] * n
            e[j] = 1.0
            rows.append((e, lb[j]))
            box_map.append((j, -1.0))
        if ub[j] < _INF:
            e = [0.0] * n
            e[j] = -1.0
            rows.append((e, -ub[j]))
            box_map.append((j, 1.0))
    return rows, box_map


# ----------------------------------------------------------------------------- n = 2


def _frame_2(P, lb, ub, ft, gt):
    """What the n = 2 search needs of ``P`` and the box alone: ``(i00, i01, i11, box, W0, W1, G,
    box_map)`` — ``P⁻¹``, the finite box bounds as constraints ``(a0, a1, b, negative tolerance)``
    with their ``wₖ = P⁻¹aₖ`` and ``Gₖₖ`` — or ``_NOT_PD``."""
    (p00, p01), (_, p11) = P
    det = p00 * p11 - p01 * p01
    if not (p00 > 0.0 and p11 > 0.0 and det > gt * p00 * p11):
        return _NOT_PD
    i00 = p11 / det
    i01 = -p01 / det
    i11 = p00 / det
    box = []
    box_map = []
    l0, l1 = lb
    u0, u1 = ub
    if l0 > -_INF:
        box.append((1.0, 0.0, l0, -ft * (1.0 + abs(l0))))
        box_map.append((0, -1.0))
    if u0 < _INF:
        box.append((-1.0, 0.0, -u0, -ft * (1.0 + abs(u0))))
        box_map.append((0, 1.0))
    if l1 > -_INF:
        box.append((0.0, 1.0, l1, -ft * (1.0 + abs(l1))))
        box_map.append((1, -1.0))
    if u1 < _INF:
        box.append((0.0, -1.0, -u1, -ft * (1.0 + abs(u1))))
        box_map.append((1, 1.0))
    W0 = [i00 * c[0] + i01 * c[1] for c in box]
    W1 = [i01 * c[0] + i11 * c[1] for c in box]
    G = [c[0] * w0 + c[1] * w1 for c, w0, w1 in zip(box, W0, W1)]
    return i00, i01, i11, box, W0, W1, G, box_map


def _enumerate_2(frame, q, A, b, ft, dt, gt):
    """Fast path for two variables, on the :func:`_frame_2` of P and the box; returns
    ``(x, active, box_map, tried)``, ``x`` None when infeasible, or ``_NOT_PD``."""
    if frame is _NOT_PD:
        return _NOT_PD
    i00, i01, i11, box, box_W0, box_W1, box_G, box_map = frame
    q0, q1 = q
    x0 = -(i00 * q0 + i01 * q1)
    x1 = -(i01 * q0 + i11 * q1)

    # constraints (a0, a1, b, negative tolerance): the rows, then the box
    rows = [(a0, a1, bk, -ft * (1.0 + abs(bk))) for (a0, a1), bk in zip(A, b)]
    cons = rows + box if box else rows

    # size 0: the unconstrained minimizer
    R = [bk - a0 * x0 - a1 * x1 for a0, a1, bk, _ in cons]
    feasible0 = True
    viol = []
    for k, rk in enumerate(R):
        if rk > 0.0:
            viol.append(k)
            if rk > -cons[k][3]:
                feasible0 = False
    if feasible0:
        return (x0, x1), (), box_map, 1

    W0 = [i00 * c[0] + i01 * c[1] for c in rows] + box_W0
    W1 = [i01 * c[0] + i11 * c[1] for c in rows] + box_W1
    G = [c[0] * w0 + c[1] * w1 for c, w0, w1 in zip(rows, W0, W1)] + box_G
    viol = [k for k in viol if G[k] > 0.0]  # a zero row can never be active
    if len(viol) > 1:
        viol.sort(key=lambda k: -R[k] * R[k] / G[k])
    tried = 1

    # size 1: projection onto one violated constraint; remember, for each, the
    # constraint it violates most (in the metric of P) as the likely partner
    partner = []
    for k in viol:
        tried += 1
        lam = R[k] / G[k]
        y0 = x0 + lam * W0[k]
        y1 = x1 + lam * W1[k]
        worst, worst_j = 0.0, -1
        for j, (a0, a1, bk, t) in enumerate(cons):
            sj = a0 * y0 + a1 * y1 - bk
            if sj < t:
                v = sj * sj / G[j] if G[j] > 0.0 else _INF
                if v > worst:
                    worst, worst_j = v, j
        if worst_j < 0:
            return (y0, y1), ((k, lam),), box_map, tried
        partner.append(worst_j)

    # size 2: vertices; each pair contains at least one violated constraint.
    # The likely pairs (k, partner of k) go first, then every other pair.
    seen = set()

    def vertex(i, j):
        gi, gj = G[i], G[j]
        gij = cons[i][0] * W0[j] + cons[i][1] * W1[j]
        d = gi * gj - gij * gij
        if d <= gt * gi * gj:
            return None  # parallel normals
        ri, rj = R[i], R[j]
        li = (gj * ri - gij * rj) / d
        lj = (gi * rj - gij * ri) / d
        tol = -dt * (1.0 + abs(li) + abs(lj))
        if li < tol or lj < tol:
            return None
        y0 = x0 + li * W0[i] + lj * W0[j]
        y1 = x1 + li * W1[i] + lj * W1[j]
        for a0, a1, bk, t in cons:
            if a0 * y0 + a1 * y1 - bk < t:
                return None
        return (y0, y1), ((i, li), (j, lj))

    # the violated constraints' likely partners first, then every pair with a violated one
    K = len(cons)
    pairs = chain(zip(viol, partner), ((i, j) for i in viol for j in range(K) if j != i))
    for i, j in pairs:
        key = (i, j) if i < j else (j, i)
        if key in seen:
            continue
        seen.add(key)
        tried += 1
        hit = vertex(i, j)
        if hit is not None:
            return hit[0], hit[1], box_map, tried
    return None, (), box_map, tried


# ----------------------------------------------------------------------------- n ≤ 3


def _inv_pd(P, n, gt):
    """Inverse of a small symmetric matrix, or None unless positive definite
    (Sylvester's criterion with relative thresholds)."""
    if n == 1:
        p = P[0][0]
        return [[1.0 / p]] if p > 0.0 else None
    if n == 2:
        (a, b_), (_, c) = P
        d = a * c - b_ * b_
        if not (a > 0.0 and c > 0.0 and d > gt * a * c):
            return None
        return [[c / d, -b_ / d], [-b_ / d, a / d]]
    (a, b_, c), (_, d, e), (_, _, f) = P
    m2 = a * d - b_ * b_
    # cofactors
    c00 = d * f - e * e
    c01 = c * e - b_ * f
    c02 = b_ * e - c * d
    c11 = a * f - c * c
    c12 = b_ * c - a * e
    c22 = m2
    det = a * c00 + b_ * c01 + c * c02
    if not (a > 0.0 and d > 0.0 and f > 0.0 and m2 > gt * a * d and det > gt * a * d * f):
        return None
    return [
        [c00 / det, c01 / det, c02 / det],
        [c01 / det, c11 / det, c12 / det],
        [c02 / det, c12 / det, c22 / det],
    ]


def _solve_gram(G, r, gt):
    """Solve the small SPD system ``G λ = r`` (size 1..3) by Cramer's rule; None when
    ``det G ≤ gt · Π Gᵢᵢ`` (linearly dependent normals)."""
    s = len(r)
    if s == 1:
        g = G[0][0]
        return [r[0] / g] if g > 0.0 else None
    if s == 2:
        (a, b_), (_, c) = G
        d = a * c - b_ * b_
        if d <= gt * a * c:
            return None
        return [(c * r[0] - b_ * r[1]) / d, (a * r[1] - b_ * r[0]) / d]
    (a, _, _), (_, d, _), (_, _, f) = G
    cof, det = cofactors_3(G[0][0], G[0][1], G[0][2], G[1][1], G[1][2], G[2][2])
    if det <= gt * a * d * f:
        return None
    return solve_cofactors_3(cof, det, r)


def _enumerate(P, q, A, b, lb, ub, n, ft, dt, gt):
    """General path for ``n ∈ {1, 2, 3}``; same contract as :func:`_enumerate_2`."""
    Pinv = _inv_pd(P, n, gt)
    if Pinv is None:
        return _NOT_PD
    rng = range(n)
    x0 = [-sum(Pinv[i][j] * q[j] for j in rng) for i in rng]
    box_rows, box_map = _box_constraints(lb, ub, n)
    normals = [list(a) for a in A] + [e for e, _ in box_rows]
    rhs = list(b) + [bk for _, bk in box_rows]
    tols = [-ft * (1.0 + abs(bk)) for bk in rhs]
    K = len(rhs)

    def feasible(y):
        for a, bk, t in zip(normals, rhs, tols):
            if sum(a[c] * y[c] for c in rng) - bk < t:
                return False
        return True

    R = [bk - sum(a[c] * x0[c] for c in rng) for a, bk in zip(normals, rhs)]
    if all(rk <= -t for rk, t in zip(R, tols)):
        return x0, (), box_map, 1
    W = [[sum(Pinv[i][c] * a[c] for c in rng) for i in rng] for a in normals]
    Gd = [sum(a[c] * w[c] for c in rng) for a, w in zip(normals, W)]
    viol = [k for k in range(K) if R[k] > 0.0 and Gd[k] > 0.0]  # a zero row can never be active
    viol.sort(key=lambda k: -R[k] * R[k] / Gd[k])
    vset = set(viol)
    tried = 1
    for s in range(1, min(n, K) + 1):
        if s == 1:
            sets = ((k,) for k in viol)
        else:
            sets = (S for S in combinations(range(K), s) if not vset.isdisjoint(S))
        for S in sets:
            tried += 1
            Gs = [[sum(normals[i][c] * W[j][c] for c in rng) for j in S] for i in S]
            lam = _solve_gram(Gs, [R[i] for i in S], gt)
            if lam is None:
                continue
            tol = -dt * (1.0 + sum(abs(v) for v in lam))
            if any(v < tol for v in lam):
                continue
            y = [x0[c] + sum(lam[t] * W[S[t]][c] for t in range(s)) for c in rng]
            if feasible(y):
                return y, tuple(zip(S, lam)), box_map, tried
    return None, (), box_map, tried
