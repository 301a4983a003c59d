"""OSQP backend through its native API (``osqp.OSQP().setup / update / solve``).

The QP ``min ½xᵀPx + qᵀx  s.t.  A x ≥ b,  lb ≤ x ≤ ub`` is passed to OSQP as::

    l = [b; lb]  ≤  [A; I] x  ≤  u = [+inf; ub]

with *dense* sparsity patterns (every entry of the upper triangle of ``P`` and of
``A`` is stored, zeros included), so the pattern depends only on ``(n, m)``. One
OSQP workspace is kept per instance; a QP of the same ``(n, m)`` as the previous
one is *updated* (only the parts that changed: ``q``, ``l``/``u``, ``Px``, ``Ax``)
and re-solved warm-started, a QP of another shape triggers a new ``setup``.
Infinite bounds are clipped by OSQP to ``±OSQP_INFTY`` (1e30) and so mean "none".

Tolerances (defaults of this backend, tighter than OSQP's 1e-3): ``eps_abs = eps_rel
= 1e-9``, ``polishing=True`` with ``polish_refine_iter=10``, ``eps_prim_inf =
eps_dual_inf = 1e-9``, ``max_iter=20000``, and ``adaptive_rho_interval=25``: OSQP's
default (0) picks the interval from the measured setup time, so the iterates —
and whether a tight tolerance is reached within ``max_iter`` — depended on the
machine's load (a 2-variable QP seen at the iteration limit after 20,000
iterations converged in 125 with a fixed interval). With these the solution agrees with the
exact closed form to ~1e-9 on well-scaled 2-variable problems (the tests check
1e-6). Any of them can be overridden by keyword (they are OSQP setting names).

Duals: OSQP's ``y`` satisfies ``P x + q + [A; I]ᵀ y = 0``; this backend returns
``λ = −y[:m]`` (≥ 0, rows) and ``μ = y[m:]`` (box), i.e. ``P x + q = Aᵀλ − μ``.

Statuses: solved → OPTIMAL; solved inaccurate → INACCURATE; primal infeasible
(also "inaccurate") → INFEASIBLE; max iterations → ITERATION_LIMIT; time limit →
TIME_LIMIT; dual infeasible, non-convex, interrupted, unsolved → SOLVER_ERROR.
The raw OSQP status and the polish status are in ``info``.

OSQP 1.x prints "Polishing not needed - no active set detected at optimal point"
on every such solve even with ``verbose=False`` (osqp/osqp issue #785). While
any OSQP backend solves, ``sys.stdout`` is wrapped in a filter that drops exactly
that line and forwards everything else (:class:`_PolishFilter`: reference-counted
under a lock, so solves in several threads leave ``sys.stdout`` as they found it).

Threads: OSQP 1.1 writes that notice from inside its solve. Seen here: with a
second Python thread printing continuously while OSQP solves, the process can
crash (a segmentation fault within seconds; the same before the wrapper was
reference-counted, and not seen with OSQP writing to the plain ``sys.stdout``).
Filters solving in several threads without such a printing thread run cleanly
(``tests/qp/test_threads.py``). A program that prints from other threads while
filtering should use ``solver="closed_form"`` or ``"clarabel"``, which print nothing.
"""

from __future__ import annotations

import sys
import threading
from typing import Any, ClassVar

import numpy as np

from safefilter.errors import ConfigError
from safefilter.qp.backends._common import Backend
from safefilter.qp.problem import QP, QPSolution, QPStatus

__all__ = ["OSQPSolver", "DEFAULT_SETTINGS"]

DEFAULT_SETTINGS: dict = {
    "verbose": False,
    "eps_abs": 1e-9,
    "eps_rel": 1e-9,
    "eps_prim_inf": 1e-9,
    "eps_dual_inf": 1e-9,
    "polishing": True,
    "polish_refine_iter": 10,
    "max_iter": 20000,
    "adaptive_rho_interval": 25,
    "warm_starting": True,
}

_STATUS_BY_NAME = {
    "OSQP_SOLVED": QPStatus.OPTIMAL,
    "OSQP_SOLVED_INACCURATE": QPStatus.INACCURATE,
    "OSQP_PRIMAL_INFEASIBLE": QPStatus.INFEASIBLE,
    "OSQP_PRIMAL_INFEASIBLE_INACCURATE": QPStatus.INFEASIBLE,
    "OSQP_DUAL_INFEASIBLE": QPStatus.SOLVER_ERROR,
    "OSQP_DUAL_INFEASIBLE_INACCURATE": QPStatus.SOLVER_ERROR,
    "OSQP_MAX_ITER_REACHED": QPStatus.ITERATION_LIMIT,
    "OSQP_TIME_LIMIT_REACHED": QPStatus.TIME_LIMIT,
    "OSQP_NON_CVX": QPStatus.SOLVER_ERROR,
    "OSQP_SIGINT": QPStatus.SOLVER_ERROR,
    "OSQP_UNSOLVED": QPStatus.SOLVER_ERROR,
}


_POLISH_NOTICE = "Polishing not needed"


class _DropPolishNotice:
    """A stdout stand-in forwarding everything but OSQP's unconditional polish notice."""

    def __init__(self, stream):
        self._stream = stream

    def write(self, text: str) -> int:
        if text.startswith(_POLISH_NOTICE):
            return len(text)
        return self._stream.write(text)

    def __getattr__(self, name):
        return getattr(self._stream, name)


class _PolishFilter:
    """The process-wide ``sys.stdout`` wrapper, reference-counted across threads."""

    _lock: ClassVar[threading.Lock] = threading.Lock()
    _depth: ClassVar[int] = 0
    _saved: ClassVar[Any] = None  # the stream the first solve in progress found

    def __enter__(self) -> None:
        cls = type(self)
        with cls._lock:
            if cls._depth == 0:
                cls._saved = sys.stdout
                sys.stdout = _DropPolishNotice(sys.stdout)
            cls._depth += 1

    def __exit__(self, *exc: object) -> None:
        cls = type(self)
        with cls._lock:
            cls._depth -= 1
            if cls._depth == 0 and cls._saved is not None:
                if isinstance(sys.stdout, _DropPolishNotice):  # unless someone replaced it meanwhile
                    sys.stdout = cls._saved
                cls._saved = None


_QUIET = _PolishFilter()


class _Pattern:
    """Dense CSC patterns of ``triu(P)`` and ``[A; I]`` for one ``(n, m)``."""

    def __init__(self, n: int, m: int):
        from scipy import sparse

        self.n, self.m = n, m
        # triu(P), column by column: rows 0..j of column j
        self.p_rows = np.concatenate([np.arange(j + 1) for j in range(n)])
        self.p_cols = np.concatenate([np.full(j + 1, j) for j in range(n)])
        p_indptr = np.concatenate([[0], np.cumsum(np.arange(1, n + 1))])
        self.p_indices = self.p_rows.astype(np.int64)
        self.p_indptr = p_indptr.astype(np.int64)
        # [A; I], column j holds rows 0..m-1 (A) and row m+j (I)
        a_indices = np.concatenate([np.r_[np.arange(m), m + j] for j in range(n)])
        self.a_indices = a_indices.astype(np.int64)
        self.a_indptr = (np.arange(n + 1) * (m + 1)).astype(np.int64)
        self.sparse = sparse

    def p_data(self, P: np.ndarray) -> np.ndarray:
        return P[self.p_rows, self.p_cols]

    def a_data(self, A: np.ndarray) -> np.ndarray:
        data = np.ones((self.n, self.m + 1))
        data[:, : self.m] = A.T
        return data.reshape(-1)

    def p_csc(self, P: np.ndarray):
        n = self.n
        return self.sparse.csc_matrix((self.p_data(P), self.p_indices, self.p_indptr), shape=(n, n))

    def a_csc(self, A: np.ndarray):
        return self.sparse.csc_matrix((self.a_data(A), self.a_indices, self.a_indptr), shape=(self.m + self.n, self.n))


class OSQPSolver(Backend):
    """OSQP kept alive between calls of the same shape and updated in place.

    Parameters
    ----------
    **settings
        OSQP settings overriding :data:`DEFAULT_SETTINGS` (e.g. ``eps_abs=1e-6``).

    Raises
    ------
    ConfigError
        For a setting name OSQP does not know.
    """

    name = "osqp"

    def __init__(self, **settings):
        import osqp  # noqa: F401  (fail early if missing)

        self._osqp = osqp
        self.settings = {**DEFAULT_SETTINGS, **settings}
        known = set(dir(osqp.OSQP().ext.OSQPSettings())) | {"polish"}
        unknown = sorted(set(self.settings) - known)
        if unknown:
            raise ConfigError(f"OSQP has no setting(s) {unknown}")
        self._status = {
            int(getattr(osqp.SolverStatus, k)): v for k, v in _STATUS_BY_NAME.items() if hasattr(osqp.SolverStatus, k)
        }
        self._prob = None
        self._shape: tuple[int, int] | None = None
        self._pattern: _Pattern | None = None
        self._last: tuple = ()
        self.setups = 0  # how many times a workspace was built (for tests and benchmarks)

    def __repr__(self) -> str:
        return f"OSQPSolver(shape={self._shape}, setups={self.setups})"

    def reset(self) -> None:
        """Drop the cached workspace (the next solve sets up anew)."""
        self._prob = None
        self._shape = None
        self._last = ()

    def _solve(self, qp: QP) -> QPSolution:
        n, m = qp.q.shape[0], qp.b.shape[0]
        P, A = qp.P, qp.A
        q = qp.q
        l = np.concatenate([qp.b, qp.lb])
        u = np.concatenate([np.full(m, np.inf), qp.ub])
        try:
            if self._prob is None or self._shape != (n, m):
                self._setup(qp, n, m, l, u)
            else:
                self._update(P, q, A, l, u)
            with _QUIET:
                res = self._prob.solve(raise_error=False)
        except Exception:
            self.reset()  # never keep a workspace in an unknown state
            raise
        info = res.info
        status = self._status.get(int(info.status_val), QPStatus.SOLVER_ERROR)
        extra = {"osqp_status": info.status, "polish": int(info.status_polish), "setups": self.setups}
        if status in (QPStatus.OPTIMAL, QPStatus.INACCURATE):
            x = np.array(res.x, dtype=np.float64)
            y = np.array(res.y, dtype=np.float64)
            return QPSolution(
                x=x,
                status=status,
                objective=float(info.obj_val),
                duals_rows=-y[:m],
                duals_box=y[m:],
                iterations=int(info.iter),
                info=extra,
            )
        if status is QPStatus.SOLVER_ERROR:
            extra["message"] = f"OSQP status {info.status!r}"
        return QPSolution(x=None, status=status, iterations=int(info.iter), info=extra)

    def _setup(self, qp: QP, n: int, m: int, l: np.ndarray, u: np.ndarray) -> None:
        self._prob = None  # a failed setup must not leave a half-built workspace
        pattern = _Pattern(n, m)
        prob = self._osqp.OSQP()
        prob.setup(P=pattern.p_csc(qp.P), q=qp.q.copy(), A=pattern.a_csc(qp.A), l=l, u=u, **self.settings)
        self._prob, self._pattern, self._shape = prob, pattern, (n, m)
        self._last = (qp.P.tobytes(), qp.A.tobytes(), qp.q.tobytes(), l.tobytes(), u.tobytes())
        self.setups += 1

    def _update(self, P, q, A, l, u) -> None:
        """Pass OSQP only what changed (byte-wise comparison with the last data)."""
        new = (P.tobytes(), A.tobytes(), q.tobytes(), l.tobytes(), u.tobytes())
        last = self._last
        if new == last:
            return
        assert self._pattern is not None  # set by the _setup that built self._prob
        kw = {}
        if new[2] != last[2]:
            kw["q"] = q.copy()
        if new[3] != last[3] or new[4] != last[4]:
            kw["l"] = l
            kw["u"] = u
        if new[0] != last[0]:
            kw["Px"] = self._pattern.p_data(P)
        if new[1] != last[1]:
            kw["Ax"] = self._pattern.a_data(A)
        self._prob.update(**kw)
        self._last = new
