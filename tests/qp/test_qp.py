"""QP backends: exact answers, infeasibility, warm updates, duals, registry, batch.

Convention under test: ``min ½xᵀPx + qᵀx  s.t.  A x ≥ b,  lb ≤ x ≤ ub`` and
``P x + q = Aᵀλ − μ`` (λ ≥ 0; μ > 0 at an upper bound, < 0 at a lower bound).
"""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.optimize import linprog

from safefilter.errors import InputError, SolverError, SolverNotFoundError
from safefilter.qp import QP, QPStatus, available_solvers, make_solver, registry, solve_qp
from safefilter.qp.backends import ClosedFormSolver, solve_batch, status_code
from safefilter.qp.backends.batch import STATUS_CODES

SOLVERS = available_solvers()
ITERATIVE = [s for s in SOLVERS if s != "closed_form"]
QPSOLVERS = [s for s in SOLVERS if s.startswith("qpsolvers:")]  # every installed qpsolvers solver
LARGE = [s for s in ("osqp", "clarabel", "cvxpy") if s in SOLVERS] + QPSOLVERS
TOL = 1e-6  # agreement of every backend with the exact answer

# The backends that do not solve every problem of test_backends_match_exact_answer within
# TOL, as measured here: "tol", the agreement on the problems they solve, and "unsolved",
# how many of the 10 feasible problems of an (n, m) case they do not solve (reported as
# SOLVER_ERROR, never INFEASIBLE). Every backend not listed solves all of them within TOL.
INEXACT: dict[str, dict] = {
    # ProxQP's primal-infeasibility tolerance (1e-4) cannot be set through qpsolvers' call:
    # it calls 3 degenerate feasible problems (2-3 rows active, others within 2e-4)
    # infeasible; on the others it agrees to 4e-9.
    "qpsolvers:proxqp": {"tol": TOL, "unsolved": {(2, 10): 2, (3, 10): 1}},
}


# ----------------------------------------------------------------------------- helpers


def random_feasible_qp(rng: np.random.Generator, n: int, m: int, *, inf_bounds: bool = False) -> QP:
    """A strictly convex QP with a known feasible point; some rows pass through it."""
    M = rng.normal(size=(n, n))
    P = M @ M.T / n + 0.5 * np.eye(n)
    lb = -rng.uniform(0.5, 2.0, size=n)
    ub = rng.uniform(0.5, 2.0, size=n)
    if inf_bounds:
        lb[rng.random(n) < 0.3] = -np.inf
        ub[rng.random(n) < 0.3] = np.inf
    x_feas = rng.uniform(np.maximum(lb, -2.0), np.minimum(ub, 2.0))
    A = rng.normal(size=(m, n))
    slack = rng.exponential(0.3, size=m) * (rng.random(m) < 0.7)
    b = A @ x_feas - slack
    q = rng.normal(size=n) * 4.0
    return QP.build(P, q, A, b, lb, ub)


def kkt_residuals(qp: QP, x: np.ndarray, lam: np.ndarray, mu: np.ndarray) -> dict[str, float]:
    """Largest violation of each KKT condition for the library's sign convention."""
    lam = np.asarray(lam)
    mu = np.asarray(mu)
    stationarity = qp.P @ x + qp.q - qp.A.T @ lam + mu
    row_slack = qp.A @ x - qp.b if qp.m else np.zeros(0)
    at_ub = np.isclose(x, qp.ub, atol=1e-7)
    at_lb = np.isclose(x, qp.lb, atol=1e-7)
    box_comp = np.where(mu > 0, ~at_ub, np.where(mu < 0, ~at_lb, False)) * np.abs(mu)
    return {
        "stationarity": float(np.max(np.abs(stationarity))),
        "primal": qp.max_violation(x),
        "dual_sign": float(max(0.0, -lam.min())) if lam.size else 0.0,
        "row_complementarity": float(np.max(np.abs(lam * row_slack))) if lam.size else 0.0,
        "box_complementarity": float(box_comp.max()) if mu.size else 0.0,
    }


def lp_feasible(qp: QP) -> bool:
    """Independent feasibility check of ``A x ≥ b, lb ≤ x ≤ ub`` by an LP (HiGHS)."""
    bounds = [(None if np.isinf(lo) else lo, None if np.isinf(hi) else hi) for lo, hi in zip(qp.lb, qp.ub)]
    res = linprog(
        np.zeros(qp.n),
        A_ub=-qp.A if qp.m else None,
        b_ub=-qp.b if qp.m else None,
        bounds=bounds,
        method="highs",
    )
    assert res.status in (0, 2), res.message
    return res.status == 0


def exact(qp: QP):
    return ClosedFormSolver().solve(qp)


# ----------------------------------------------------------------------------- registry


def test_available_solvers_are_the_importable_builtins():
    expected = {"closed_form"} | {s for s in ("osqp", "clarabel", "cvxpy") if importlib.util.find_spec(s)}
    if importlib.util.find_spec("qpsolvers"):
        import qpsolvers

        expected |= {f"qpsolvers:{s}" for s in qpsolvers.available_solvers}
    assert set(SOLVERS) == expected
    for name in SOLVERS:
        backend = make_solver(name)
        assert backend.name == name
        assert callable(backend.solve)


def test_unknown_solver_name_raises_not_found():
    with pytest.raises(SolverNotFoundError, match="unknown QP solver 'daqp_typo'"):
        make_solver("daqp_typo")


@pytest.mark.parametrize("name", ["osqp", "clarabel", "cvxpy"])
def test_missing_package_raises_not_found_naming_it(monkeypatch, name):
    monkeypatch.setattr(registry, "_importable", lambda module: module is None)
    assert available_solvers() == ["closed_form"]
    with pytest.raises(SolverNotFoundError, match=f"pip install {name}"):
        make_solver(name)
    with pytest.raises(ImportError):  # SolverNotFoundError is also an ImportError
        solve_qp(QP.build(np.eye(2), np.zeros(2)), solver=name)


# ----------------------------------------------------------------------------- known answers


@pytest.mark.parametrize("solver", SOLVERS)
def test_projection_onto_half_plane(solver):
    p = np.array([0.3, -0.4])
    a = np.array([2.0, 1.0])
    b = 1.5
    qp = QP.build(np.eye(2), -p, a[None], [b])  # no box at all
    sol = make_solver(solver).solve(qp)
    lam = (b - a @ p) / (a @ a)
    assert sol.status is QPStatus.OPTIMAL
    np.testing.assert_allclose(sol.x, p + lam * a, atol=TOL)
    np.testing.assert_allclose(sol.duals_rows, [lam], atol=TOL)
    np.testing.assert_allclose(sol.duals_box, [0.0, 0.0], atol=TOL)
    assert sol.objective == pytest.approx(qp.objective(sol.x), abs=1e-9)


@pytest.mark.parametrize("solver", SOLVERS)
def test_weighted_projection_onto_half_plane(solver):
    P = np.array([[2.0, 0.5], [0.5, 1.0]])
    p = np.array([-1.0, 0.5])
    a = np.array([1.0, -1.0])
    b = 0.5
    qp = QP.build(P, -P @ p, a[None], [b], [-10.0, -10.0], [10.0, 10.0])
    Pinv_a = np.linalg.solve(P, a)
    lam = (b - a @ p) / (a @ Pinv_a)
    sol = make_solver(solver).solve(qp)
    assert sol.status is QPStatus.OPTIMAL
    np.testing.assert_allclose(sol.x, p + lam * Pinv_a, atol=TOL)
    np.testing.assert_allclose(sol.duals_rows, [lam], atol=TOL)


@pytest.mark.parametrize("solver", SOLVERS)
def test_projection_onto_box_corner(solver):
    lb, ub = np.array([-1.0, -0.5]), np.array([1.0, 0.5])
    p = np.array([3.0, -2.0])  # beyond the (ub0, lb1) corner
    qp = QP.build(np.eye(2), -p, lb=lb, ub=ub)
    sol = make_solver(solver).solve(qp)
    assert sol.status is QPStatus.OPTIMAL
    np.testing.assert_allclose(sol.x, [1.0, -0.5], atol=TOL)
    # P x + q = −μ  →  μ = p − x: +2 at the upper bound of x0, −1.5 at the lower bound of x1
    np.testing.assert_allclose(sol.duals_box, [2.0, -1.5], atol=TOL)
    assert sol.duals_rows.shape == (0,)


@pytest.mark.parametrize("solver", SOLVERS)
def test_projection_onto_two_half_planes(solver):
    A = np.array([[1.0, 1.0], [1.0, -1.0]])  # x0 + x1 ≥ 2 and x0 − x1 ≥ 0 meet at (1, 1)
    b = np.array([2.0, 0.0])
    p = np.array([-0.5, 0.5])  # = (1, 1) − 1·a1 − 0.5·a2, inside the normal cone of the vertex
    qp = QP.build(np.eye(2), -p, A, b, [-5.0, -5.0], [5.0, 5.0])
    sol = make_solver(solver).solve(qp)
    assert sol.status is QPStatus.OPTIMAL
    np.testing.assert_allclose(sol.x, [1.0, 1.0], atol=TOL)
    np.testing.assert_allclose(sol.duals_rows, [1.0, 0.5], atol=TOL)


@pytest.mark.parametrize("solver", SOLVERS)
def test_unconstrained_minimizer_inside(solver):
    P = np.array([[3.0, 1.0], [1.0, 2.0]])
    x_star = np.array([0.2, -0.1])
    qp = QP.build(P, -P @ x_star, [[1.0, 0.0]], [-1.0], [-1.0, -1.0], [1.0, 1.0])
    sol = make_solver(solver).solve(qp)
    assert sol.status is QPStatus.OPTIMAL
    np.testing.assert_allclose(sol.x, x_star, atol=TOL)
    np.testing.assert_allclose(sol.duals_rows, [0.0], atol=TOL)
    np.testing.assert_allclose(sol.duals_box, [0.0, 0.0], atol=TOL)


@pytest.mark.parametrize("solver", SOLVERS)
def test_one_sided_and_infinite_bounds(solver):
    # x0 ≤ 0.5 only, x1 ≥ −0.25 only; target (2, −3) → (0.5, −0.25)
    qp = QP.build(np.eye(2), [-2.0, 3.0], lb=[-np.inf, -0.25], ub=[0.5, np.inf])
    sol = make_solver(solver).solve(qp)
    assert sol.status is QPStatus.OPTIMAL
    np.testing.assert_allclose(sol.x, [0.5, -0.25], atol=TOL)
    np.testing.assert_allclose(sol.duals_box, [1.5, -2.75], atol=TOL)


# ----------------------------------------------------------------------------- random problems


@pytest.mark.parametrize("m", [1, 3, 10])
@pytest.mark.parametrize("n", [2, 3])
def test_closed_form_satisfies_kkt_and_matches_cvxpy(n, m):
    rng = np.random.default_rng(100 * n + m)
    ref = make_solver("cvxpy") if "cvxpy" in SOLVERS else None
    for _ in range(12):
        qp = random_feasible_qp(rng, n, m, inf_bounds=True)
        sol = exact(qp)
        assert sol.status is QPStatus.OPTIMAL
        res = kkt_residuals(qp, sol.x, sol.duals_rows, sol.duals_box)
        assert res["stationarity"] < 1e-9 and res["primal"] < 1e-9, res
        assert res["dual_sign"] == 0.0 and res["row_complementarity"] < 1e-9, res
        assert res["box_complementarity"] < 1e-9, res
        if ref is not None:
            r = ref.solve(qp)
            assert r.status is QPStatus.OPTIMAL
            assert np.max(np.abs(r.x - sol.x)) <= TOL
            assert sol.objective == pytest.approx(r.objective, rel=TOL, abs=TOL)


@pytest.mark.parametrize("m", [1, 3, 10])
@pytest.mark.parametrize("n", [2, 3])
@pytest.mark.parametrize("solver", ITERATIVE)
def test_backends_match_exact_answer(solver, n, m):
    rng = np.random.default_rng(7 + 10 * n + m)
    backend = make_solver(solver)
    known = INEXACT.get(solver, {})
    worst, unsolved = 0.0, 0
    for _ in range(10):
        qp = random_feasible_qp(rng, n, m, inf_bounds=True)
        ref = exact(qp)
        sol = backend.solve(qp)
        if sol.status is not QPStatus.OPTIMAL and known.get("unsolved", {}).get((n, m), 0):
            assert sol.status is QPStatus.SOLVER_ERROR and sol.x is None, sol.info  # never "infeasible"
            unsolved += 1
            continue
        assert sol.status is QPStatus.OPTIMAL, sol.info
        worst = max(worst, float(np.max(np.abs(sol.x - ref.x))))
        assert sol.objective == pytest.approx(qp.objective(sol.x), rel=1e-9, abs=1e-9)
        res = kkt_residuals(qp, sol.x, sol.duals_rows, sol.duals_box)
        assert res["stationarity"] < 1e-5 and res["dual_sign"] < 1e-7, res
    assert worst <= known.get("tol", TOL)
    assert unsolved <= known.get("unsolved", {}).get((n, m), 0)


@pytest.mark.parametrize("m", [5, 15, 30])
@pytest.mark.parametrize("solver", [s for s in LARGE if s != "cvxpy"])
def test_ten_variables_agree_with_cvxpy(solver, m):
    if "cvxpy" not in SOLVERS:
        pytest.skip("cvxpy not installed")
    rng = np.random.default_rng(m)
    backend, ref = make_solver(solver), make_solver("cvxpy")
    for _ in range(4):
        qp = random_feasible_qp(rng, 10, m, inf_bounds=True)
        a, r = backend.solve(qp), ref.solve(qp)
        assert a.status is QPStatus.OPTIMAL and r.status is QPStatus.OPTIMAL
        assert np.max(np.abs(a.x - r.x)) <= TOL
        res = kkt_residuals(qp, a.x, a.duals_rows, a.duals_box)
        assert res["stationarity"] < 1e-5 and res["primal"] < 1e-7, res


def test_closed_form_general_path_matches_two_variable_fast_path():
    # n = 3 goes through the general enumeration; a decoupled third variable with
    # minimizer 0 inside its box must leave the first two exactly as for n = 2.
    rng = np.random.default_rng(3)
    for _ in range(30):
        qp2 = random_feasible_qp(rng, 2, int(rng.integers(1, 6)), inf_bounds=True)
        P3 = np.zeros((3, 3))
        P3[:2, :2] = qp2.P
        P3[2, 2] = 1.0
        qp3 = QP.build(
            P3,
            np.r_[qp2.q, 0.0],
            np.c_[qp2.A, np.zeros(qp2.m)],
            qp2.b,
            np.r_[qp2.lb, -1.0],
            np.r_[qp2.ub, 1.0],
        )
        s2, s3 = exact(qp2), exact(qp3)
        assert s2.status is s3.status is QPStatus.OPTIMAL
        np.testing.assert_allclose(s3.x, np.r_[s2.x, 0.0], atol=1e-10)
        np.testing.assert_allclose(s3.duals_rows, s2.duals_rows, atol=1e-9)


# ----------------------------------------------------------------------------- infeasible

INFEASIBLE = {
    "contradicting rows": QP.build(np.eye(2), [0.0, 0.0], [[1.0, 0.0], [-1.0, 0.0]], [1.0, 0.0]),
    "rows contradict box": QP.build(np.eye(2), [1.0, 0.0], [[1.0, 1.0]], [5.0], [-1.0, -1.0], [1.0, 1.0]),
    "pairwise feasible triangle": QP.build(
        np.eye(2), [0.0, 0.0], [[1.0, 0.0], [0.0, 1.0], [-1.0, -1.0]], [0.0, 0.0, 1.0]
    ),
    "zero row": QP.build(np.eye(2), [0.0, 0.0], [[0.0, 0.0]], [0.5], [-1.0, -1.0], [1.0, 1.0]),
    "three variables": QP.build(
        np.diag([1.0, 2.0, 3.0]),
        [1.0, -1.0, 0.5],
        [[1.0, 1.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]],
        [1.0, 0.0, 0.0, 0.0],
    ),
}


@pytest.mark.parametrize("case", sorted(INFEASIBLE))
@pytest.mark.parametrize("solver", SOLVERS)
def test_infeasible_reported_by_every_backend(solver, case):
    qp = INFEASIBLE[case]
    assert not lp_feasible(qp)
    sol = make_solver(solver).solve(qp)
    assert sol.status is QPStatus.INFEASIBLE, sol.info
    assert sol.x is None


@pytest.mark.parametrize("solver", SOLVERS)
def test_parallel_and_duplicate_rows_feasible(solver):
    # x0 ≥ 1 twice (duplicate) and −x0 ≥ −1 (parallel): the feasible set is the line x0 = 1
    qp = QP.build(np.eye(2), [0.0, -0.3], [[1.0, 0.0], [1.0, 0.0], [-1.0, 0.0]], [1.0, 1.0, -1.0])
    sol = make_solver(solver).solve(qp)
    assert sol.status is QPStatus.OPTIMAL
    np.testing.assert_allclose(sol.x, [1.0, 0.3], atol=TOL)
    res = kkt_residuals(qp, sol.x, sol.duals_rows, sol.duals_box)
    assert res["stationarity"] < 1e-5


# ----------------------------------------------------------------------------- warm updates


@pytest.mark.parametrize("solver", SOLVERS)
def test_warm_resolves_equal_fresh_solves(solver):
    rng = np.random.default_rng(11)
    warm = make_solver(solver)
    base = random_feasible_qp(rng, 2, 3)
    problems = []
    for k in range(12):
        A = base.A + 0.3 * rng.normal(size=base.A.shape) * (k % 3 == 1)
        b = base.b + 0.3 * rng.normal(size=base.m) * (k % 2 == 0)
        q = base.q + rng.normal(size=2)
        P = base.P * (1.0 + 0.5 * (k % 4 == 3))
        problems.append(QP.build(P, q, A, b, base.lb, base.ub))
    # same shape, infeasible (x0 + x1 ≥ 1 and −x0 − x1 ≥ 0), in the middle of the sequence
    infeasible = QP.build(base.P, base.q, [[1.0, 1.0], [-1.0, -1.0], [0.0, 1.0]], [1.0, 0.0, 0.0], base.lb, base.ub)
    problems.insert(6, infeasible)
    # structural zeros appear and disappear in A and in P's off-diagonal: the stored
    # (dense) patterns must not change
    P_diag = np.diag(np.diag(base.P))
    problems.append(
        QP.build(P_diag, base.q, [[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]], [-0.2, -0.3, -1.0], base.lb, base.ub)
    )
    problems.append(QP.build(base.P, base.q, [[0.5, 0.7], [0.0, 1.0], [1.0, 1.0]], [0.1, -0.3, 0.2], base.lb, base.ub))
    problems.append(problems[0])  # identical data again: nothing to update
    for qp in problems:
        w = warm.solve(qp)
        f = make_solver(solver).solve(qp)
        ref = exact(qp)
        assert w.status is f.status is ref.status
        if ref.status is QPStatus.OPTIMAL:
            assert np.max(np.abs(w.x - f.x)) <= TOL
            assert np.max(np.abs(w.x - ref.x)) <= TOL
    if solver in ("osqp", "clarabel"):
        assert warm.setups == 1  # one workspace, updated in place the whole time


@pytest.mark.parametrize("solver", [s for s in ("osqp", "clarabel") if s in SOLVERS])
def test_shape_change_rebuilds_and_stays_correct(solver):
    rng = np.random.default_rng(5)
    backend = make_solver(solver)
    for m in (1, 3, 3, 1, 10):
        qp = random_feasible_qp(rng, 2, m)
        sol = backend.solve(qp)
        assert sol.status is QPStatus.OPTIMAL
        assert np.max(np.abs(sol.x - exact(qp).x)) <= TOL
    assert backend.setups == 4  # (1), (3) reused once, (1), (10)


def test_clarabel_structure_depends_on_finite_bounds():
    if "clarabel" not in SOLVERS:
        pytest.skip("clarabel not installed")
    backend = make_solver("clarabel")
    qp_a = QP.build(np.eye(2), [-2.0, 0.0], lb=[-1.0, -1.0], ub=[1.0, 1.0])
    qp_b = QP.build(np.eye(2), [-2.0, 0.0], lb=[-1.0, -1.0], ub=[np.inf, 1.0])
    np.testing.assert_allclose(backend.solve(qp_a).x, [1.0, 0.0], atol=TOL)
    np.testing.assert_allclose(backend.solve(qp_b).x, [2.0, 0.0], atol=TOL)
    assert backend.setups == 2


# ----------------------------------------------------------------------------- errors


def test_closed_form_rejects_more_than_three_variables():
    qp = QP.build(np.eye(4), np.zeros(4))
    with pytest.raises(SolverError, match="1..3 variables"):
        ClosedFormSolver().solve(qp)
    with pytest.raises(SolverError):
        solve_batch(np.eye(4), np.zeros((2, 4)), np.zeros((2, 1, 4)), np.zeros((2, 1)))


def test_closed_form_reports_non_positive_definite_P():
    qp = QP.build(np.array([[1.0, 2.0], [2.0, 1.0]]), [0.0, 0.0])
    sol = ClosedFormSolver().solve(qp)
    assert sol.status is QPStatus.SOLVER_ERROR
    assert "positive definite" in sol.info["message"]


@pytest.mark.parametrize("field", ["q", "A"])
@pytest.mark.parametrize("solver", SOLVERS)
def test_non_finite_data_gives_solver_error_not_exception(solver, field):
    data = dict(P=np.eye(2), q=np.zeros(2), A=np.array([[1.0, 1.0]]), b=np.array([1.0]), lb=-np.ones(2), ub=np.ones(2))
    data[field] = data[field].copy()
    data[field].flat[0] = np.nan
    qp = QP(**data)  # bypasses QP.build's validation on purpose
    sol = make_solver(solver).solve(qp)
    assert sol is not None
    assert sol.status is QPStatus.SOLVER_ERROR
    assert sol.x is None and "non-finite" in sol.info["message"]


@pytest.mark.parametrize("solver", SOLVERS)
def test_backend_exception_becomes_solver_error(solver, monkeypatch):
    backend = make_solver(solver)

    def boom(qp):
        raise RuntimeError("backend exploded")

    monkeypatch.setattr(backend, "_solve", boom)
    sol = backend.solve(QP.build(np.eye(2), np.zeros(2)))
    assert sol.status is QPStatus.SOLVER_ERROR
    assert sol.x is None
    assert "backend exploded" in sol.info["message"]
    assert sol.solver == solver


def test_impossible_box_bounds():
    with pytest.raises(InputError, match=r"\+inf"):
        QP.build(np.eye(2), np.zeros(2), lb=[np.inf, 0.0], ub=[np.inf, 1.0])
    by_hand = QP(
        P=np.eye(2),
        q=np.zeros(2),
        A=np.zeros((0, 2)),
        b=np.zeros(0),
        lb=np.array([np.inf, 0.0]),
        ub=np.array([np.inf, 1.0]),
    )
    assert ClosedFormSolver().solve(by_hand).status is QPStatus.INFEASIBLE
    with pytest.raises(InputError):
        solve_batch(np.eye(2), np.zeros((1, 2)), np.zeros((1, 0, 2)), np.zeros((1, 0)), [np.inf, 0.0], [np.inf, 1.0])


def test_osqp_prints_nothing(capsys):
    if "osqp" not in SOLVERS:
        pytest.skip("osqp not installed")
    backend = make_solver("osqp")
    sol = backend.solve(QP.build(np.eye(2), [0.1, 0.2], [[1.0, 0.0]], [-5.0], [-1.0, -1.0], [1.0, 1.0]))
    assert sol.status is QPStatus.OPTIMAL and sol.info["polish"] != 1  # no active set to polish
    assert capsys.readouterr().out == ""


# ----------------------------------------------------------------------------- batch


def _random_batch(rng, B, n, m, *, shared_P):
    if shared_P:
        M = rng.normal(size=(n, n))
        P = M @ M.T + 0.3 * np.eye(n)
    else:
        M = rng.normal(size=(B, n, n))
        P = M @ np.swapaxes(M, 1, 2) + 0.3 * np.eye(n)
    q = rng.normal(size=(B, n)) * 3.0
    A = rng.normal(size=(B, m, n))
    b = rng.normal(size=(B, m))
    lb = -rng.uniform(0.5, 2.0, size=(B, n))
    ub = rng.uniform(0.5, 2.0, size=(B, n))
    lb[rng.random((B, n)) < 0.2] = -np.inf
    ub[rng.random((B, n)) < 0.2] = np.inf
    return P, q, A, b, lb, ub


@pytest.mark.parametrize("m", [0, 1, 3, 10])
@pytest.mark.parametrize("n", [1, 2, 3])
def test_batch_equals_scalar_closed_form(n, m):
    rng = np.random.default_rng(n * 31 + m)
    B = 60
    P, q, A, b, lb, ub = _random_batch(rng, B, n, m, shared_P=(m % 2 == 1))
    out = solve_batch(P, q, A, b, lb, ub)
    assert out.x.shape == (B, n) and out.status.shape == (B,) and out.active_rows.shape == (B, m)
    statuses = out.statuses()
    n_infeasible = 0
    for i in range(B):
        Pi = P if P.ndim == 2 else P[i]
        qp = QP.build(Pi, q[i], A[i], b[i], lb[i], ub[i])
        s = exact(qp)
        assert statuses[i] is s.status
        assert out.status[i] == status_code(s.status) and STATUS_CODES[out.status[i]] is s.status
        if s.status is QPStatus.OPTIMAL:
            np.testing.assert_allclose(out.x[i], s.x, atol=1e-9)
            assert out.objective[i] == pytest.approx(s.objective, abs=1e-9)
            np.testing.assert_allclose(out.duals_rows[i], s.duals_rows, atol=1e-8)
            np.testing.assert_allclose(out.duals_box[i], s.duals_box, atol=1e-8)
            slack = A[i] @ out.x[i] - b[i]
            assert np.all(np.abs(slack[out.active_rows[i]]) < 1e-8)
            assert np.all(out.active_rows[i][s.duals_rows > 1e-9])
        else:
            n_infeasible += 1
            assert np.isnan(out.x[i]).all() and not out.active_rows[i].any()
    assert out.ok.sum() == B - n_infeasible
    if n >= 2 and m >= 3:
        assert 0 < n_infeasible < B  # the random batch really mixes both cases


def test_batch_reports_non_pd_problem_individually():
    P = np.stack([np.eye(2), np.array([[1.0, 2.0], [2.0, 1.0]]), 2 * np.eye(2)])
    q = np.array([[-1.0, 0.0], [0.0, 0.0], [0.0, -4.0]])
    A = np.zeros((3, 0, 2))
    b = np.zeros((3, 0))
    out = solve_batch(P, q, A, b, [-1.0, -1.0], [1.0, 1.0])
    assert out.statuses() == [QPStatus.OPTIMAL, QPStatus.SOLVER_ERROR, QPStatus.OPTIMAL]
    np.testing.assert_allclose(out.x[0], [1.0, 0.0])
    np.testing.assert_allclose(out.x[2], [0.0, 1.0])


def test_batch_input_errors():
    q = np.zeros((4, 2))
    with pytest.raises(InputError, match="A must have shape"):
        solve_batch(np.eye(2), q, np.zeros((4, 2)), np.zeros((4, 1)))
    with pytest.raises(InputError, match="b must have shape"):
        solve_batch(np.eye(2), q, np.zeros((4, 1, 2)), np.zeros((4, 2)))
    with pytest.raises(InputError, match="P must have shape"):
        solve_batch(np.eye(3), q, np.zeros((4, 1, 2)), np.zeros((4, 1)))
    with pytest.raises(InputError, match="non-finite"):
        solve_batch(np.eye(2), np.full((4, 2), np.nan), np.zeros((4, 1, 2)), np.zeros((4, 1)))
    with pytest.raises(InputError, match="empty box"):
        solve_batch(np.eye(2), q, np.zeros((4, 1, 2)), np.zeros((4, 1)), [1.0, 0.0], [0.0, 0.0])


# ----------------------------------------------------------------------------- property test

_small_int = st.integers(-3, 3).map(float)
_bound = st.one_of(st.just(np.inf), st.integers(0, 3).map(float))


@st.composite
def degenerate_qps(draw):
    """Small integer data: parallel, duplicate and zero rows, coincident vertices."""
    n = draw(st.integers(1, 3))
    m = draw(st.integers(0, 5))
    M = np.array(draw(st.lists(_small_int, min_size=n * n, max_size=n * n))).reshape(n, n)
    P = M.T @ M + np.eye(n)
    q = np.array(draw(st.lists(_small_int, min_size=n, max_size=n)))
    A = np.array(draw(st.lists(_small_int, min_size=m * n, max_size=m * n))).reshape(m, n)
    b = np.array(draw(st.lists(_small_int, min_size=m, max_size=m)))
    lo = np.array(draw(st.lists(_bound, min_size=n, max_size=n)))
    hi = np.array(draw(st.lists(_bound, min_size=n, max_size=n)))
    return QP.build(P, q, A, b, -lo, hi)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(qp=degenerate_qps())
def test_closed_form_is_exact_on_degenerate_integer_problems(qp):
    sol = exact(qp)
    if lp_feasible(qp):
        assert sol.status is QPStatus.OPTIMAL
        res = kkt_residuals(qp, sol.x, sol.duals_rows, sol.duals_box)
        assert max(res.values()) < 1e-8, res
    else:
        assert sol.status is QPStatus.INFEASIBLE
    batch = solve_batch(qp.P, qp.q[None], qp.A[None], qp.b[None], qp.lb, qp.ub)
    assert batch.statuses()[0] is sol.status
    if sol.status is QPStatus.OPTIMAL:
        np.testing.assert_allclose(batch.x[0], sol.x, atol=1e-9)
