"""The qpsolvers backend: registration, the form qpsolvers gets, statuses, options, the filter.

The accuracy of every installed ``qpsolvers:<name>`` against the exact answer is checked
beside the native backends in ``tests/qp/test_qp.py`` (they are in its ``SOLVERS``).
"""

from __future__ import annotations

import importlib.util
import pkgutil
import subprocess
import sys
import warnings

import numpy as np
import pytest

qpsolvers = pytest.importorskip("qpsolvers")

from safefilter import FilterStatus, SafetyFilter, SolverNotFoundError, UnicycleCircleBarrier  # noqa: E402
from safefilter.qp import (  # noqa: E402
    QP,
    SOLVERS,
    QPStatus,
    SolverCapabilities,
    available_solvers,
    capabilities_of,
    make_solver,
    solve_qp,
)
from safefilter.qp.backends import QPSolversSolver  # noqa: E402
from safefilter.qp.backends.qpsolvers_backend import DEFAULT_OPTIONS, QPSOLVERS_MODULES  # noqa: E402

INSTALLED = [f"qpsolvers:{s}" for s in qpsolvers.available_solvers]
FEASIBLE = QP.build(np.eye(2), [-2.0, 0.5], [[1.0, 1.0]], [0.5], [-1.0, -1.0], [1.0, 1.0])
INFEASIBLE = QP.build(np.eye(2), [0.0, 0.0], [[1.0, 0.0], [-1.0, 0.0]], [1.0, 0.0])


# ----------------------------------------------------------------------------- registration


def test_every_solver_qpsolvers_loaded_is_available():
    listed = available_solvers()
    assert INSTALLED, "qpsolvers found no solver"
    for name in INSTALLED:
        assert name in listed
        backend = make_solver(name)
        assert isinstance(backend, QPSolversSolver) and backend.name == name
    assert {s for s in listed if s.startswith("qpsolvers:")} == set(INSTALLED)


def test_the_fixed_list_covers_every_wrapper_of_this_qpsolvers():
    """A qpsolvers release with a new solver needs a line in QPSOLVERS_MODULES."""
    import qpsolvers.solvers

    wrappers = {m.name[:-1] for m in pkgutil.iter_modules(qpsolvers.solvers.__path__) if m.name.endswith("_")}
    assert wrappers <= set(QPSOLVERS_MODULES), sorted(wrappers - set(QPSOLVERS_MODULES))
    assert set(qpsolvers.available_solvers) <= set(QPSOLVERS_MODULES)
    for solver in QPSOLVERS_MODULES:
        assert f"qpsolvers:{solver}" in SOLVERS


def test_importing_and_listing_do_not_import_qpsolvers():
    code = (
        "import sys, safefilter, safefilter.qp as q; names = q.available_solvers(); "
        "assert 'qpsolvers' not in sys.modules, 'imported'; print(len(names))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr


def test_uninstalled_solver_raises_not_found_with_what_to_install():
    if importlib.util.find_spec("gurobipy"):
        pytest.skip("gurobipy is installed here")
    assert "qpsolvers:gurobi" not in available_solvers()
    with pytest.raises(
        SolverNotFoundError, match=r"'qpsolvers:gurobi' needs .*gurobipy.*pip install qpsolvers gurobipy"
    ):
        make_solver("qpsolvers:gurobi")
    with pytest.raises(ImportError):  # SolverNotFoundError is an ImportError
        solve_qp(FEASIBLE, solver="qpsolvers:gurobi")


def test_solver_not_on_pypi_says_so():
    if importlib.util.find_spec("qpoases"):
        pytest.skip("qpoases is installed here")
    with pytest.raises(SolverNotFoundError, match="not on PyPI"):
        make_solver("qpsolvers:qpoases")


def test_solver_qpsolvers_did_not_load_raises_not_found():
    with pytest.raises(SolverNotFoundError, match="did not load the solver 'no_such_solver'"):
        QPSolversSolver("no_such_solver")


def test_capabilities_are_the_defaults():
    for name in INSTALLED:
        assert capabilities_of(make_solver(name)) == SolverCapabilities()
        assert capabilities_of(SOLVERS[name].factory) == SolverCapabilities()


# ----------------------------------------------------------------------------- form and statuses


@pytest.mark.parametrize("solver", INSTALLED)
def test_rows_are_greater_or_equal_and_duals_follow_the_library(solver):
    # x0 ≥ 0.5 and x1 ≤ −0.2 (as −x1 ≥ 0.2), target (0, 0), box |x| ≤ 1 with x0's upper bound active
    qp = QP.build(np.eye(2), [-3.0, 0.0], [[1.0, 0.0], [0.0, -1.0]], [0.5, 0.2], [-1.0, -1.0], [1.0, 1.0])
    sol = make_solver(solver).solve(qp)
    assert sol.status is QPStatus.OPTIMAL, sol.info
    np.testing.assert_allclose(sol.x, [1.0, -0.2], atol=1e-6)
    # P x + q = Aᵀλ − μ: (−2, −0.2) = (λ0, −λ1) − μ with λ0 = 0 (inactive), μ0 = 2 (upper bound), λ1 = 0.2
    np.testing.assert_allclose(sol.duals_rows, [0.0, 0.2], atol=1e-6)
    np.testing.assert_allclose(sol.duals_box, [2.0, 0.0], atol=1e-6)
    assert sol.solver == solver and sol.solve_time > 0


@pytest.mark.parametrize("solver", INSTALLED)
def test_no_rows_and_no_box(solver):
    qp = QP.build(np.array([[2.0, 0.5], [0.5, 1.0]]), [1.0, -1.0])
    sol = make_solver(solver).solve(qp)
    assert sol.status is QPStatus.OPTIMAL, sol.info
    np.testing.assert_allclose(sol.x, np.linalg.solve(qp.P, -qp.q), atol=1e-6)
    assert sol.duals_rows.shape == (0,)


@pytest.mark.parametrize("solver", INSTALLED)
def test_a_solved_problem_warns_nothing(solver):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert make_solver(solver).solve(FEASIBLE).status is QPStatus.OPTIMAL


@pytest.mark.parametrize("solver", INSTALLED)
def test_infeasible_is_infeasible(solver):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # qpsolvers' OSQP, Clarabel and SCS wrappers warn on failure
        sol = make_solver(solver).solve(INFEASIBLE)
    assert sol.status is QPStatus.INFEASIBLE and sol.x is None


def _fake_solution(problem, *, found):
    sol = qpsolvers.Solution(problem)
    sol.found = found
    return sol


def test_a_failure_on_a_feasible_problem_is_a_solver_error(monkeypatch):
    backend = make_solver(INSTALLED[0])
    monkeypatch.setattr(
        backend._qpsolvers, "solve_problem", lambda problem, solver, **kw: _fake_solution(problem, found=False)
    )
    sol = backend.solve(FEASIBLE)
    assert sol.status is QPStatus.SOLVER_ERROR and sol.x is None
    assert "found no solution of a feasible QP" in sol.info["message"]
    assert backend.solve(INFEASIBLE).status is QPStatus.INFEASIBLE  # the same failure on an infeasible one


def test_an_exception_in_the_solver_is_a_solver_error(monkeypatch):
    backend = make_solver(INSTALLED[0])

    def boom(problem, solver, **kw):
        raise ValueError("solver exploded")

    monkeypatch.setattr(backend._qpsolvers, "solve_problem", boom)
    sol = backend.solve(FEASIBLE)
    assert sol.status is QPStatus.SOLVER_ERROR and sol.x is None
    assert "ValueError: solver exploded" in sol.info["message"]


@pytest.mark.parametrize(
    "raw, status",
    [
        ("maximum iterations reached", QPStatus.ITERATION_LIMIT),  # OSQP
        ("Status.PIQP_MAX_ITER_REACHED", QPStatus.ITERATION_LIMIT),
        ("QPSolverOutput.PROXQP_MAX_ITER_REACHED", QPStatus.ITERATION_LIMIT),
        ("MaxIterations", QPStatus.ITERATION_LIMIT),  # Clarabel
        ("MaxTime", QPStatus.TIME_LIMIT),
        ("run time limit reached", QPStatus.TIME_LIMIT),
        ("NumericalError", QPStatus.SOLVER_ERROR),
        ("", QPStatus.SOLVER_ERROR),
    ],
)
def test_raw_status_of_a_failure_on_a_feasible_problem(raw, status):
    from safefilter.qp.backends.qpsolvers_backend import _limit_status

    assert _limit_status(raw) is status


def test_form_given_to_qpsolvers(monkeypatch):
    seen = {}
    backend = make_solver(INSTALLED[0])
    real = backend._qpsolvers.solve_problem

    def spy(problem, solver, **kw):
        seen.update(problem=problem, solver=solver, kw=kw)
        return real(problem, solver, **kw)

    monkeypatch.setattr(backend._qpsolvers, "solve_problem", spy)
    qp = QP.build(np.eye(2), [0.0, 0.0], [[1.0, 2.0]], [3.0], [-np.inf, -1.0], [np.inf, np.inf])
    backend.solve(qp)
    p = seen["problem"]
    G = p.G.toarray() if hasattr(p.G, "toarray") else p.G
    np.testing.assert_array_equal(G, [[-1.0, -2.0]])  # A x ≥ b  ⇔  −A x ≤ −b
    np.testing.assert_array_equal(p.h, [-3.0])
    np.testing.assert_array_equal(p.lb, [-np.inf, -1.0])
    np.testing.assert_array_equal(p.ub, [np.inf, np.inf])
    assert p.A is None and p.b is None
    assert seen["solver"] == INSTALLED[0][len("qpsolvers:") :]
    backend.solve(QP.build(np.eye(2), [0.0, 0.0]))  # nothing but the cost: no rows, no box
    assert seen["problem"].G is None and seen["problem"].lb is None and seen["problem"].ub is None


# ----------------------------------------------------------------------------- options


def test_options_override_defaults_and_pass_through(monkeypatch):
    name = "qpsolvers:piqp" if "qpsolvers:piqp" in INSTALLED else INSTALLED[0]
    solver = name.split(":", 1)[1]
    backend = make_solver(name, verbose=False, my_setting=7)
    assert backend.options == {**DEFAULT_OPTIONS.get(solver, {}), "verbose": False, "my_setting": 7}
    seen = {}

    def spy(problem, solver, **kw):
        seen.update(kw)
        return _fake_solution(problem, found=False)

    monkeypatch.setattr(backend._qpsolvers, "solve_problem", spy)
    backend.solve(FEASIBLE)
    assert seen == backend.options


def test_an_iteration_limit_from_the_options_is_honoured():
    if "qpsolvers:piqp" not in INSTALLED:
        pytest.skip("piqp not installed")
    qp = QP.build(np.eye(3), [1.0, -2.0, 3.0], [[1.0, 1.0, 1.0], [1.0, -1.0, 0.0]], [1.0, 0.5], -np.ones(3), np.ones(3))
    assert make_solver("qpsolvers:piqp").solve(qp).status is QPStatus.OPTIMAL
    sol = make_solver("qpsolvers:piqp", max_iter=1).solve(qp)
    assert sol.status is QPStatus.ITERATION_LIMIT and sol.x is None
    assert "found no solution of a feasible QP" in sol.info["message"] and "MAX_ITER" in sol.info["message"]


def test_a_setting_the_solver_rejects_is_a_status_not_an_exception():
    if "qpsolvers:daqp" not in INSTALLED:
        pytest.skip("daqp not installed")
    sol = make_solver("qpsolvers:daqp", no_such_setting=1.0).solve(FEASIBLE)
    assert sol.status is QPStatus.SOLVER_ERROR and "no_such_setting" in sol.info["message"]


def test_osqp_through_qpsolvers_prints_nothing(capsys):
    if "qpsolvers:osqp" not in INSTALLED:
        pytest.skip("osqp not installed")
    interior = QP.build(np.eye(2), [0.1, 0.2], [[1.0, 0.0]], [-5.0], [-1.0, -1.0], [1.0, 1.0])  # no active set
    assert make_solver("qpsolvers:osqp").solve(interior).status is QPStatus.OPTIMAL
    assert capsys.readouterr().out == ""


# ----------------------------------------------------------------------------- the filter


@pytest.mark.parametrize("solver", INSTALLED)
def test_safety_filter_matches_closed_form(solver):
    bars = [
        UnicycleCircleBarrier((1.0, 0.2), 0.4, dt=0.1, name="a"),
        UnicycleCircleBarrier((0.9, -0.5), 0.3, dt=0.1, name="b"),
    ]
    ref = SafetyFilter(bars, [-0.5, -1.5], [1.0, 1.5], solver="closed_form")
    flt = SafetyFilter(bars, [-0.5, -1.5], [1.0, 1.5], solver=solver)
    rng = np.random.default_rng(4)
    changed = 0
    for _ in range(12):
        state = np.array([rng.uniform(-0.2, 0.3), rng.uniform(-0.3, 0.3), rng.uniform(-0.5, 0.5)])
        u_nom = np.array([rng.uniform(0.5, 1.0), rng.uniform(-1.0, 1.0)])
        a, b = ref.filter(u_nom, state), flt.filter(u_nom, state)
        assert a.status is b.status, (a.message, b.message)
        np.testing.assert_allclose(b.u, a.u, atol=1e-6)
        changed += a.status is not FilterStatus.PASSED
    assert changed >= 3  # the filter really corrected commands
