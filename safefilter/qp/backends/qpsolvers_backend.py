"""Every solver of the `qpsolvers <https://github.com/qpsolvers/qpsolvers>`_ package, as
``solver="qpsolvers:<name>"`` (``qpsolvers:daqp``, ``qpsolvers:piqp``, ``qpsolvers:proxqp``,
``qpsolvers:highs``, ...).

Registration (why a fixed list): importing ``qpsolvers`` imports every solver it finds
(≈ 0.8 s here), and importing safefilter must stay fast and change nothing, so nothing
here imports qpsolvers until a backend is built. Instead :data:`QPSOLVERS_MODULES`
lists the solvers qpsolvers 4.13 wraps, each with the Python module(s) its qpsolvers
wrapper imports, and :mod:`safefilter.qp.backends` registers one entry per solver with
``requires=("qpsolvers", <module>, ...)``: the registry shows it in
:func:`~safefilter.qp.registry.available_solvers` when all these modules are *findable*
(``importlib.util.find_spec``, no import). Building the backend then imports qpsolvers
and checks that qpsolvers really loaded that solver (``qpsolvers.available_solvers``);
if not (e.g. a version qpsolvers rejects) it raises
:class:`~safefilter.errors.SolverNotFoundError` with qpsolvers' list. A solver added to
qpsolvers after 4.13 needs a line in :data:`QPSOLVERS_MODULES` (a test compares the two).

Form: the library's QP ``min ½xᵀPx + qᵀx  s.t.  A x ≥ b,  lb ≤ x ≤ ub`` becomes
qpsolvers' ``G x ≤ h`` with ``G = −A``, ``h = −b`` (no rows: ``G = h = None``) and the
box as ``lb``/``ub`` with infinite entries kept (all infinite: ``None``). Matrices are
dense for the solvers qpsolvers lists in ``dense_solvers`` and CSC for the sparse-only
ones (so qpsolvers does not warn about converting them). Every solve is set up anew
(qpsolvers has no update API) and not warm-started.

Statuses: ``Solution.found`` → OPTIMAL (``x``, duals, objective recomputed here).
qpsolvers does not say *why* a solver found nothing (DAQP's exit flag, for one, is not
passed on), so a failed solve is classified by an independent feasibility LP of
``A x ≥ b, lb ≤ x ≤ ub`` (scipy's HiGHS): infeasible → INFEASIBLE; feasible →
ITERATION_LIMIT or TIME_LIMIT where the solver's raw status (from its extras, where
qpsolvers passes them on) says so, else SOLVER_ERROR; the message says "found no
solution of a feasible QP" with that raw status. An exception from qpsolvers or the solver becomes SOLVER_ERROR
with its message (:class:`~safefilter.qp.backends._common.Backend`); a QP with NaN/inf
data is SOLVER_ERROR without calling the solver.

Duals: qpsolvers' ``z ≥ 0`` (rows of ``G x ≤ h``) and ``z_box`` (positive at an active
upper bound, negative at an active lower one) satisfy ``P x + q + Gᵀz + z_box = 0``, so
``λ = z`` and ``μ = z_box`` give the library's ``P x + q = Aᵀλ − μ`` directly. A solver
that returns no duals leaves ``duals_rows`` / ``duals_box`` as ``None``.

Tolerances (:data:`DEFAULT_OPTIONS`, measured on the problems of ``tests/qp/test_qp.py``
against the exact closed form, 2-3 variables, and cvxpy, 10 variables): DAQP, an exact
dual active-set method, keeps its defaults (≤ 1e-12); PIQP gets ``eps_abs = eps_rel =``
``eps_duality_gap_abs = eps_duality_gap_rel = 1e-10`` (≤ 6e-8; at 1e-9, 1.5e-6); HiGHS
(active-set QP) gets ``qp_regularization_value = 1e-12`` (its 1e-7 default moved ``x`` by
1.4e-6) and 1e-9 feasibility tolerances; OSQP and Clarabel get the settings of this
library's native backends (polished, 1e-9; 1e-10 gaps; OSQP with ``max_iter = 100000``
instead of 20,000, as it starts cold every call); SCS gets ``eps_abs = eps_rel =
1e-9``; all these agree with the references to ~1e-8. ProxQP gets ``eps_abs = 1e-9,
eps_rel = 0`` with the duality-gap check (at its defaults it is off by up to 1e-2) and then
agrees to 4e-9 where it solves, but through qpsolvers (its ``proxqp.dense.solve``
function) it calls some feasible problems with nearly parallel rows — the filter's
re-linearization cuts, 3 of the tests' 60 small random problems — primal infeasible
(ProxQP's own ``QP`` object solved the one tried); the feasibility LP turns that into
SOLVER_ERROR, never INFEASIBLE, and a filter hands such a step to its policy. Solvers not installed here keep their own defaults (not
measured). User options are passed to ``qpsolvers.solve_problem`` on top of these
defaults, unchecked: a name the solver rejects surfaces as SOLVER_ERROR (or is ignored,
as some wrappers do).

Warnings: qpsolvers' wrappers of OSQP, Clarabel and SCS ``warnings.warn`` on every
failed solve, and Clarabel's and SCS's on a QP with neither rows nor finite bounds (which
qpsolvers solves with LSQR instead); they are not suppressed here
(``warnings.catch_warnings`` is not thread-safe). OSQP's unconditional "Polishing not
needed" line is dropped as in the native ``osqp`` backend.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from typing import Any, ClassVar

import numpy as np

from safefilter.errors import SolverNotFoundError
from safefilter.qp.backends._common import Backend, finite_data
from safefilter.qp.capabilities import SolverCapabilities
from safefilter.qp.problem import QP, QPSolution, QPStatus

__all__ = ["QPSolversSolver", "QPSOLVERS_MODULES", "QPSOLVERS_PIP", "DEFAULT_OPTIONS", "PREFIX", "registry_entries"]

PREFIX = "qpsolvers:"

QPSOLVERS_MODULES: dict[str, tuple[str, ...]] = {
    "clarabel": ("clarabel",),
    "copt": ("coptpy",),
    "cvxopt": ("cvxopt",),
    "daqp": ("daqp",),
    "ecos": ("ecos",),
    "gurobi": ("gurobipy",),
    "highs": ("highspy",),
    "hpipm": ("hpipm_python",),
    "jaxopt_osqp": ("jaxopt", "jax"),
    "kvxopt": ("kvxopt",),
    "mosek": ("mosek", "cvxopt"),
    "nppro": ("nppro",),
    "osqp": ("osqp",),
    "pdhcg": ("pdhcg",),
    "piqp": ("piqp",),
    "proxqp": ("proxsuite",),
    "pyqpmad": ("pyqpmad",),
    "qpalm": ("qpalm",),
    "qpax": ("qpax",),
    "qpoases": ("qpoases",),
    "qpswift": ("qpSWIFT",),
    "qtqp": ("qtqp",),
    "quadprog": ("quadprog",),
    "scs": ("scs",),
    "sip": ("sip_qp_python",),
}
"""qpsolvers solver name → the modules its qpsolvers 4.13 wrapper imports."""

QPSOLVERS_PIP: dict[str, str | None] = {
    "copt": "coptpy",
    "gurobi": "gurobipy",
    "highs": "highspy",
    "jaxopt_osqp": "jaxopt",
    "mosek": "mosek cvxopt",
    "proxqp": "proxsuite",
    "sip": "sip-qp-python",
    # built from source, not on PyPI
    "hpipm": None,
    "nppro": None,
    "qpoases": None,
    "qpswift": None,
}
"""What to ``pip install`` beside qpsolvers where it is not the solver's name (None: not on PyPI)."""

_OSQP = {
    "eps_abs": 1e-9,
    "eps_rel": 1e-9,
    "eps_prim_inf": 1e-9,
    "eps_dual_inf": 1e-9,
    "polishing": True,
    "polish_refine_iter": 10,
    "max_iter": 100000,  # cold-started every call: a sliver-shaped cut of the compare example needed 36,025
    "adaptive_rho_interval": 25,
    "raise_error": False,  # (qpsolvers passes it to solve; OSQP warns when it is not given)
}

DEFAULT_OPTIONS: dict[str, dict[str, Any]] = {
    "daqp": {},
    "piqp": {"eps_abs": 1e-10, "eps_rel": 1e-10, "eps_duality_gap_abs": 1e-10, "eps_duality_gap_rel": 1e-10},
    "proxqp": {"eps_abs": 1e-9, "eps_rel": 0.0, "check_duality_gap": True, "eps_duality_gap_abs": 1e-9},
    "highs": {
        "qp_regularization_value": 1e-12,
        "primal_feasibility_tolerance": 1e-9,
        "dual_feasibility_tolerance": 1e-9,
    },
    "osqp": _OSQP,
    "clarabel": {"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10},
    "scs": {"eps_abs": 1e-9, "eps_rel": 1e-9},
}
"""Per-solver options passed to ``qpsolvers.solve_problem`` unless the user overrides them."""


def registry_entries() -> list[tuple[str, Callable[..., QPSolversSolver], tuple[str, ...], str | None]]:
    """``(registry name, factory, required modules, pip packages or None)`` for every solver of
    :data:`QPSOLVERS_MODULES` (what :mod:`safefilter.qp.backends` registers)."""
    out: list[tuple[str, Callable[..., QPSolversSolver], tuple[str, ...], str | None]] = []
    for solver, modules in QPSOLVERS_MODULES.items():
        pip = QPSOLVERS_PIP.get(solver, solver)
        out.append(
            (PREFIX + solver, _Factory(solver), ("qpsolvers", *modules), None if pip is None else f"qpsolvers {pip}")
        )
    return out


def _raw_status(extras: Any) -> str:
    """The solver's own status from qpsolvers' ``Solution.extras``, where it has one."""
    if not isinstance(extras, dict):
        return ""
    if "status" in extras:
        return str(extras["status"])
    info = extras.get("info")
    for attr in ("status", "status_val"):
        if hasattr(info, attr):
            return str(getattr(info, attr))
    return ""


# the wordings of OSQP ("maximum iterations reached"), PIQP, ProxQP ("..._MAX_ITER_REACHED"),
# Clarabel ("MaxIterations", "MaxTime") and OSQP's "run time limit reached"
_ITERATION_LIMIT = re.compile(r"max\w*[\s_]*iter", re.I)
_TIME_LIMIT = re.compile(r"time[\s_]*limit|max\w*[\s_]*time", re.I)


def _limit_status(raw: str) -> QPStatus:
    """ITERATION_LIMIT / TIME_LIMIT where the solver's raw status says so, else SOLVER_ERROR."""
    if _ITERATION_LIMIT.search(raw):
        return QPStatus.ITERATION_LIMIT
    if _TIME_LIMIT.search(raw):
        return QPStatus.TIME_LIMIT
    return QPStatus.SOLVER_ERROR


def _surely_finite(qp: QP) -> bool:
    """A quick sufficient test of :func:`finite_data` (four sums instead of six scans)."""
    total = float(qp.P.sum()) + float(qp.q.sum()) + float(qp.A.sum()) + float(qp.b.sum())
    return math.isfinite(total) and not math.isnan(float(qp.lb.sum())) and not math.isnan(float(qp.ub.sum()))


def _lp_feasible(qp: QP) -> bool:
    """Whether ``A x ≥ b, lb ≤ x ≤ ub`` has a point (scipy's HiGHS LP, tolerance ~1e-7)."""
    from scipy.optimize import linprog

    bounds = [(None if np.isinf(lo) else lo, None if np.isinf(hi) else hi) for lo, hi in zip(qp.lb, qp.ub)]
    res = linprog(
        np.zeros(qp.n),
        A_ub=-qp.A if qp.m else None,
        b_ub=-qp.b if qp.m else None,
        bounds=bounds,
        method="highs",
    )
    if res.status not in (0, 2):
        raise RuntimeError(f"feasibility LP failed: {res.message}")
    return bool(res.status == 0)


class QPSolversSolver(Backend):
    """One qpsolvers solver, by its qpsolvers name.

    Parameters
    ----------
    solver : str
        qpsolvers solver name (``"daqp"``, ``"piqp"``, ...), one of ``qpsolvers.available_solvers``.
    **options
        Keyword arguments of ``qpsolvers.solve_problem`` (solver settings), on top of
        :data:`DEFAULT_OPTIONS` for that solver.

    Raises
    ------
    SolverNotFoundError
        If qpsolvers is not installed or did not load ``solver``.
    """

    capabilities: ClassVar[SolverCapabilities] = SolverCapabilities()

    def __init__(self, solver: str, **options: Any) -> None:
        try:
            import qpsolvers
        except ImportError as exc:
            raise SolverNotFoundError(f"qpsolvers backend needs qpsolvers: pip install qpsolvers ({exc})") from exc
        if solver not in qpsolvers.available_solvers:
            raise SolverNotFoundError(
                f"qpsolvers did not load the solver {solver!r} (loaded: {qpsolvers.available_solvers})"
            )
        self._qpsolvers = qpsolvers
        self.solver = solver
        self.name = PREFIX + solver
        self.options = {**DEFAULT_OPTIONS.get(solver, {}), **options}
        self._dense = solver in qpsolvers.dense_solvers
        self._quiet: Any = None
        if solver == "osqp":
            from safefilter.qp.backends.osqp_backend import _QUIET

            self._quiet = _QUIET

    def __repr__(self) -> str:
        return f"QPSolversSolver({self.solver!r})"

    def _problem(self, qp: QP):
        P: Any = qp.P
        G: Any = -qp.A if qp.m else None
        h = -qp.b if qp.m else None
        if not self._dense:
            from scipy import sparse

            P = sparse.csc_matrix(P)
            G = sparse.csc_matrix(G) if G is not None else None
        boxed = bool(np.isfinite(qp.lb).any() or np.isfinite(qp.ub).any())
        lb = qp.lb.copy() if boxed else None
        ub = qp.ub.copy() if boxed else None
        return self._qpsolvers.Problem(P, qp.q.copy(), G, h, None, None, lb, ub), boxed

    def _solve(self, qp: QP) -> QPSolution:
        if not _surely_finite(qp) and not finite_data(qp):
            return QPSolution(
                x=None,
                status=QPStatus.SOLVER_ERROR,
                info={"message": "non-finite QP data (NaN/inf in P, q, A, b or NaN in the box)"},
            )
        problem, boxed = self._problem(qp)
        if self._quiet is not None:
            with self._quiet:
                res = self._qpsolvers.solve_problem(problem, self.solver, **self.options)
        else:
            res = self._qpsolvers.solve_problem(problem, self.solver, **self.options)
        raw = _raw_status(res.extras)
        extra: dict[str, Any] = {"qpsolvers_status": raw} if raw else {}
        if res.found and res.x is not None:
            n, m = qp.n, qp.m
            x = np.array(res.x, dtype=np.float64).reshape(n)
            lam = None if res.z is None else np.array(res.z, dtype=np.float64).reshape(-1)
            if m == 0:
                lam = np.zeros(0)
            mu = None if res.z_box is None else np.array(res.z_box, dtype=np.float64).reshape(-1)
            if not boxed or (mu is not None and mu.size == 0):
                mu = np.zeros(n)
            return QPSolution(
                x=x,
                status=QPStatus.OPTIMAL,
                objective=qp.objective(x),
                duals_rows=lam,
                duals_box=mu,
                info=extra,
            )
        if not _lp_feasible(qp):
            return QPSolution(x=None, status=QPStatus.INFEASIBLE, info=extra)
        why = f" (solver status {raw})" if raw else ""
        extra["message"] = f"{self.name} found no solution of a feasible QP{why}"
        return QPSolution(x=None, status=_limit_status(raw), info=extra)


class _Factory:
    """The registry's factory of one solver's backend; declares the backend's capabilities."""

    capabilities: ClassVar[SolverCapabilities] = QPSolversSolver.capabilities

    def __init__(self, solver: str) -> None:
        self.solver = solver

    def __call__(self, **options: Any) -> QPSolversSolver:
        return QPSolversSolver(self.solver, **options)

    def __repr__(self) -> str:
        return f"QPSolversSolver factory ({self.solver!r})"
