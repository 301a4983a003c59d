"""The QP side's cheap paths give the plain path's numbers: the closed-form solver's kept P / box
pieces, the column-wise checks of a batch of answers, the batch statuses as one object array."""

from __future__ import annotations

import numpy as np
import pytest

from safefilter.filter.solving import FilterSolver
from safefilter.qp import QP, QPStatus
from safefilter.qp import validate as V
from safefilter.qp.backends import ClosedFormSolver


def _problems(seed: int, count: int):
    rng = np.random.default_rng(seed)
    for _ in range(count):
        m = int(rng.integers(0, 4))
        L = rng.normal(size=(2, 2))
        P = L @ L.T + rng.uniform(0.01, 1.0) * np.eye(2)
        if rng.random() < 0.3:
            P = np.diag(rng.uniform(0.01, 2.0, 2))
        lb = rng.uniform(-2.0, -0.1, 2)
        ub = rng.uniform(0.1, 2.0, 2)
        if rng.random() < 0.2:
            lb[rng.integers(0, 2)] = -np.inf
        if rng.random() < 0.2:
            ub[rng.integers(0, 2)] = np.inf
        yield (P.tolist(), rng.normal(size=2).tolist(), rng.normal(size=(m, 2)).tolist(),
               rng.normal(size=m).tolist(), lb.tolist(), ub.tolist())  # fmt: skip


def test_closed_form_keeps_p_and_box_pieces_without_changing_an_answer():
    """One solver over problems whose P and box change (sometimes), against a fresh solver per
    problem (nothing kept): the same answers, bit for bit, and the same statuses."""
    kept = ClosedFormSolver()
    previous = None
    for i, (P, q, A, b, lb, ub) in enumerate(_problems(0, 600)):
        if previous is not None and i % 3:  # two problems in three reuse the last P and box
            P, lb, ub = previous
        previous = (P, lb, ub)
        x, st, msg = kept.solve_lists(P, q, A, b, lb, ub)
        x_ref, st_ref, msg_ref = ClosedFormSolver().solve_lists(P, q, A, b, lb, ub)
        assert st is st_ref and msg == msg_ref and x == x_ref
        sol = kept.solve(QP.build(np.array(P), np.array(q), np.array(A).reshape(len(b), 2), np.array(b), lb, ub))
        assert sol.status is st_ref
        if x_ref is not None:
            assert sol.x.tolist() == x_ref


def test_closed_form_sees_a_box_and_p_changed_in_place():
    solver = ClosedFormSolver()
    P, q, A, b = [[1.0, 0.5], [0.5, 1.0]], [-2.0, 0.0], [], []
    lb, ub = [-1.0, -1.0], [1.0, 1.0]
    assert solver.solve_lists(P, q, A, b, lb, ub)[0] == [1.0, -0.5]  # at u0 = 1, x1 = −x0 / 2
    ub[0] = 0.5  # the same list object, a new value (a stale box gives [0.5, -0.5])
    assert solver.solve_lists(P, q, A, b, lb, ub)[0] == [0.5, -0.25]
    P[0][1] = P[1][0] = 0.0  # a stale P⁻¹ keeps the coupling
    assert solver.solve_lists(P, q, A, b, lb, ub)[0] == [0.5, 0.0]


def test_closed_form_not_positive_definite_after_a_kept_one():
    solver = ClosedFormSolver()
    lb, ub = [-1.0, -1.0], [1.0, 1.0]
    assert solver.solve_lists([[1.0, 0.0], [0.0, 1.0]], [0.0, 0.0], [], [], lb, ub)[1] is QPStatus.OPTIMAL
    x, st, msg = solver.solve_lists([[1.0, 2.0], [2.0, 1.0]], [0.0, 0.0], [], [], lb, ub)
    assert x is None and st is QPStatus.SOLVER_ERROR and "positive definite" in msg


def _points(rng, k, n, m):
    A = rng.normal(size=(k, m, n))
    X = rng.uniform(-1.2, 1.2, size=(k, n))
    X[rng.random(size=(k, n)) < 0.05] = rng.choice([np.nan, np.inf, -np.inf])
    Xs = np.nan_to_num(X, nan=0.0, posinf=0.0, neginf=0.0)
    b = (A * Xs[:, None, :]).sum(-1) + rng.choice([0.0, 1e-7, -1e-7, -2e-6, 0.1], size=(k, m))
    lb = -np.ones(n) * rng.choice([1.0, np.inf])
    ub = np.ones(n) * rng.choice([1.0, 1.0 + 1e-7, np.inf])
    return X, A, b, lb, ub


@pytest.mark.parametrize("n", [1, 2, 3, 4])
def test_checking_a_batch_by_columns_is_the_vectorized_check(monkeypatch, n):
    rng = np.random.default_rng(n)
    unusable = 0
    for _ in range(300):
        k, m = int(rng.integers(16, 120)), int(rng.integers(0, 5))
        X, A, b, lb, ub = _points(rng, k, n, m)
        X1, why1 = V.validate_points(X, A, b, lb, ub)
        monkeypatch.setattr(V, "_COLUMNS_FROM", 10**9)  # the vectorized check
        X2, why2 = V.validate_points(X, A, b, lb, ub)
        monkeypatch.undo()
        assert np.array_equal(X1, X2, equal_nan=True) and why1 == why2
        assert X1.tobytes() == X2.tobytes()
        unusable += len(why1)
    assert unusable > 0


def test_clip_to_box_is_minimum_of_maximum():
    rng = np.random.default_rng(1)
    for k, n in [(1, 2), (15, 2), (16, 1), (200, 3), (50, 4), (50, 6)]:
        X = rng.uniform(-2.0, 2.0, (k, n))
        X[rng.random((k, n)) < 0.1] = np.nan
        lb, ub = -rng.uniform(0.0, 1.0, n), rng.uniform(0.0, 1.0, n)
        got = V.clip_to_box(X, lb, ub)
        ref = np.minimum(np.maximum(X, lb), ub)
        assert got.tobytes() == ref.tobytes() and got is not X


def test_batch_statuses_are_an_object_array_and_a_policy_gets_a_list():
    solver = FilterSolver("closed_form", {}, 2)
    P, lb, ub = np.eye(2), -np.ones(2), np.ones(2)
    q = np.array([[-0.5, 0.0], [0.0, 0.0], [0.0, 0.0]])
    A = np.array([[[1.0, 0.0]], [[1.0, 0.0]], [[0.0, 1.0]]])
    b = np.array([[0.0], [2.0], [0.5]])  # optimal, infeasible (x0 ≥ 2 in the box), optimal
    X, statuses, why = solver.solve(P, q, A, b, lb, ub, vectorized=True)
    assert isinstance(statuses, np.ndarray) and statuses.dtype == object
    assert statuses.tolist() == [QPStatus.OPTIMAL, QPStatus.INFEASIBLE, QPStatus.OPTIMAL]
    assert why[0] == why[2] == "" and "infeasible" in why[1]
    np.testing.assert_allclose(X[[0, 2]], [[0.5, 0.0], [0.0, 0.5]], atol=1e-12)
    assert np.isnan(X[1]).all()
    X_cb, st_cb = solver.callback(vectorized=True)(P, q, A, b, lb, ub)
    assert type(st_cb) is list and st_cb == statuses.tolist()
