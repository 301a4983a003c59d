"""The filter's QP solves: backends from the registry, fast paths by declared capability.

:class:`FilterSolver` owns one backend instance per number of variables (n for
the projection, n + 1 for a slack QP, any other a policy asks for), made once
from the registry and kept alive between calls, so OSQP and Clarabel are
updated rather than set up anew. Which fast path a solve takes is decided by the
backend's declared :class:`~safefilter.qp.capabilities.SolverCapabilities`:

* one command and a backend with ``lists``: the plain-list path (no numpy round trip);
* a batch and a backend with ``batch`` (else the first registered backend that
  declares ``batch`` and fits the QP): one vectorized solve for every row;
* otherwise one ``solve`` per row.

Every answer except the trusted list path is checked by :mod:`safefilter.qp.validate`.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from safefilter.errors import ConfigError
from safefilter.qp.backends.batch import STATUS_CODES, BatchQPSolution
from safefilter.qp.capabilities import capabilities_of
from safefilter.qp.problem import QP, QPStatus
from safefilter.qp.registry import SOLVERS, make_solver
from safefilter.qp.validate import solve_checked, validate_points

__all__ = ["FilterSolver"]

#: ``_QP_STATUSES[code]``: the :class:`QPStatus` of a batch solution's status code, as an object array.
_QP_STATUSES = np.empty(len(STATUS_CODES), dtype=object)
_QP_STATUSES[:] = list(STATUS_CODES)


class FilterSolver:
    """QP solves for one filter (see the module notes).

    Parameters
    ----------
    name : str
        Registry name of the backend.
    options : dict
        Keyword arguments of the backend factory.
    n_variables : int
        Variables the filter's QPs need at most (n, or n + 1 with a slack policy):
        checked against the backend's ``max_variables`` at construction.
    slack : bool
        Whether the slack policy needs them (named in the error message).
    """

    def __init__(self, name: str, options: dict, n_variables: int, *, slack: bool = False) -> None:
        self.name = name
        self._options = dict(options)
        self._backends: dict[int, Any] = {}
        self._batch_backends: dict[int, Any] = {}
        # n variables -> (P, lb, ub, their lists): the list path's constants, the latest ones per size
        # (the filter's own P and box are reused every call; a policy's P is new each time)
        self._lists: dict[int, tuple] = {}
        caps = capabilities_of(SOLVERS[name].factory) if name in SOLVERS else None
        if caps is not None and not caps.fits(n_variables):
            extra = " (n commands + 1 slack)" if slack else ""
            others = [k for k, e in SOLVERS.items() if capabilities_of(e.factory).fits(n_variables)]
            raise ConfigError(
                f"solver {name!r} handles at most {caps.max_variables} variables, this filter needs "
                f"{n_variables}{extra}; use solver=" + ", ".join(repr(o) for o in others)
            )
        try:
            self._backends[n_variables - 1 if slack else n_variables] = make_solver(name, **self._options)
            if slack:
                self._backends[n_variables] = make_solver(name, **self._options)
        except TypeError as exc:
            raise ConfigError(f"invalid solver_options for {name!r}: {exc}") from exc

    def backend(self, n_variables: int) -> Any:
        """The backend instance for QPs with ``n_variables`` variables (made on first use)."""
        b = self._backends.get(n_variables)
        if b is None:
            b = self._backends[n_variables] = make_solver(self.name, **self._options)
        return b

    def _batch_backend(self, n_variables: int) -> tuple[Any, str] | None:
        if n_variables not in self._batch_backends:
            own = self.backend(n_variables)
            caps = capabilities_of(own)
            found = (own, self.name) if caps.batch and caps.fits(n_variables) else None
            if found is None:
                for name, entry in SOLVERS.items():
                    c = capabilities_of(entry.factory)
                    if c.batch and c.fits(n_variables):
                        found = (make_solver(name), name)
                        break
            self._batch_backends[n_variables] = found
        return self._batch_backends[n_variables]

    def solve(
        self,
        P: np.ndarray,
        q: np.ndarray,
        A: np.ndarray,
        b: np.ndarray,
        lb: np.ndarray,
        ub: np.ndarray,
        *,
        vectorized: bool = True,
    ) -> tuple[np.ndarray, list | np.ndarray, list]:
        """Solve k QPs with shared ``P`` and box: ``min ½xᵀPx + q_iᵀx  s.t.  A_i x ≥ b_i, lb ≤ x ≤ ub``.

        Parameters
        ----------
        P : (nv, nv); q : (k, nv); A : (k, r, nv); b : (k, r); lb, ub : (nv,)
        vectorized : bool
            Allow the batch fast path (``filter_batch``); a single command uses the list path.

        Returns
        -------
        X : ndarray, shape (k, nv)
            Solutions clipped into the box; NaN rows where unusable.
        statuses : list (one command) or object array (a batch) of QPStatus
        reasons : list of str
            "" for a usable row, else why not.
        """
        k, nv = q.shape
        backend = self._backends.get(nv) or self.backend(nv)
        name = self.name
        if vectorized and k:
            bb = self._batch_backend(nv)
            if bb is not None:
                return self._solve_batch(bb[0], bb[1], P, q, A, b, lb, ub)
        const = self._lists.get(nv) if k == 1 else None
        if const is None or const[0] is not P or const[1] is not lb or const[2] is not ub:
            const = None
            if k == 1 and capabilities_of(backend).lists:
                const = self._lists[nv] = (P, lb, ub, P.tolist(), lb.tolist(), ub.tolist())
        if const is not None:
            x, status, msg = backend.solve_lists(
                const[3], q[0].tolist(), A[0].tolist(), b[0].tolist(), const[4], const[5]
            )
            if x is None:
                why = f"QP solver {name!r} returned {status.value}" + (f" ({msg})" if msg else "")
                return np.full((1, nv), np.nan), [status], [why]
            return np.array([x]), [status], [""]
        X = np.full((k, nv), np.nan)
        statuses, reasons = [], []
        for i in range(k):
            x, status, why = solve_checked(backend, QP(P=P, q=q[i], A=A[i], b=b[i], lb=lb, ub=ub), name=name)
            statuses.append(status)
            reasons.append(why)
            if x is not None:
                X[i] = x
        return X, statuses, reasons

    def solve_lists(
        self, P: np.ndarray, q: list, A: list, b: list, lb: np.ndarray, ub: np.ndarray
    ) -> tuple[list | None, QPStatus]:
        """One QP on plain lists (q (nv,), A (r, nv), b (r,)) with the filter's ``P`` and box:
        the backend's list path when it has one (trusted, like :meth:`solve`'s), else :meth:`solve`.
        Returns ``(x or None, status)``."""
        nv = len(q)
        backend = self._backends.get(nv) or self.backend(nv)
        if capabilities_of(backend).lists:
            const = self._lists.get(nv)
            if const is None or const[0] is not P or const[1] is not lb or const[2] is not ub:
                const = self._lists[nv] = (P, lb, ub, P.tolist(), lb.tolist(), ub.tolist())
            x, status, _ = backend.solve_lists(const[3], q, A, b, const[4], const[5])
            return x, status
        X, statuses, _ = self.solve(
            P, np.array([q]), np.array(A).reshape(1, len(b), nv), np.array([b]), lb, ub, vectorized=False
        )
        x = X[0].tolist()
        return (None if x[0] != x[0] else x), statuses[0]

    def _solve_batch(self, backend: Any, name: str, P, q, A, b, lb, ub) -> tuple[np.ndarray, list | np.ndarray, list]:
        k, nv = q.shape
        try:
            sol = backend.solve_batch(P, q, A, b, lb, ub)
            if isinstance(sol, BatchQPSolution):  # its int codes: one fancy index, not k objects
                statuses = _QP_STATUSES[np.asarray(sol.status, dtype=np.intp)]
            else:
                statuses = np.fromiter(sol.statuses(), dtype=object, count=k)
            X = np.array(sol.x, dtype=np.float64).reshape(k, nv)
        except (KeyboardInterrupt, SystemExit):
            raise
        except Exception as exc:  # noqa: BLE001 - a failing backend is a status
            why = f"QP solver {name!r} raised {type(exc).__name__}: {exc}"
            return np.full((k, nv), np.nan), [QPStatus.SOLVER_ERROR] * k, [why] * k
        optimal = np.asarray(sol.ok, dtype=bool).reshape(k)
        if np.count_nonzero(optimal) != k:
            X[~optimal] = np.nan
        X, bad = validate_points(X, A, b, lb, ub)
        reasons = [""] * k
        for i in np.flatnonzero(~optimal).tolist():
            reasons[i] = f"QP solver {name!r} returned {statuses[i].value}"
        for i, w in bad.items():
            if optimal[i]:
                reasons[i] = f"QP solver {name!r} returned optimal with an unusable solution {w}"
        return X, statuses, reasons

    def callback(self, *, vectorized: bool):
        """``solve`` as a policy's callback ``(P, q, A, b, lb, ub) -> (X, statuses)``."""

        def solve(P, q, A, b, lb, ub):
            X, statuses, _ = self.solve(
                np.asarray(P, dtype=np.float64),
                np.asarray(q, dtype=np.float64),
                np.asarray(A, dtype=np.float64),
                np.asarray(b, dtype=np.float64),
                np.asarray(lb, dtype=np.float64),
                np.asarray(ub, dtype=np.float64),
                vectorized=vectorized,
            )
            return X, list(statuses)

        return solve
