"""The filter's cheap paths for small arrays give the numbers of the plain array code: the
plain-float cut row and active flag of one barrier at one point (the same sums in the same order;
the check allows the last bit a fused multiply-add in another CPU's BLAS would move), the batch's
column-wise box clip, the batch evaluator's unscattered full batch, the batch's status counts."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from safefilter import FilterStatus, FunctionBarrier, SafetyFilter, UnicycleCircleBarrier
from safefilter.barriers.analytic import go_to_goal, unicycle_step
from safefilter.filter import PolicyOutcome, register_policy, rows
from safefilter.filter.config import prepare_commands
from safefilter.filter.engine import BatchEvaluator
from safefilter.filter.policies import INFEASIBILITY_POLICIES


def _array_cut_rows(values, grads, thresholds, points):
    A = grads.transpose(1, 0, 2)
    U = points[:, None] if points.ndim == 1 else points[:, :, None]
    return A, (thresholds - values).T + (A @ U)[..., 0]


def _array_tight(A, b, X, m, tol):
    res = (A @ X[:, :, None])[..., 0] - b
    return (res <= tol * (1.0 + np.abs(b))).reshape(X.shape[0], -1, m).any(axis=1)


@pytest.mark.parametrize("n", [1, 2, 3])
def test_one_cut_row_in_floats_is_the_array_formula(n):
    rng = np.random.default_rng(n)
    for _ in range(3000):
        scale = rng.choice([1e-6, 1.0, 1e6])
        V, T = rng.normal(size=(1, 1)) * scale, rng.normal(size=(1, 1)) * scale
        G, U = rng.normal(size=(1, 1, n)) * scale, rng.normal(size=(1, n))
        A, b = rows.cut_rows(V, G, T, U)
        A_ref, b_ref = _array_cut_rows(V, G, T, U)
        # the same sums in the same order: equal here; a BLAS that fuses the multiply-add on another CPU
        # may move the last bit, so the check allows a few ulps of the largest term
        big = max(abs(float(T[0, 0] - V[0, 0])), float(np.abs(G * U).sum()), 1e-300)
        assert np.array_equal(A, A_ref) and b.shape == b_ref.shape
        assert abs(float(b[0, 0] - b_ref[0, 0])) <= 4 * np.finfo(float).eps * big


@pytest.mark.parametrize("n", [1, 2, 3])
def test_one_active_flag_in_floats_is_the_array_flag_on_the_tolerance_s_edge(n):
    rng = np.random.default_rng(10 + n)
    tol, flags = 1e-9, []
    for _ in range(5000):
        A, X = rng.normal(size=(1, 1, n)) * rng.choice([1e-4, 1.0, 1e4]), rng.normal(size=(1, n))
        ax = (A @ X[:, :, None])[..., 0]
        # near the tolerance tol·(1 + |b|), just inside it and just outside it (by far more than a
        # rounding of a·x, which a fused multiply-add in another CPU's BLAS could move)
        b = ax - tol * (1.0 + np.abs(ax)) * rng.choice([0.0, 1.0 - 1e-3, 1.0 + 1e-3, 2.0])
        got, ref = rows.tight_barriers(A, b, X, 1, tol), _array_tight(A, b, X, 1, tol)
        assert got.shape == ref.shape == (1, 1) and got.dtype == ref.dtype and got[0, 0] == ref[0, 0]
        flags.append(bool(ref[0, 0]))
    assert 0 < sum(flags) < len(flags)  # both outcomes were exercised


def _unicycle_runs(flt, starts=4, steps=150):
    out = []
    for y in np.linspace(-0.3, 0.3, starts):
        state = np.array([0.0, y, 0.1 * y])
        for _ in range(steps):
            res = flt.filter(go_to_goal(state, np.array([4.0, 0.0])), state)
            out.append(res)
            state = unicycle_step(state, res.u, 0.05)
    return out


@pytest.mark.parametrize("autograd", [False, True])
def test_filter_with_the_float_path_returns_the_array_path_s_results(monkeypatch, autograd):
    bar = UnicycleCircleBarrier((2.0, 0.1), 0.5, dt=0.05, lookahead=0.2, gamma=0.2)
    if autograd:
        bar = FunctionBarrier(h_now=bar.h_now, h_next=bar.h_next, gamma=bar.gamma, name="obstacle")
    results = {}
    for fast in (False, True):
        monkeypatch.setattr(rows, "FLOAT_PATH", fast)
        flt = SafetyFilter([bar], (0.0, -2.0), (1.0, 2.0), weights=(1.0, 0.01))
        results[fast] = _unicycle_runs(flt, steps=60 if autograd else 150)
    projected = 0
    for plain, fast in zip(results[False], results[True]):
        np.testing.assert_allclose(fast.u, plain.u, rtol=0, atol=1e-9)
        assert fast.u.tobytes() == plain.u.tobytes()  # in fact the very same numbers
        assert fast.status is plain.status and fast.active == plain.active
        assert fast.h_next == plain.h_next and fast.margin == plain.margin and fast.message == plain.message
        projected += fast.status is FilterStatus.PROJECTED
    assert projected > 10


def test_batch_clip_by_columns_is_the_broadcast_clip():
    rng = np.random.default_rng(4)
    for n in (1, 2, 3, 5):
        lb, ub = -rng.uniform(0.1, 1.0, n), rng.uniform(0.1, 1.0, n)
        for B in (1, 15, 16, 300):
            U = rng.uniform(-1.5, 1.5, (B, n))
            U[rng.random((B, n)) < 0.3] = 0.0
            a, ubar, clipped = prepare_commands(U, lb, ub)
            ref = np.minimum(np.maximum(U, lb), ub)
            assert ubar.tobytes() == ref.tobytes() and ubar.shape == ref.shape
            np.testing.assert_array_equal(clipped, (ref != U).any(axis=1))
            assert clipped.dtype == bool and clipped.shape == (B,)


def test_batch_evaluator_scatters_rows_given_out_of_order():
    """Rows in order are evaluated on the batch as it is; rows out of order (the engine's still +
    restarted rows) are put back where they belong."""
    calls = []

    def h_next(obs, u):
        calls.append(u.detach().numpy().copy())
        return 1.0 - u[..., 0] - 2.0 * u[..., 1] + torch.as_tensor(obs, dtype=u.dtype)

    bar = FunctionBarrier(h_now=lambda o: np.zeros(np.shape(o)), h_next=h_next, gamma=0.5, name="plane")
    B = 6
    obs = np.arange(B, dtype=np.float64)
    base = np.zeros((B, 2))
    U = np.column_stack([np.arange(B) * 0.1, np.arange(B) * -0.2])
    for order in (np.arange(B), np.array([3, 4, 5, 0, 1, 2]), np.array([5, 1, 0, 2, 4, 3])):
        ev = BatchEvaluator([bar], obs, base, np.arange(B), (None,))
        calls.clear()
        V = ev.evaluate(order, U[order])
        np.testing.assert_array_equal(calls[0], U)  # the full batch has row i at its place i
        np.testing.assert_allclose(V[0], 1.0 - U[order, 0] - 2.0 * U[order, 1] + obs[order], atol=1e-15)
        Vv = ev.verify(order, U[order])
        Vl, Gl = ev.linearize(order, U[order])  # from the kept graph of the verify pass
        np.testing.assert_array_equal(Vv, V)
        np.testing.assert_array_equal(Vl, V)
        np.testing.assert_allclose(Gl[0], np.tile([-1.0, -2.0], (B, 1)), atol=0)


@pytest.fixture
def mixed_policy():
    """A policy that answers PASSED, PROJECTED, RELAXED and FALLBACK_HOLD in turn (counted in the message)."""
    order = [FilterStatus.PASSED, FilterStatus.PROJECTED, FilterStatus.RELAXED, FilterStatus.FALLBACK_HOLD]

    def policy(ctx):
        return PolicyOutcome(
            u=np.tile(ctx.backup, (ctx.k, 1)), status=[order[i % 4] for i in range(ctx.k)], message="mixed"
        )

    register_policy("test-mixed", policy)
    yield "test-mixed"
    INFEASIBILITY_POLICIES.pop("test-mixed")


def test_batch_status_counts_are_those_of_the_returned_statuses(mixed_policy):
    def h_next(obs, u):  # infeasible for obs > 0.5 (needs v ≥ obs + 0.6 > 1), else a half-plane
        return u[..., 0] - torch.as_tensor(obs, dtype=u.dtype) - 0.6 * (torch.as_tensor(obs, dtype=u.dtype) > 0.5)

    bar = FunctionBarrier(h_now=lambda o: np.zeros(np.shape(o)), h_next=h_next, gamma=1.0, name="v")
    flt = SafetyFilter([bar], [-1.0, -1.0], [1.0, 1.0], on_infeasible=mixed_policy)
    rng = np.random.default_rng(7)
    B = 40
    obs = rng.uniform(-0.5, 1.0, B)
    U = np.column_stack([rng.uniform(-1.0, 1.0, B), rng.uniform(-1.0, 1.0, B)])
    res = flt.filter_batch(U, obs)
    assert res.status.dtype == object and all(isinstance(s, FilterStatus) for s in res.status)
    counts = {s.value: int(sum(r is s for r in res.status)) for s in FilterStatus}
    assert res.message.split(";")[0] == ", ".join(f"{k} {v}" for k, v in counts.items() if v)
    assert counts["relaxed"] and counts["fallback_hold"] and counts["projected"] and counts["passed"]
    for i in range(B):  # each row as filter() answers it alone
        one = flt.filter(U[i], float(obs[i]))
        if "mixed" in one.message:
            continue  # the policy's answer depends on the row's place among the policy rows
        assert res.status[i] is one.status
        np.testing.assert_allclose(res.u[i], one.u, atol=1e-9)
