"""The verify pass keeps its graph: a failing answer is linearized without a second evaluation, and
the filter's answers are those of the plain path (every evaluation made anew)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from safefilter import FilterStatus, SafetyFilter
from safefilter.barriers import FunctionBarrier, UnicycleCircleBarrier
from safefilter.barriers.analytic import go_to_goal, unicycle_step
from safefilter.filter.engine import BatchEvaluator, SingleEvaluator


class _Counted:
    """Counts the calls of an ``h_next`` (every forward pass of the barrier)."""

    def __init__(self, fn):
        self.fn, self.calls = fn, 0

    def __call__(self, obs, u):
        self.calls += 1
        return self.fn(obs, u)


def _wavy_next(obs, u):
    off = torch.as_tensor(obs, dtype=u.dtype)
    return 0.25 - (u[..., 0] - 0.3 * torch.sin(3.0 * u[..., 1]) - off) ** 2 - 0.1 * torch.cos(4.0 * u[..., 1])


def _wavy_now(obs):
    return torch.full(np.shape(obs), 0.05, dtype=torch.float64) if np.ndim(obs) else 0.05


def _vector_next(obs, u):  # two rows, both curved in u: re-linearizations
    off = torch.as_tensor(obs, dtype=u.dtype)
    a = 0.3 - (u[..., 0] - off) ** 2 - 0.2 * u[..., 1] ** 2
    b = 0.4 + 0.3 * torch.sin(2.0 * u[..., 1]) - u[..., 0] ** 2
    return torch.stack([a, b], dim=-1)


def _filters(policy):
    wavy = _Counted(_wavy_next)
    vec = _Counted(_vector_next)
    barriers = [
        FunctionBarrier(h_now=_wavy_now, h_next=wavy, gamma=0.4, name="wavy"),
        FunctionBarrier(h_now=lambda o: np.full(2, 0.05), h_next=vec, gamma=0.3, name="vec", rows=2),
    ]
    return SafetyFilter(barriers, [-1.0, -1.5], [1.0, 1.5], on_infeasible=policy, backup=[0.0, 0.2]), (wavy, vec)


@pytest.mark.parametrize("policy", ["brake", "slack"])
def test_filter_answers_are_the_plain_path_s_with_fewer_evaluations(monkeypatch, policy):
    rng = np.random.default_rng(11)
    cases = [(float(rng.uniform(-0.6, 0.6)), np.array([rng.uniform(-1, 1), rng.uniform(-1.5, 1.5)])) for _ in range(60)]
    out, calls = {}, {}
    for reuse in (False, True):
        monkeypatch.setattr(SingleEvaluator, "reuse_verify", reuse)
        flt, counted = _filters(policy)
        out[reuse] = [flt.filter(u, off) for off, u in cases]
        calls[reuse] = sum(c.calls for c in counted)
    statuses = set()
    for plain, fast in zip(out[False], out[True]):
        statuses.add(fast.status)
        assert fast.status is plain.status and fast.n_linearizations == plain.n_linearizations
        np.testing.assert_allclose(fast.u, plain.u, rtol=0, atol=1e-9)
        for key in plain.h_next:
            assert fast.h_next[key] == pytest.approx(plain.h_next[key], abs=1e-9)
            assert fast.active[key] == plain.active[key]
    relinearized = sum(max(r.n_linearizations - 1, 0) for r in out[True])
    assert FilterStatus.PROJECTED in statuses and relinearized > 0
    # each re-linearization at a failed answer saves one forward pass of each of the two barriers
    assert calls[True] < calls[False]


def test_filter_batch_answers_are_the_plain_path_s(monkeypatch):
    rng = np.random.default_rng(3)
    B = 48
    offsets = rng.uniform(-0.6, 0.6, B)
    U = np.column_stack([rng.uniform(-1, 1, B), rng.uniform(-1.5, 1.5, B)])
    res = {}
    for reuse in (False, True):
        monkeypatch.setattr(BatchEvaluator, "reuse_verify", reuse)
        flt, _ = _filters("slack")
        res[reuse] = flt.filter_batch(U, offsets)
    np.testing.assert_allclose(res[True].u, res[False].u, rtol=0, atol=1e-9)
    assert list(res[True].status) == list(res[False].status)
    np.testing.assert_array_equal(res[True].n_linearizations, res[False].n_linearizations)
    assert (res[True].n_linearizations > 1).any()


def test_own_gradient_barriers_are_not_linearized_at_the_check(monkeypatch):
    """An own-gradient barrier is linearized eagerly (at ū, and once per re-linearization); the check
    at an answer evaluates its value only."""
    bar = UnicycleCircleBarrier((2.0, 0.1), 0.5, dt=0.05, lookahead=0.2, gamma=0.2)
    lin_calls = []
    real = bar.linearize
    monkeypatch.setattr(bar, "linearize", lambda obs, u0: lin_calls.append(1) or real(obs, u0))
    flt = SafetyFilter([bar], (0.0, -2.0), (1.0, 2.0), weights=(1.0, 0.01))
    state, projected = np.array([0.0, 0.05, 0.0]), 0
    for _ in range(200):  # the unicycle example's drive past the obstacle
        lin_calls.clear()
        res = flt.filter(go_to_goal(state, np.array([4.0, 0.0])), state)
        assert len(lin_calls) == max(res.n_linearizations, 1)  # eager at ū, then one per re-linearization
        projected += res.status is FilterStatus.PROJECTED
        state = unicycle_step(state, res.u, 0.05)
    assert projected > 10


@pytest.mark.parametrize("policy", ["brake", "slack"])
def test_values_kept_for_the_call_give_the_same_answers_with_fewer_evaluations(monkeypatch, policy):
    """``SingleEvaluator.reuse_values``: a command evaluated once in a call (ū, a linearization point, a
    verified answer) is not evaluated again. A barrier that asks for more speed than the box allows
    makes the slack policy's answer ū itself (v on its bound, ω untouched): its h_next is known."""
    rng = np.random.default_rng(5)
    cases = [(float(rng.uniform(-0.6, 0.6)), np.array([rng.uniform(-1, 1), rng.uniform(-1.5, 1.5)])) for _ in range(80)]
    cases += [(0.0, np.array([1.0, w])) for w in rng.uniform(-1.5, 1.5, 10)]
    out, calls = {}, {}
    for reuse in (False, True):
        monkeypatch.setattr(SingleEvaluator, "reuse_values", reuse)
        flt, counted = _filters(policy)
        fast = _Counted(lambda obs, u: u[..., 0] - 1.2)
        demanding = SafetyFilter(
            [FunctionBarrier(h_now=lambda o: -0.1, h_next=fast, gamma=0.1, name="fast")],
            [-1.0, -1.5],
            [1.0, 1.5],
            on_infeasible=policy,
        )
        out[reuse] = [flt.filter(u, off) for off, u in cases] + [demanding.filter(u, 0.0) for _, u in cases[-10:]]
        calls[reuse] = sum(c.calls for c in counted) + fast.calls
    for plain, fast in zip(out[False], out[True]):
        assert fast.status is plain.status and fast.n_linearizations == plain.n_linearizations
        np.testing.assert_array_equal(fast.u, plain.u)
        assert fast.h_next == plain.h_next and fast.active == plain.active and fast.slack == plain.slack
    if policy == "slack":
        assert all(np.array_equal(r.u, u) for r, (_, u) in zip(out[True][-10:], cases[-10:]))  # the answer is ū
        assert calls[True] <= calls[False] - 10  # ... and it was not evaluated again
    else:
        assert calls[True] <= calls[False]
