"""Vector barriers: one barrier object, m QP rows (m obstacles, m limits)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from safefilter import FilterStatus, FunctionBarrier, SafetyFilter
from safefilter.barriers.base import row_names_of
from safefilter.errors import BarrierError, ConfigError

DT = 0.1
CENTRES = torch.tensor([[1.0, 0.1], [1.2, -0.4], [0.7, 0.6], [1.6, 0.2]], dtype=torch.float64)
RAD = 0.3


def _next_pos(x, u):
    x = torch.as_tensor(x, dtype=torch.float64)
    return x[..., :2] + DT * u  # (..., 2)


def vec_h_next(x, u):
    p = _next_pos(x, u)
    return ((p[..., None, :] - CENTRES) ** 2).sum(-1) - RAD**2  # (..., m)


def vec_h_now(x):
    x = torch.as_tensor(x, dtype=torch.float64)
    return ((x[..., None, :2] - CENTRES) ** 2).sum(-1) - RAD**2


def scalar_barriers(gamma: float = 0.4) -> list[FunctionBarrier]:
    return [
        FunctionBarrier(
            lambda x, j=j: vec_h_now(x)[..., j], lambda x, u, j=j: vec_h_next(x, u)[..., j], gamma=gamma, name=f"d[{j}]"
        )
        for j in range(CENTRES.shape[0])
    ]


def safe_states(n: int, seed: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        x = rng.uniform([0.2, -0.8], [2.0, 1.0])
        if (vec_h_now(x) > 0).all():
            out.append(x)
    return out


def test_vector_equals_m_scalar_barriers():
    vec = FunctionBarrier(vec_h_now, vec_h_next, gamma=0.4, name="d", rows=4)
    fv = SafetyFilter([vec], [-3, -3], [3, 3])
    fs = SafetyFilter(scalar_barriers(), [-3, -3], [3, 3])
    rng = np.random.default_rng(0)
    n_proj = 0
    for x in safe_states(80, 1):
        u = rng.uniform(-3, 3, 2)
        rv, rs = fv.filter(u, x), fs.filter(u, x)
        assert rv.status == rs.status
        np.testing.assert_array_equal(rv.u, rs.u)
        assert rv.h_now == rs.h_now and rv.h_next == rs.h_next and rv.active == rs.active
        assert rv.n_linearizations == rs.n_linearizations
        n_proj += rv.status is FilterStatus.PROJECTED
    assert n_proj >= 10
    assert list(rv.margin) == ["d[0]", "d[1]", "d[2]", "d[3]"]


def test_vector_batch_equals_scalar_batch_and_single_calls():
    vec = FunctionBarrier(vec_h_now, vec_h_next, gamma=0.4, name="d", rows=4)
    fv = SafetyFilter([vec], [-3, -3], [3, 3])
    fs = SafetyFilter(scalar_barriers(), [-3, -3], [3, 3])
    x = safe_states(1, 2)[0]
    U = np.random.default_rng(3).uniform(-3, 3, (64, 2))
    bv, bs = fv.filter_batch(U, x), fs.filter_batch(U, x)
    np.testing.assert_allclose(bv.u, bs.u, atol=1e-12)
    assert (bv.status == bs.status).all()
    for k in bs.margin:
        np.testing.assert_allclose(bv.margin[k], bs.margin[k], atol=1e-12)
    for i in range(0, 64, 9):
        np.testing.assert_allclose(bv.u[i], fv.filter(U[i], x).u, atol=1e-9)
    # B robots: states (B, 2) pair with the rows of the commands
    X = np.array(safe_states(16, 4))
    bv = fv.filter_batch(U[:16], X)
    for i in range(16):
        np.testing.assert_allclose(bv.u[i], fv.filter(U[i], X[i]).u, atol=1e-9)


def test_vector_with_its_own_gradient_and_named_rows():
    def grad(x, u):
        p = _next_pos(x, torch.as_tensor(u)).numpy()
        return 2 * DT * (p[None, :] - CENTRES.numpy())  # (m, n)

    names = ("a", "b", "c", "d")
    own = FunctionBarrier(vec_h_now, vec_h_next, gamma=0.4, name="obs", rows=names, grad=grad)
    auto = FunctionBarrier(vec_h_now, vec_h_next, gamma=0.4, name="obs", rows=names)
    fo, fa = SafetyFilter([own], [-3, -3], [3, 3]), SafetyFilter([auto], [-3, -3], [3, 3])
    for x in safe_states(20, 5):
        ro, ra = fo.filter([3.0, 0.0], x), fa.filter([3.0, 0.0], x)
        np.testing.assert_allclose(ro.u, ra.u, atol=1e-9)
    assert list(ro.h_now) == ["obs[a]", "obs[b]", "obs[c]", "obs[d]"]
    lin = auto.linearize(safe_states(1, 6)[0], np.array([0.5, -0.2]))
    assert lin.value.shape == (4,) and lin.grad.shape == (4, 2)


def test_mixing_vector_and_scalar_and_linearize_at_last():
    vec = FunctionBarrier(vec_h_now, vec_h_next, gamma=0.4, name="d", rows=4)
    speed = FunctionBarrier(lambda x: 1.0, lambda x, u: 2.0 - u[..., 0], gamma=1.0, name="speed")
    flt = SafetyFilter([speed, vec], [-3, -3], [3, 3], linearize_at="last")
    ref = SafetyFilter([speed, *scalar_barriers()], [-3, -3], [3, 3], linearize_at="last")
    for x in safe_states(30, 7):
        a, b = flt.filter([3.0, 0.5], x), ref.filter([3.0, 0.5], x)
        np.testing.assert_allclose(a.u, b.u, atol=1e-9)
        assert a.u[0] <= 2.0 + 1e-9
    assert list(a.h_now) == ["speed", "d[0]", "d[1]", "d[2]", "d[3]"]


def test_hard_vector_barrier_under_slack():
    fence = FunctionBarrier(
        lambda x: torch.tensor([1.0, 1.0], dtype=torch.float64),
        lambda x, u: torch.stack([1.0 - u[..., 0], 1.0 + u[..., 0]], -1),  # |u₀| ≤ 1
        gamma=1.0,
        name="fence",
        rows=("hi", "lo"),
        relaxable=False,
    )
    push = FunctionBarrier(lambda x: 0.0, lambda x, u: u[..., 0] - 1.8, gamma=1.0, name="push")  # u₀ ≥ 1.8
    flt = SafetyFilter([fence, push], [-3, -3], [3, 3], on_infeasible="slack")
    res = flt.filter([0.0, 0.0], None)
    assert res.status is FilterStatus.RELAXED
    assert res.margin["fence[hi]"] >= -1e-6 and res.u[0] <= 1.0 + 1e-6
    assert res.margin["push"] < 0
    assert res.conflict is None or set(res.conflict.barriers) <= {"fence[hi]", "push"}


def test_shape_errors_and_config_errors():
    bad = FunctionBarrier(vec_h_now, lambda x, u: vec_h_next(x, u)[..., :3], gamma=0.4, name="d", rows=4)
    with pytest.raises(BarrierError, match="shape"):
        SafetyFilter([bad], [-3, -3], [3, 3]).filter([3.0, 0.0], safe_states(1, 8)[0])
    scalar_now = FunctionBarrier(lambda x: 1.0, vec_h_next, gamma=0.4, name="d", rows=4)
    with pytest.raises(BarrierError, match="h_now"):
        SafetyFilter([scalar_now], [-3, -3], [3, 3]).filter([3.0, 0.0], safe_states(1, 8)[0])
    for rows in (0, -1, "abc", ("a", "a"), ("a", ""), 2.5, True):
        with pytest.raises(ConfigError):
            row_names_of(rows, "x")
    assert row_names_of(3) == ("0", "1", "2") and row_names_of(None) is None
    clash = FunctionBarrier(lambda x: 1.0, lambda x, u: 1.0 - u[..., 0], gamma=1.0, name="d[0]")
    vec = FunctionBarrier(vec_h_now, vec_h_next, gamma=0.4, name="d", rows=4)
    with pytest.raises(ConfigError, match="row keys must be unique"):
        SafetyFilter([vec, clash], [-3, -3], [3, 3])


def test_check_barrier_accepts_vector_barriers_and_catches_a_wrong_gradient():
    from safefilter.barriers import check_barrier

    x = safe_states(1, 9)[0]
    vec = FunctionBarrier(vec_h_now, vec_h_next, gamma=0.4, name="d", rows=4)
    check_barrier(vec, x, np.array([0.3, -0.2]))

    def wrong(x, u):
        return np.zeros((4, 2))

    bad = FunctionBarrier(vec_h_now, vec_h_next, gamma=0.4, name="d", rows=4, grad=wrong)
    with pytest.raises(BarrierError, match="finite differences"):
        check_barrier(bad, x, np.array([0.3, -0.2]))
