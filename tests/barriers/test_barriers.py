"""Barrier protocol: autograd linearization (gradcheck), batch = rows, checks and errors."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from safefilter import BarrierError, ConfigError, InputError
from safefilter.barriers import Barrier, FunctionBarrier, Linearization, UnicycleCircleBarrier, check_barrier
from safefilter.barriers.checked import (
    checked_h_now,
    checked_h_now_batch,
    checked_linearize,
    checked_linearize_batch,
    checked_next,
    checked_next_batch,
)

finite = st.floats(-3.0, 3.0, allow_nan=False, allow_infinity=False)


def quadratic_barrier(Q: np.ndarray, a: np.ndarray, c: float, gamma: float = 0.5) -> FunctionBarrier:
    """h_next(u) = uᵀQu + a·u + c (obs unused), h_now = c."""
    Qt, at = torch.as_tensor(Q), torch.as_tensor(a)
    return FunctionBarrier(
        h_now=lambda obs: c,
        h_next=lambda obs, u: torch.einsum("...i,ij,...j->...", u, Qt, u) + u @ at + c,
        gamma=gamma,
        name="quad",
    )


# ---------------------------------------------------------------------------- autograd
@settings(max_examples=40, deadline=None)
@given(
    st.lists(finite, min_size=9, max_size=9),
    st.lists(finite, min_size=3, max_size=3),
    st.lists(finite, min_size=3, max_size=3),
    finite,
)
def test_autograd_linearization_is_exact_for_quadratics(qs, a, u0, c):
    Q = np.array(qs).reshape(3, 3)
    a = np.array(a)
    u0 = np.array(u0)
    bar = quadratic_barrier(Q, a, c)
    lin = bar.linearize(None, u0)
    assert isinstance(lin, Linearization)
    assert lin.grad.dtype == np.float64 and lin.grad.shape == (3,)
    np.testing.assert_allclose(lin.value, u0 @ Q @ u0 + a @ u0 + c, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(lin.grad, (Q + Q.T) @ u0 + a, rtol=1e-12, atol=1e-12)


def test_gradcheck_of_the_autograd_linearization():
    """torch.autograd.gradcheck (float64) of h_next, and linearize returns that gradient."""
    obs = np.array([0.3, -0.2, 0.7])
    bar = UnicycleCircleBarrier((1.0, 0.5), 0.4, dt=0.1, lookahead=0.25, gamma=0.3)
    rng = np.random.default_rng(0)
    for _ in range(5):
        u = torch.tensor(rng.normal(size=2), dtype=torch.float64, requires_grad=True)
        assert torch.autograd.gradcheck(lambda v: bar.h_next(obs, v), (u,), eps=1e-6, atol=1e-8)
        (g,) = torch.autograd.grad(bar.h_next(obs, u), u)
        # the base-class (autograd) linearization, bypassing the analytic override
        lin = Barrier.linearize(bar, obs, u.detach().numpy())
        np.testing.assert_allclose(lin.grad, g.numpy(), rtol=1e-14, atol=1e-14)
        # the closed-form override agrees with autograd
        fast = bar.linearize(obs, u.detach().numpy())
        np.testing.assert_allclose(fast.grad, g.numpy(), rtol=1e-12, atol=1e-13)
        np.testing.assert_allclose(fast.value, lin.value, rtol=1e-13, atol=1e-13)


def test_gradcheck_function_barrier_nonlinear():
    obs = torch.tensor([0.5, -1.0])
    bar = FunctionBarrier(
        h_now=lambda o: 1.0,
        h_next=lambda o, u: torch.tanh(u @ o) + torch.sin(u[..., 0] * u[..., 1]),
        gamma=0.5,
        name="nl",
    )
    u = torch.tensor([0.3, 0.8], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda v: bar.h_next(obs.double(), v), (u,))
    lin = bar.linearize(obs.double(), u.detach().numpy())
    v0, v1 = 0.3, 0.8
    s = 1 - math.tanh(0.5 * v0 - v1) ** 2
    expected = np.array([0.5 * s + math.cos(v0 * v1) * v1, -s + math.cos(v0 * v1) * v0])
    np.testing.assert_allclose(lin.grad, expected, rtol=1e-12)


def test_linearize_batch_equals_rows():
    rng = np.random.default_rng(1)
    Q = rng.normal(size=(2, 2))
    bar = quadratic_barrier(Q, rng.normal(size=2), 0.3)
    U = rng.normal(size=(7, 2))
    values, grads = bar.linearize_batch(None, U)
    assert values.shape == (7,) and grads.shape == (7, 2)
    for i in range(7):
        lin = bar.linearize(None, U[i])
        np.testing.assert_allclose(values[i], lin.value, rtol=1e-13)
        np.testing.assert_allclose(grads[i], lin.grad, rtol=1e-13)
    np.testing.assert_allclose(bar.evaluate_next(None, U), values, rtol=1e-13)


def test_float32_barrier_returns_float64():
    net = torch.nn.Linear(2, 1).float()
    bar = FunctionBarrier(
        h_now=lambda o: 0.5, h_next=lambda o, u: net(u).squeeze(-1), gamma=0.5, name="net", dtype=torch.float32
    )
    value, grad = checked_linearize(bar, None, np.array([0.2, -0.1]))
    assert isinstance(value, float) and grad.dtype == np.float64
    np.testing.assert_allclose(grad, net.weight.detach().double().numpy()[0], rtol=1e-6)


def test_custom_gradient_callable_is_used():
    calls = []

    def grad(obs, u0):
        calls.append(u0.copy())
        return np.array([2 * u0[0], 1.0])

    bar = FunctionBarrier(
        h_now=lambda o: 1.0, h_next=lambda o, u: u[..., 0] ** 2 + u[..., 1], gamma=0.5, name="g", grad=grad
    )
    lin = bar.linearize(None, np.array([1.5, 0.0]))
    assert lin.value == pytest.approx(2.25) and lin.grad.tolist() == [3.0, 1.0]
    V, G = bar.linearize_batch(None, np.array([[1.0, 2.0], [0.0, -1.0]]))
    np.testing.assert_allclose(V, [3.0, -1.0])
    np.testing.assert_allclose(G, [[2.0, 1.0], [0.0, 1.0]])
    assert len(calls) == 3


def test_constant_barrier_has_zero_gradient():
    bar = FunctionBarrier(h_now=lambda o: 1.0, h_next=lambda o, u: torch.tensor(0.7, dtype=torch.float64), gamma=1.0, name="c")
    value, grad = checked_linearize(bar, None, np.zeros(2))
    assert value == pytest.approx(0.7) and grad.tolist() == [0.0, 0.0]


# ---------------------------------------------------------------------------- analytic
@settings(max_examples=60, deadline=None)
@given(finite, finite, st.floats(-math.pi, math.pi), st.floats(-1, 2), st.floats(-3, 3))
def test_unicycle_barrier_matches_its_torch_reference_and_keeps_distance(x, y, th, v, w):
    bar = UnicycleCircleBarrier((0.5, -0.3), 0.6, dt=0.1, lookahead=0.2, gamma=0.2)
    s = np.array([x, y, th])
    u = np.array([v, w])
    with torch.no_grad():
        ref = float(bar.h_next(s, torch.tensor(u)))
    assert bar.evaluate_next(s, u) == pytest.approx(ref, rel=1e-12, abs=1e-12)
    # h ≥ 0 at the look-ahead point implies the centre keeps the radius
    if bar.h_now(s) >= 0:
        assert math.hypot(x - 0.5, y + 0.3) >= 0.6 - 1e-12
    q = np.array([x + 0.2 * math.cos(th), y + 0.2 * math.sin(th)])
    assert bar.h_now(s) == pytest.approx(float(np.sum((q - [0.5, -0.3]) ** 2) - 0.8**2), rel=1e-12, abs=1e-12)


def test_unicycle_barrier_batches_robots_and_commands():
    bar = UnicycleCircleBarrier((1.0, 0.0), 0.5, dt=0.05)
    rng = np.random.default_rng(2)
    S = rng.normal(size=(6, 3))
    U = rng.normal(size=(6, 2))
    H = bar.h_now(S)
    V, G = bar.linearize_batch(S, U)
    E = bar.evaluate_next(S, U)
    for i in range(6):
        assert H[i] == pytest.approx(bar.h_now(S[i]), rel=1e-13)
        lin = bar.linearize(S[i], U[i])
        assert V[i] == pytest.approx(lin.value, rel=1e-13)
        assert E[i] == pytest.approx(lin.value, rel=1e-13)
        np.testing.assert_allclose(G[i], lin.grad, rtol=1e-12, atol=1e-15)
    # shared state, many commands
    V2, _ = bar.linearize_batch(S[0], U)
    assert V2[3] == pytest.approx(bar.linearize(S[0], U[3]).value, rel=1e-13)


def test_check_barrier_accepts_good_and_rejects_wrong_gradient():
    obs = np.array([0.0, 0.1, 0.2])
    good = UnicycleCircleBarrier((1.0, 0.0), 0.5, dt=0.1)
    check_barrier(good, obs, np.array([0.5, 0.3]))
    check_barrier(quadratic_barrier(np.eye(2), np.ones(2), 0.5), None, np.array([0.1, 0.2]))

    class WrongGradient(UnicycleCircleBarrier):
        def linearize(self, obs, u0):
            lin = super().linearize(obs, u0)
            return Linearization(lin.value, lin.grad * 1.1)

    with pytest.raises(BarrierError, match="finite differences"):
        check_barrier(WrongGradient((1.0, 0.0), 0.5, dt=0.1), obs, np.array([0.5, 0.3]))


# ---------------------------------------------------------------------------- errors
@pytest.mark.parametrize("gamma", [0.0, -0.1, 1.5, float("nan"), float("inf"), "fast", None])
def test_gamma_out_of_range(gamma):
    with pytest.raises(ConfigError, match="gamma"):
        FunctionBarrier(h_now=lambda o: 1.0, h_next=lambda o, u: u.sum(-1), gamma=gamma, name="b")


def test_gamma_one_is_allowed():
    assert FunctionBarrier(h_now=lambda o: 1.0, h_next=lambda o, u: u.sum(-1), gamma=1, name="b").gamma == 1.0


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(h_now=1.0, h_next=lambda o, u: u.sum(-1)), "h_now must be callable"),
        (dict(h_now=lambda o: 1.0, h_next="x"), "h_next must be callable"),
        (dict(h_now=lambda o: 1.0, h_next=lambda o, u: u.sum(-1), grad=3), "grad must be callable"),
    ],
)
def test_function_barrier_needs_callables(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        FunctionBarrier(**kwargs, gamma=0.5, name="b")


def test_barrier_needs_a_name():
    with pytest.raises(ConfigError, match="name"):
        FunctionBarrier(h_now=lambda o: 1.0, h_next=lambda o, u: u.sum(-1), gamma=0.5, name="")


def test_nan_outputs_are_barrier_errors():
    nan_now = FunctionBarrier(h_now=lambda o: float("nan"), h_next=lambda o, u: u.sum(-1), gamma=0.5, name="n1")
    with pytest.raises(BarrierError, match="'n1'.*h_now.*non-finite"):
        checked_h_now(nan_now, None)
    nan_next = FunctionBarrier(h_now=lambda o: 1.0, h_next=lambda o, u: u.sum(-1) * float("nan"), gamma=0.5, name="n2")
    with pytest.raises(BarrierError, match="'n2'.*non-finite"):
        checked_linearize(nan_next, None, np.ones(2))
    with pytest.raises(BarrierError, match="'n2'.*non-finite"):
        checked_next(nan_next, None, np.ones(2))
    with pytest.raises(BarrierError, match="'n2'.*non-finite"):
        checked_linearize_batch(nan_next, None, np.ones((3, 2)))
    inf_grad = FunctionBarrier(
        h_now=lambda o: 1.0, h_next=lambda o, u: u.sum(-1), gamma=0.5, name="n3",
        grad=lambda o, u: np.array([np.inf, 0.0]),
    )
    with pytest.raises(BarrierError, match="'n3'.*gradient.*non-finite"):
        checked_linearize(inf_grad, None, np.ones(2))


def test_raising_barrier_is_chained():
    def boom(obs):
        raise KeyError("elevation")

    bar = FunctionBarrier(h_now=boom, h_next=lambda o, u: u.sum(-1), gamma=0.5, name="b")
    with pytest.raises(BarrierError, match="'b' raised in h_now: KeyError") as info:
        checked_h_now(bar, None)
    assert isinstance(info.value.__cause__, KeyError)

    def bad_next(obs, u):
        raise RuntimeError("model crashed")

    bar2 = FunctionBarrier(h_now=lambda o: 1.0, h_next=bad_next, gamma=0.5, name="b2")
    for call in (
        lambda: checked_linearize(bar2, None, np.ones(2)),
        lambda: checked_next(bar2, None, np.ones(2)),
        lambda: checked_linearize_batch(bar2, None, np.ones((2, 2))),
        lambda: checked_next_batch(bar2, None, np.ones((2, 2))),
    ):
        with pytest.raises(BarrierError, match="model crashed") as info:
            call()
        assert isinstance(info.value.__cause__, RuntimeError)


def test_wrong_shapes_are_barrier_errors():
    # h_next keeps a batch dimension of 1 for a single command
    keepdim = FunctionBarrier(h_now=lambda o: 1.0, h_next=lambda o, u: u.sum(-1, keepdim=True), gamma=0.5, name="k")
    with pytest.raises(BarrierError, match=r"'k'.*shape \(1,\), expected \(\)"):
        checked_linearize(keepdim, None, np.ones(2))
    with pytest.raises(BarrierError, match="'k'.*shape"):
        checked_next(keepdim, None, np.ones(2))
    # h_now of the wrong length for a batch
    vec_now = FunctionBarrier(h_now=lambda o: torch.ones(3), h_next=lambda o, u: u.sum(-1), gamma=0.5, name="v")
    with pytest.raises(BarrierError, match=r"'v'.*h_now.*\(3,\), expected \(5,\)"):
        checked_h_now_batch(vec_now, None, 5)
    with pytest.raises(BarrierError, match="'v'.*h_now.*scalar"):
        checked_h_now(vec_now, None)
    # h_next that is not a tensor
    not_tensor = FunctionBarrier(h_now=lambda o: 1.0, h_next=lambda o, u: 0.5, gamma=0.5, name="t")
    with pytest.raises(BarrierError, match="'t'.*torch tensor"):
        checked_linearize(not_tensor, None, np.ones(2))
    # a gradient of the wrong length from a custom linearize
    short = FunctionBarrier(
        h_now=lambda o: 1.0, h_next=lambda o, u: u.sum(-1), gamma=0.5, name="s", grad=lambda o, u: np.ones(1)
    )
    with pytest.raises(BarrierError, match=r"'s'.*gradient.*\(1,\), expected \(2,\)"):
        checked_linearize(short, None, np.ones(2))
    # a non-numeric h_now
    text = FunctionBarrier(h_now=lambda o: "safe", h_next=lambda o, u: u.sum(-1), gamma=0.5, name="x")
    with pytest.raises(BarrierError, match="'x'.*not a number"):
        checked_h_now(text, None)


def test_h_now_accepts_float_tensor_and_batch():
    t = FunctionBarrier(h_now=lambda o: torch.tensor(0.25), h_next=lambda o, u: u.sum(-1), gamma=0.5, name="t")
    assert checked_h_now(t, None) == 0.25
    np.testing.assert_array_equal(checked_h_now_batch(t, None, 3), [0.25, 0.25, 0.25])
    v = FunctionBarrier(h_now=lambda o: torch.arange(3.0), h_next=lambda o, u: u.sum(-1), gamma=0.5, name="v")
    np.testing.assert_array_equal(checked_h_now_batch(v, None, 3), [0.0, 1.0, 2.0])


def test_unicycle_barrier_rejects_bad_config_and_state():
    with pytest.raises(ConfigError, match="radius"):
        UnicycleCircleBarrier((0, 0), -1.0, dt=0.1)
    with pytest.raises(ConfigError, match="dt"):
        UnicycleCircleBarrier((0, 0), 1.0, dt=0.0)
    with pytest.raises(ConfigError, match="center"):
        UnicycleCircleBarrier((0, 0, 0), 1.0, dt=0.1)
    bar = UnicycleCircleBarrier((0, 0), 1.0, dt=0.1)
    with pytest.raises(InputError, match="shape"):
        bar.h_now(np.zeros(4))
    with pytest.raises(BarrierError, match="raised in h_now: InputError"):
        checked_h_now(bar, np.zeros(4))


def test_autograd_linearization_works_under_no_grad():
    bar = quadratic_barrier(np.eye(2), np.array([1.0, -1.0]), 0.0)
    with torch.no_grad():
        lin = bar.linearize(None, np.array([0.5, 2.0]))
        V, G = bar.linearize_batch(None, np.array([[0.5, 2.0]]))
    np.testing.assert_allclose(lin.grad, [2.0, 3.0], rtol=1e-14)
    np.testing.assert_allclose(G[0], [2.0, 3.0], rtol=1e-14)
