"""Clarabel backend through its native API (``clarabel.DefaultSolver``).

Clarabel solves ``min ½xᵀPx + qᵀx  s.t.  A_c x + s = b_c,  s ∈ K``. The QP
``A x ≥ b,  lb ≤ x ≤ ub`` is encoded with one nonnegative cone over::

    −A x + s = −b              (m rows)
     xⱼ + s = ubⱼ              (finite upper bounds only)
    −xⱼ + s = −lbⱼ             (finite lower bounds only)

Infinite bounds get no row (Clarabel has no "infinite" right-hand side once its
presolve is off), so the structure depends on ``(n, m)`` and on which bounds are
finite; that tuple keys the cached solver.

Updating: Clarabel ≥ 0.9 (here 0.11) can update ``P``, ``q``, ``A`` and ``b`` of a
built solver in place (``DefaultSolver.update(P=..., q=..., A=..., b=...)``, matrix
values given as the vector of stored nonzeros) provided presolve is off and no
structural zeros were dropped. This backend therefore disables presolve, keeps
explicit zeros (``input_sparse_dropzeros=False``), stores *dense* patterns (every
entry of ``triu(P)`` and of ``A``), and updates only what changed since the last
call of the same structure. Clarabel is an interior-point method: it always starts
from its own initial point (no warm start), so what is saved is the setup
(allocation, symbolic factorization), not iterations. If ``is_data_update_allowed()``
ever says no, the solver is rebuilt.

Tolerances: ``tol_gap_abs = tol_gap_rel = tol_feas = 1e-10`` (Clarabel's defaults of
1e-8 leave errors up to ~5e-6 in ``x`` on random 3-variable problems with weakly
active constraints; 1e-10 brings them below 1e-7 for about one extra iteration),
infeasibility tolerances at Clarabel's defaults (1e-8). The tests check 1e-6
against the exact closed form. Override any ``clarabel.DefaultSettings`` attribute
by keyword.

Duals: Clarabel's ``z ≥ 0`` satisfies ``P x + q + A_cᵀ z = 0``; the row multipliers
are ``λ = z[:m]`` and the box multipliers ``μ = z_upper − z_lower``, i.e.
``P x + q = Aᵀλ − μ``.

Statuses: Solved → OPTIMAL; AlmostSolved, InsufficientProgress → INACCURATE;
PrimalInfeasible, AlmostPrimalInfeasible → INFEASIBLE; MaxIterations →
ITERATION_LIMIT; MaxTime → TIME_LIMIT; DualInfeasible, AlmostDualInfeasible,
NumericalError, CallbackTerminated, Unsolved → SOLVER_ERROR.
"""

from __future__ import annotations

import numpy as np

from safefilter.errors import ConfigError
from safefilter.qp.backends._common import Backend
from safefilter.qp.problem import QP, QPSolution, QPStatus

__all__ = ["ClarabelSolver", "DEFAULT_SETTINGS"]

DEFAULT_SETTINGS: dict = {
    "verbose": False,
    "presolve_enable": False,
    "input_sparse_dropzeros": False,
    "chordal_decomposition_enable": False,
    "tol_gap_abs": 1e-10,
    "tol_gap_rel": 1e-10,
    "tol_feas": 1e-10,
}

_STATUS_BY_NAME = {
    "Solved": QPStatus.OPTIMAL,
    "AlmostSolved": QPStatus.INACCURATE,
    "InsufficientProgress": QPStatus.INACCURATE,
    "PrimalInfeasible": QPStatus.INFEASIBLE,
    "AlmostPrimalInfeasible": QPStatus.INFEASIBLE,
    "MaxIterations": QPStatus.ITERATION_LIMIT,
    "MaxTime": QPStatus.TIME_LIMIT,
    "DualInfeasible": QPStatus.SOLVER_ERROR,
    "AlmostDualInfeasible": QPStatus.SOLVER_ERROR,
    "NumericalError": QPStatus.SOLVER_ERROR,
    "CallbackTerminated": QPStatus.SOLVER_ERROR,
    "Unsolved": QPStatus.SOLVER_ERROR,
}


class _Structure:
    """Dense CSC patterns of ``triu(P)`` and of the stacked constraint matrix for one
    ``(n, m, finite lb, finite ub)``."""

    def __init__(self, n: int, m: int, fin_lb: np.ndarray, fin_ub: np.ndarray):
        from scipy import sparse

        self.sparse = sparse
        self.n, self.m = n, m
        self.iu = np.flatnonzero(fin_ub)
        self.il = np.flatnonzero(fin_lb)
        nu, nl = self.iu.size, self.il.size
        self.rows = m + nu + nl
        # triu(P), column by column
        self.p_rows = np.concatenate([np.arange(j + 1) for j in range(n)])
        self.p_cols = np.concatenate([np.full(j + 1, j) for j in range(n)])
        self.p_indptr = np.concatenate([[0], np.cumsum(np.arange(1, n + 1))]).astype(np.int64)
        # constraint matrix, column j: rows 0..m-1 (−A), then its ub row, then its lb row
        indices: list[int] = []
        data: list[float] = []
        a_pos: list[np.ndarray] = []
        indptr = [0]
        ub_row = {int(j): m + t for t, j in enumerate(self.iu)}
        lb_row = {int(j): m + nu + t for t, j in enumerate(self.il)}
        for j in range(n):
            a_pos.append(len(data) + np.arange(m))
            indices.extend(range(m))
            data.extend([0.0] * m)
            if j in ub_row:
                indices.append(ub_row[j])
                data.append(1.0)
            if j in lb_row:
                indices.append(lb_row[j])
                data.append(-1.0)
            indptr.append(len(data))
        self.a_indices = np.array(indices, dtype=np.int64)
        self.a_indptr = np.array(indptr, dtype=np.int64)
        self.a_template = np.array(data, dtype=np.float64)
        self.a_pos = np.concatenate(a_pos).astype(np.intp) if m else np.zeros(0, dtype=np.intp)

    def p_data(self, P: np.ndarray) -> np.ndarray:
        return P[self.p_rows, self.p_cols]

    def a_data(self, A: np.ndarray) -> np.ndarray:
        data = self.a_template.copy()
        data[self.a_pos] = -A.T.reshape(-1)
        return data

    def rhs(self, b: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> np.ndarray:
        return np.concatenate([-b, ub[self.iu], -lb[self.il]])

    def p_csc(self, P: np.ndarray):
        return self.sparse.csc_matrix(
            (self.p_data(P), self.p_rows.astype(np.int64), self.p_indptr), shape=(self.n, self.n)
        )

    def a_csc(self, A: np.ndarray):
        return self.sparse.csc_matrix((self.a_data(A), self.a_indices, self.a_indptr), shape=(self.rows, self.n))


class ClarabelSolver(Backend):
    """Clarabel kept alive between calls of the same structure and updated in place.

    Parameters
    ----------
    **settings
        ``clarabel.DefaultSettings`` attributes overriding :data:`DEFAULT_SETTINGS`
        (e.g. ``tol_gap_abs=1e-10``). Turning presolve on disables updating.

    Raises
    ------
    ConfigError
        For a setting name Clarabel does not know.
    """

    name = "clarabel"

    def __init__(self, **settings):
        import clarabel

        self._clarabel = clarabel
        self.settings = {**DEFAULT_SETTINGS, **settings}
        self._settings_obj = clarabel.DefaultSettings()
        for key, value in self.settings.items():
            if not hasattr(self._settings_obj, key):
                raise ConfigError(f"clarabel has no setting {key!r}")
            setattr(self._settings_obj, key, value)
        self._solver = None
        self._key: tuple | None = None
        self._struct: _Structure | None = None
        self._last: tuple = ()
        self.setups = 0

    def __repr__(self) -> str:
        return f"ClarabelSolver(key={self._key}, setups={self.setups})"

    def reset(self) -> None:
        """Drop the cached solver (the next solve builds anew)."""
        self._solver = None
        self._key = None
        self._last = ()

    def _solve(self, qp: QP) -> QPSolution:
        n, m = qp.q.shape[0], qp.b.shape[0]
        fin_lb = np.isfinite(qp.lb)
        fin_ub = np.isfinite(qp.ub)
        key = (n, m, fin_lb.tobytes(), fin_ub.tobytes())
        try:
            if self._solver is None or key != self._key:
                self._setup(qp, key, n, m, fin_lb, fin_ub)
            else:
                self._update(qp)
            sol = self._solver.solve()
        except Exception:
            self.reset()  # never keep a solver in an unknown state
            raise
        status_name = str(sol.status)
        status = _STATUS_BY_NAME.get(status_name, QPStatus.SOLVER_ERROR)
        extra = {"clarabel_status": status_name, "setups": self.setups}
        if status in (QPStatus.OPTIMAL, QPStatus.INACCURATE):
            st = self._struct
            assert st is not None  # set by the _setup that built self._solver
            x = np.array(sol.x, dtype=np.float64)
            z = np.array(sol.z, dtype=np.float64)
            mu = np.zeros(n)
            nu = st.iu.size
            mu[st.iu] += z[m : m + nu]
            mu[st.il] -= z[m + nu :]
            return QPSolution(
                x=x,
                status=status,
                objective=qp.objective(x),
                duals_rows=z[:m].copy(),
                duals_box=mu,
                iterations=int(sol.iterations),
                info=extra,
            )
        if status is QPStatus.SOLVER_ERROR:
            extra["message"] = f"Clarabel status {status_name!r}"
        return QPSolution(x=None, status=status, iterations=int(sol.iterations), info=extra)

    def _setup(self, qp: QP, key: tuple, n: int, m: int, fin_lb, fin_ub) -> None:
        self._solver = None
        st = _Structure(n, m, fin_lb, fin_ub)
        cones = [self._clarabel.NonnegativeConeT(st.rows)] if st.rows else []
        rhs = st.rhs(qp.b, qp.lb, qp.ub)
        solver = self._clarabel.DefaultSolver(
            st.p_csc(qp.P), qp.q.copy(), st.a_csc(qp.A), rhs, cones, self._settings_obj
        )
        self._solver, self._struct, self._key = solver, st, key
        self._last = (qp.P.tobytes(), qp.A.tobytes(), qp.q.tobytes(), rhs.tobytes())
        self.setups += 1

    def _update(self, qp: QP) -> None:
        """Pass Clarabel only what changed (byte-wise comparison with the last data)."""
        st, key = self._struct, self._key
        assert st is not None and key is not None  # set by the _setup that built self._solver
        rhs = st.rhs(qp.b, qp.lb, qp.ub)
        new = (qp.P.tobytes(), qp.A.tobytes(), qp.q.tobytes(), rhs.tobytes())
        last = self._last
        if new == last:
            return
        if not self._solver.is_data_update_allowed():
            self._setup(qp, key, st.n, st.m, np.isfinite(qp.lb), np.isfinite(qp.ub))
            return
        kw = {}
        if new[0] != last[0]:
            kw["P"] = st.p_data(qp.P)
        if new[1] != last[1]:
            kw["A"] = st.a_data(qp.A)
        if new[2] != last[2]:
            kw["q"] = qp.q.copy()
        if new[3] != last[3]:
            kw["b"] = rhs
        self._solver.update(**kw)
        self._last = new
