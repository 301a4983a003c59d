"""The one cutting-plane engine: filter() and filter_batch() agree row by row; what a policy is given."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from safefilter import ConfigError, FilterStatus, SafetyFilter
from safefilter.barriers import FunctionBarrier, UnicycleCircleBarrier
from safefilter.filter import PolicyContext, PolicyOutcome, register_policy
from safefilter.filter.policies import INFEASIBILITY_POLICIES
from safefilter.filter.rows import cut_rows, tight_barriers


def _wavy(gamma=0.4):
    """A barrier that is not concave in u (re-linearizations, restarts at the backup):
    h_next = 0.25 − (v − 0.3·sin(3ω) − c)² − 0.1·cos(4ω), for B robots (obs: (B,) offsets c) or one (a float)."""

    def h_next(obs, u):
        off = torch.as_tensor(obs, dtype=u.dtype)
        return 0.25 - (u[..., 0] - 0.3 * torch.sin(3.0 * u[..., 1]) - off) ** 2 - 0.1 * torch.cos(4.0 * u[..., 1])

    def h_now(obs):
        return torch.full(np.shape(obs), 0.05, dtype=torch.float64) if np.ndim(obs) else 0.05

    return FunctionBarrier(h_now=h_now, h_next=h_next, gamma=gamma, name="wavy")


@pytest.mark.parametrize("policy", ["brake", "slack", "hold"])
def test_filter_and_filter_batch_agree_on_a_nonconcave_barrier(policy):
    rng = np.random.default_rng(5)
    B = 40
    offsets = rng.uniform(-0.6, 0.6, B)
    U = np.column_stack([rng.uniform(-1, 1, B), rng.uniform(-1.5, 1.5, B)])
    flt = SafetyFilter([_wavy()], [-1.0, -1.5], [1.0, 1.5], on_infeasible=policy, backup=[0.0, 0.2])
    batch = flt.filter_batch(U, offsets)
    statuses = set()
    for i in range(B):
        flt.reset()  # "hold" has no last command in either path
        one = flt.filter(U[i], float(offsets[i]))
        statuses.add(one.status)
        assert batch.status[i] is one.status, (i, batch.message, one.message)
        assert batch.n_linearizations[i] == one.n_linearizations
        np.testing.assert_allclose(batch.u[i], one.u, atol=1e-9)
        np.testing.assert_allclose(batch.h_next["wavy"][i], one.h_next["wavy"], atol=1e-9)
        assert bool(batch.active["wavy"][i]) == one.active["wavy"]
    # the draw exercises more than one path of the loop
    assert FilterStatus.PROJECTED in statuses and len(statuses) >= 2


def test_cut_rows_are_the_linearized_condition():
    rng = np.random.default_rng(0)
    m, k, n = 3, 4, 2
    V, G, T, U0 = rng.normal(size=(m, k)), rng.normal(size=(m, k, n)), rng.normal(size=(m, k)), rng.normal(size=(k, n))
    A, b = cut_rows(V, G, T, U0)
    u = rng.normal(size=(k, n))
    # the row a·u ≥ b is h(u0) + ∇h·(u − u0) ≥ (1 − γ) h_now, i.e. the first-order condition
    lhs = V.T + np.einsum("mkn,kn->km", G, u - U0) - T.T
    np.testing.assert_allclose((A * u[:, None, :]).sum(-1) - b, lhs, atol=1e-12)
    # one shared point (n,) is broadcast
    A1, b1 = cut_rows(V, G, T, U0[0])
    np.testing.assert_allclose(b1, (T - V).T + np.einsum("kmn,n->km", A1, U0[0]))
    # a barrier is active when any of its cuts is tight
    X = np.zeros((1, n))
    At = np.array([[[1.0, 0.0], [0.0, 1.0], [1.0, 1.0], [0.0, 0.0]]])  # two cuts of m = 2 barriers
    bt = np.array([[0.0, -1.0, -1.0, 0.0]])
    assert tight_barriers(At, bt, X, 2, 1e-9).tolist() == [[True, True]]


def test_a_policy_sees_every_cut_the_last_command_and_a_solve_callback():
    seen: list[PolicyContext] = []

    def spy(ctx: PolicyContext) -> PolicyOutcome:
        seen.append(ctx)
        # solve the projection without any barrier row with the filter's own backend
        X, statuses = ctx.solve(ctx.weights, -ctx.u_nom @ ctx.weights, np.zeros((ctx.k, 0, 2)),
                                np.zeros((ctx.k, 0)), ctx.u_min, ctx.u_max)
        return PolicyOutcome(u=X, status=[FilterStatus.FALLBACK_HOLD] * ctx.k, message="spy", solver_status=statuses)

    register_policy("spy_test", spy)
    try:
        impossible = FunctionBarrier(h_now=lambda o: -1.0, h_next=lambda o, u: -2.0 + 0.1 * u[..., 0] ** 2,
                                     gamma=0.5, name="impossible")
        flt = SafetyFilter([impossible], [-1.0, -1.0], [1.0, 1.0], on_infeasible="spy_test",
                           max_relinearizations=2, restart_at_backup=False)
        flt.filter(np.array([0.1, 0.0]), None)  # never satisfiable: the policy answers, and is the last command
        res = flt.filter(np.array([0.5, 0.3]), None)
        ctx = seen[-1]
        assert res.status is FilterStatus.FALLBACK_HOLD and "spy" in res.message
        np.testing.assert_allclose(res.u, [0.5, 0.3])  # the unconstrained projection of u_nom
        assert ctx.k == 1 and ctx.m == 1 and ctx.batch_size is None
        assert ctx.cuts_A.shape[1] == ctx.cuts_b.shape[1] >= 1 and ctx.A.shape == (1, 1, 2)
        assert ctx.last_u is not None and ctx.relaxable.tolist() == [True] and ctx.barrier_names == ("impossible",)
        assert not hasattr(ctx, "filter")  # a policy never sees the filter itself
    finally:
        INFEASIBILITY_POLICIES.pop("spy_test", None)


def test_a_policy_that_returns_something_else_is_a_config_error():
    register_policy("junk_test", lambda ctx: (ctx.backup,))
    try:
        bar = FunctionBarrier(h_now=lambda o: -1.0, h_next=lambda o, u: -2.0 + 0.0 * u[..., 0], gamma=0.5, name="b")
        with pytest.raises(ConfigError, match="PolicyOutcome"):
            SafetyFilter([bar], [-1.0, -1.0], [1.0, 1.0], on_infeasible="junk_test").filter([0.1, 0.0], None)
    finally:
        INFEASIBILITY_POLICIES.pop("junk_test", None)


def test_register_policy_checks_its_arguments():
    with pytest.raises(ConfigError):
        register_policy("", lambda ctx: None)
    with pytest.raises(ConfigError):
        register_policy("not_callable", 3)


def test_engine_projection_matches_the_analytic_barrier_through_autograd():
    """The same barrier through the own-gradient path and through autograd: same commands."""
    own = UnicycleCircleBarrier((2.0, 0.1), 0.5, dt=0.05)
    auto = FunctionBarrier(h_now=own.h_now, h_next=own.h_next, gamma=own.gamma, name="obstacle")
    a = SafetyFilter([own], (0.0, -2.0), (1.0, 2.0), weights=(1.0, 0.01))
    b = SafetyFilter([auto], (0.0, -2.0), (1.0, 2.0), weights=(1.0, 0.01))
    rng = np.random.default_rng(1)
    projected = 0
    for _ in range(60):
        s = np.array([rng.uniform(0.6, 1.4), rng.uniform(-0.4, 0.5), rng.uniform(-0.4, 0.4)])
        u = np.array([1.0, rng.uniform(-1.0, 1.0)])
        ra, rb = a.filter(u, s), b.filter(u, s)
        assert ra.status is rb.status
        np.testing.assert_allclose(ra.u, rb.u, atol=1e-9)
        projected += ra.status is FilterStatus.PROJECTED
    assert projected >= 10
