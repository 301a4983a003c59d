"""ControlAffineBarrier: exact rows, high-order CBFs, margins, and the filter's semantics on them."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from safefilter import FilterStatus, FunctionBarrier, SafetyFilter
from safefilter.barriers import ControlAffineBarrier, sampled_data_margin
from safefilter.errors import BarrierError, ConfigError

C = np.array([2.0, 0.5])
R = 0.6


# ---------------------------------------------------------------------------- systems
def unicycle_disc(grad: bool) -> ControlAffineBarrier:
    """Kinematic unicycle x = (px, py, θ), u = (v, ω); h = ‖p − c‖² − r²."""

    def h(x):
        if isinstance(x, torch.Tensor):
            return ((x[:2] - torch.as_tensor(C)) ** 2).sum() - R**2
        return float(((x[:2] - C) ** 2).sum() - R**2)

    def f(x):
        return np.zeros(3)

    def g(x):
        th = float(x[2])
        return np.array([[np.cos(th), 0.0], [np.sin(th), 0.0], [0.0, 1.0]])

    grad_h = (lambda x: np.array([2 * (x[0] - C[0]), 2 * (x[1] - C[1]), 0.0])) if grad else None
    return ControlAffineBarrier(h, f, g, grad_h=grad_h, alpha=1.5, name="disc")


def pendulum(grad: bool) -> ControlAffineBarrier:
    """x = (θ, θ̇), ẋ = (θ̇, −sin θ) + (0, 1)·u; h = 1 − θ² − θ̇²/4, α(h) = 2h."""

    def h(x):
        return 1.0 - x[0] ** 2 - x[1] ** 2 / 4.0

    def f(x):
        if isinstance(x, torch.Tensor):
            return torch.stack([x[1], -torch.sin(x[0])])
        return np.array([x[1], -np.sin(x[0])])

    grad_h = (lambda x: np.array([-2 * x[0], -x[1] / 2.0])) if grad else None
    return ControlAffineBarrier(h, f, lambda x: np.array([[0.0], [1.0]]), grad_h=grad_h, alpha=2.0, name="pend")


@pytest.mark.parametrize("grad", [True, False], ids=["grad_h", "autograd"])
def test_unicycle_row_equals_the_analytic_lie_derivatives(grad):
    bar = unicycle_disc(grad)
    rng = np.random.default_rng(0)
    for _ in range(20):
        x = rng.uniform([-1, -1, -np.pi], [4, 2, np.pi])
        h, A, c = bar.rows_at(x)
        d = x[:2] - C
        hv = d @ d - R**2
        lg = np.array([2 * d @ [np.cos(x[2]), np.sin(x[2])], 0.0])
        assert abs(h[0] - hv) <= 1e-10
        np.testing.assert_allclose(A[0], lg, rtol=0, atol=1e-10)
        assert abs(c[0] - 1.5 * hv) <= 1e-10  # L_f h = 0


@pytest.mark.parametrize("grad", [True, False], ids=["grad_h", "autograd"])
def test_pendulum_row_with_drift(grad):
    bar = pendulum(grad)
    for x in ([0.3, -0.4], [-0.7, 1.1], [0.0, 0.0]):
        x = np.array(x)
        _, A, c = bar.rows_at(x)
        hv = 1 - x[0] ** 2 - x[1] ** 2 / 4
        lf = -2 * x[0] * x[1] + (-x[1] / 2) * (-np.sin(x[0]))
        lg = -x[1] / 2
        assert abs(A[0, 0] - lg) <= 1e-10
        assert abs(c[0] - (lf + 2 * hv)) <= 1e-10


def double_integrator_hocbf(k1: float, k2: float, cubic: bool) -> ControlAffineBarrier:
    c = torch.tensor(C, dtype=torch.float64)

    def h(x):
        return ((x[:2] - c) ** 2).sum() - R**2

    def f(x):
        return torch.cat([x[2:], torch.zeros(2, dtype=x.dtype)])

    def g(x):
        return np.vstack([np.zeros((2, 2)), np.eye(2)])

    a1 = (lambda s: k1 * s**3) if cubic else k1
    return ControlAffineBarrier(h, f, g, alpha=[a1, k2], relative_degree=2, name="disc")


@pytest.mark.parametrize("cubic", [False, True], ids=["linear", "cubic-alpha1"])
def test_degree_two_hocbf_matches_the_hand_derived_condition(cubic):
    k1, k2 = 0.8, 2.5
    bar = double_integrator_hocbf(k1, k2, cubic)
    rng = np.random.default_rng(1)
    for _ in range(10):
        x = rng.uniform([-1, -1, -2, -2], [4, 2, 2, 2])
        u = rng.uniform(-3, 3, 2)
        p, v = x[:2] - C, x[2:]
        h = p @ p - R**2
        hd = 2 * p @ v  # ḣ
        # ḧ = 2‖v‖² + 2 p·u;  ψ₁ = ḣ + α₁(h);  condition ψ̇₁ + α₂(ψ₁) ≥ 0
        if cubic:
            psi1 = hd + k1 * h**3
            cond = 2 * v @ v + 2 * p @ u + 3 * k1 * h**2 * hd + k2 * psi1
        else:
            psi1 = hd + k1 * h
            cond = 2 * v @ v + 2 * p @ u + k1 * hd + k2 * psi1
        value = bar.evaluate_next(x, u)
        assert abs(value - cond) <= 1e-10 * (1 + abs(cond))
        lin = bar.linearize(x, u)
        np.testing.assert_allclose(lin.grad, 2 * p, rtol=0, atol=1e-10)
        assert bar.h_now(x) == pytest.approx(h, abs=1e-12)


def test_single_integrator_projection_is_the_analytic_one():
    wall = ControlAffineBarrier(
        lambda x: 1.0 - x[0],
        lambda x: np.zeros(2),
        lambda x: np.eye(2),
        grad_h=lambda x: np.array([-1.0, 0.0]),
        alpha=2.0,
        name="wall",
    )
    flt = SafetyFilter([wall], [-1, -1], [1, 1])
    res = flt.filter([1.0, 0.3], np.array([0.8, 0.0]))
    assert res.status is FilterStatus.PROJECTED
    np.testing.assert_allclose(res.u, [0.4, 0.3], atol=1e-12)  # u₀ ≤ α h = 0.4
    assert res.n_linearizations == 1
    assert res.active == {"wall": True}
    assert res.h_now == {"wall": pytest.approx(0.2)}
    assert abs(res.margin["wall"]) <= 1e-9
    res = flt.filter([0.1, 0.0], np.array([0.8, 0.0]))
    assert res.status is FilterStatus.PASSED and res.margin["wall"] == pytest.approx(0.3)
    # the margin is asked of the condition: u₀ ≤ α h − margin
    m = sampled_data_margin(0.05, 2.0, 1.0)
    hard = ControlAffineBarrier(
        lambda x: 1.0 - x[0], lambda x: np.zeros(2), lambda x: np.eye(2), alpha=2.0, margin=m, name="wall"
    )
    res = SafetyFilter([hard], [-1, -1], [1, 1]).filter([1.0, 0.3], np.array([0.8, 0.0]))
    np.testing.assert_allclose(res.u, [0.4 - m, 0.3], atol=1e-12)


def test_exact_path_equals_the_general_path():
    """The exact-row fast path gives the answer the cutting-plane engine gives on the same rows."""
    bar = unicycle_disc(grad=True)
    other = FunctionBarrier(  # the same condition written as a discrete-time FunctionBarrier (γ = 1)
        h_now=lambda x: bar.h_now(x),
        h_next=lambda x, u: bar.h_next(x, u),
        gamma=1.0,
        name="disc",
    )
    fa = SafetyFilter([bar], [-0.5, -2.0], [1.0, 2.0], weights=[1.0, 0.1])
    fb = SafetyFilter([other], [-0.5, -2.0], [1.0, 2.0], weights=[1.0, 0.1])
    rng = np.random.default_rng(3)
    n_proj = 0
    for _ in range(60):
        x = rng.uniform([0.5, -0.5, -np.pi], [3.5, 1.5, np.pi])
        if bar.h_now(x) < 0:
            continue
        u = rng.uniform([-0.5, -2], [1, 2])
        ra, rb = fa.filter(u, x), fb.filter(u, x)
        assert ra.status == rb.status
        np.testing.assert_allclose(ra.u, rb.u, atol=1e-9)
        n_proj += ra.status is FilterStatus.PROJECTED
    assert n_proj >= 5


def test_state_changed_in_place_is_recomputed():
    wall = ControlAffineBarrier(
        lambda x: 1.0 - x[0], lambda x: np.zeros(2), lambda x: np.eye(2), grad_h=lambda x: np.array([-1.0, 0]), name="w"
    )
    flt = SafetyFilter([wall], [-1, -1], [1, 1])
    x = np.array([0.5, 0.0])
    assert flt.filter([1.0, 0.0], x).u[0] == pytest.approx(0.5)
    x[0] = 0.9
    assert flt.filter([1.0, 0.0], x).u[0] == pytest.approx(0.1)


def test_batch_pairs_states_with_commands_and_matches_single_calls():
    bar = unicycle_disc(grad=False)
    flt = SafetyFilter([bar], [-0.5, -2.0], [1.0, 2.0])
    rng = np.random.default_rng(4)
    X = rng.uniform([0.8, -0.2, -1.0], [1.4, 1.2, 1.0], (12, 3))
    U = np.tile([1.0, 0.0], (12, 1))
    batch = flt.filter_batch(U, X)
    for i in range(12):
        one = flt.filter(U[i], X[i])
        np.testing.assert_allclose(batch.u[i], one.u, atol=1e-9)
        assert batch.status[i] == one.status
    # one shared state for every command
    shared = flt.filter_batch(U, X[0])
    np.testing.assert_allclose(shared.u, np.tile(flt.filter(U[0], X[0]).u, (12, 1)), atol=1e-9)


def test_infeasible_rows_are_named_and_braked():
    lo = ControlAffineBarrier(
        lambda x: x[0] - 1.0, lambda x: np.zeros(2), lambda x: np.eye(2), grad_h=lambda x: np.array([1.0, 0]), name="lo"
    )
    hi = ControlAffineBarrier(
        lambda x: -x[0], lambda x: np.zeros(2), lambda x: np.eye(2), grad_h=lambda x: np.array([-1.0, 0]), name="hi"
    )
    flt = SafetyFilter([lo, hi], [-1, -1], [1, 1])
    # at x₀ = 2: lo asks u₀ ≥ −1 ... make both bind: x₀ = 3 → lo: u₀ ≥ −2; hi: −u₀ − 3 ≥ 0 → u₀ ≤ −3: box conflict
    res = flt.filter([0.0, 0.0], np.array([3.0, 0.0]))
    assert res.status is FilterStatus.FALLBACK_BRAKE
    assert res.conflict is not None
    assert res.conflict.barriers == ("hi",) and res.conflict.box == ("u[0] ≥ -1",)
    assert str(res).endswith("infeasible: 'hi' conflicts with u[0] ≥ -1")


def test_mixed_with_a_discrete_time_barrier():
    wall = ControlAffineBarrier(
        lambda x: 1.0 - x[0], lambda x: np.zeros(2), lambda x: np.eye(2), grad_h=lambda x: np.array([-1.0, 0]), name="w"
    )
    # discrete-time: x₁ + dt·u₁ stays ≤ 0.5 (dt = 0.1), γ = 1
    side = FunctionBarrier(lambda x: 0.5 - x[1], lambda x, u: 0.5 - (x[1] + 0.1 * u[..., 1]), gamma=1.0, name="side")
    flt = SafetyFilter([wall, side], [-1, -10], [1, 10])
    res = flt.filter([1.0, 10.0], np.array([0.8, 0.0]))
    assert res.status is FilterStatus.PROJECTED
    np.testing.assert_allclose(res.u, [0.2, 5.0], atol=1e-9)
    assert res.active == {"w": True, "side": True}


def test_hard_control_affine_barrier_stays_hard_under_slack():
    wall = ControlAffineBarrier(
        lambda x: 1.0 - x[0],
        lambda x: np.zeros(2),
        lambda x: np.eye(2),
        grad_h=lambda x: np.array([-1.0, 0]),
        relaxable=False,
        name="fence",
    )
    push = FunctionBarrier(lambda x: 0.0, lambda x, u: u[..., 0] - 0.9, gamma=1.0, name="push")  # wants u₀ ≥ 0.9
    flt = SafetyFilter([wall, push], [-1, -1], [1, 1], on_infeasible="slack")
    res = flt.filter([0.0, 0.0], np.array([0.8, 0.0]))  # fence: u₀ ≤ 0.2
    assert res.margin["fence"] >= -1e-6
    assert res.u[0] <= 0.2 + 1e-6


def test_vector_control_affine_barrier():
    centres = np.array([[2.0, 0.0], [0.0, 2.0], [-2.0, 0.0]])

    def h(x):
        return ((x[None, :] - centres) ** 2).sum(axis=1) - 1.0

    def grad_h(x):
        return 2 * (x[None, :] - centres)

    vec = ControlAffineBarrier(h, lambda x: np.zeros(2), lambda x: np.eye(2), grad_h=grad_h, rows=3, name="obs")
    flt = SafetyFilter([vec], [-2, -2], [2, 2])
    x = np.array([0.5, 0.3])
    res = flt.filter([2.0, 2.0], x)
    assert list(res.h_now) == ["obs[0]", "obs[1]", "obs[2]"]
    scal = [
        ControlAffineBarrier(
            lambda x, j=j: h(x)[j],
            lambda x: np.zeros(2),
            lambda x: np.eye(2),
            grad_h=lambda x, j=j: grad_h(x)[j],
            name=f"o{j}",
        )
        for j in range(3)
    ]
    ref = SafetyFilter(scal, [-2, -2], [2, 2]).filter([2.0, 2.0], x)
    np.testing.assert_allclose(res.u, ref.u, atol=1e-10)
    assert [res.active[f"obs[{j}]"] for j in range(3)] == [ref.active[f"o{j}"] for j in range(3)]
    # autograd Jacobian of a vector h
    vec_t = ControlAffineBarrier(
        lambda x: ((x[None, :] - torch.as_tensor(centres)) ** 2).sum(dim=1) - 1.0,
        lambda x: np.zeros(2),
        lambda x: np.eye(2),
        rows=3,
        name="obs",
    )
    _, A, _ = vec_t.rows_at(x)
    np.testing.assert_allclose(A, grad_h(x), atol=1e-12)


def test_errors():
    z, eye = (lambda x: np.zeros(2)), (lambda x: np.eye(2))
    with pytest.raises(ConfigError, match="grad_h is for relative_degree 1"):
        ControlAffineBarrier(lambda x: x[0], z, eye, grad_h=lambda x: x, relative_degree=2, name="a")
    with pytest.raises(ConfigError, match="2 alphas"):
        ControlAffineBarrier(lambda x: x[0], z, eye, alpha=[1.0, 2.0], name="a")
    with pytest.raises(ConfigError, match="positive"):
        ControlAffineBarrier(lambda x: x[0], z, eye, alpha=-1.0, name="a")
    with pytest.raises(ConfigError, match="margin"):
        ControlAffineBarrier(lambda x: x[0], z, eye, margin=-0.1, name="a")
    with pytest.raises(ConfigError, match="relative_degree"):
        ControlAffineBarrier(lambda x: x[0], z, eye, relative_degree=0, name="a")
    with pytest.raises(ConfigError, match="callable"):
        ControlAffineBarrier(1.0, z, eye, name="a")  # type: ignore[arg-type]
    # numpy h without grad_h: autograd impossible, a clear error
    numpy_h = ControlAffineBarrier(lambda x: float(np.sum(np.asarray(x.detach()))), z, eye, name="np")
    with pytest.raises(BarrierError, match="not a torch tensor"):
        SafetyFilter([numpy_h], [-1, -1], [1, 1]).filter([0.0, 0.0], np.zeros(2))
    # relative degree 2 asked of a degree-1 barrier: L_g ψ₀ ≠ 0
    wrong = ControlAffineBarrier(
        lambda x: 1.0 - x[0], lambda x: torch.zeros(2, dtype=x.dtype), eye, relative_degree=2, name="deg"
    )
    with pytest.raises(BarrierError, match="lower order"):
        SafetyFilter([wrong], [-1, -1], [1, 1]).filter([0.0, 0.0], np.zeros(2))
    # a NaN in the rows reaches the filter as a BarrierError (and "brake" handles it)
    nan = ControlAffineBarrier(lambda x: float("nan"), z, eye, grad_h=lambda x: np.zeros(2), name="nan")
    with pytest.raises(BarrierError, match="non-finite"):
        SafetyFilter([nan], [-1, -1], [1, 1]).filter([0.0, 0.0], np.zeros(2))
    res = SafetyFilter([nan], [-1, -1], [1, 1], on_barrier_error="brake").filter([0.5, 0.0], np.zeros(2))
    assert res.status is FilterStatus.FALLBACK_BARRIER_ERROR and res.u.tolist() == [0.0, 0.0]
    with pytest.raises(ConfigError):
        sampled_data_margin(-0.1, 1.0, 1.0)


@pytest.mark.parametrize("grad", [True, False], ids=["grad_h", "autograd"])
def test_check_barrier_passes(grad):
    from safefilter.barriers import check_barrier

    check_barrier(unicycle_disc(grad), np.array([1.0, 0.2, 0.3]), np.array([0.5, 0.1]))
    check_barrier(double_integrator_hocbf(1.0, 2.0, True), np.array([0.5, 0.0, 1.0, 0.2]), np.array([0.1, 0.1]))


def test_state_dependent_margin():
    # margin(x) = 0.1·|x₁|: at x = (0.8, 0.5) the cap on u₀ is α h − 0.05
    wall = ControlAffineBarrier(
        lambda x: 1.0 - x[0],
        lambda x: np.zeros(2),
        lambda x: np.eye(2),
        grad_h=lambda x: np.array([-1.0, 0.0]),
        alpha=2.0,
        margin=lambda x: 0.1 * abs(x[1]),
        name="wall",
    )
    res = SafetyFilter([wall], [-1, -1], [1, 1]).filter([1.0, 0.0], np.array([0.8, 0.5]))
    np.testing.assert_allclose(res.u, [0.35, 0.0], atol=1e-12)
    assert abs(res.h_next["wall"]) <= 1e-12  # the reported value is c − margin
    bad = ControlAffineBarrier(
        lambda x: 1.0 - x[0], lambda x: np.zeros(2), lambda x: np.eye(2), margin=lambda x: -1.0, name="bad"
    )
    with pytest.raises(BarrierError, match="margin"):
        SafetyFilter([bad], [-1, -1], [1, 1]).filter([1.0, 0.0], np.array([0.8, 0.5]))


def test_many_rows_working_set_gives_the_full_qp_answer(monkeypatch):
    """With more rows than the working set the answer equals the all-rows QP's, also when a row left
    out of the first solve becomes active (the fallback to every row)."""
    import safefilter.filter.exact as exact

    # rows a_j·u + d_j ≥ 0 (single integrator at x = 0, α = 1): u₀ ≤ 0.2; u₁ ≤ 0.3 + 0.001 j (8 rows,
    # nearer to ū = (1, 0) than the last); u₀ + u₁ ≥ 0.4 — satisfied at ū, active at the answer (0.2, 0.2)
    a = np.array([[-1.0, 0.0]] + [[0.0, -1.0]] * 8 + [[1.0, 1.0]])
    d = np.array([0.2] + [0.3 + 0.001 * j for j in range(8)] + [-0.4])
    rows = ControlAffineBarrier(
        lambda x: a @ x + d, lambda x: np.zeros(2), lambda x: np.eye(2), grad_h=lambda x: a, rows=10, name="r"
    )
    flt = SafetyFilter([rows], [-1, -1], [1, 1])
    res = flt.filter([1.0, 0.0], np.zeros(2))
    assert res.status is FilterStatus.PROJECTED
    np.testing.assert_allclose(res.u, [0.2, 0.2], atol=1e-12)
    assert res.active["r[0]"] and res.active["r[9]"] and not res.active["r[1]"]

    # 60 discs around a unicycle: the same answers as with every row in one QP
    rng = np.random.default_rng(7)
    centres = np.column_stack([rng.uniform(0, 5, 60), rng.uniform(-2, 2, 60)])

    def make():
        return ControlAffineBarrier(
            lambda x: ((x[None, :2] - centres) ** 2).sum(1) - 0.04,
            lambda x: np.zeros(3),
            lambda x: np.array([[np.cos(x[2]), 0.0], [np.sin(x[2]), 0.0], [0.0, 1.0]]),
            grad_h=lambda x: np.column_stack([2 * (x[None, :2] - centres), np.zeros(60)]),
            rows=60,
            name="discs",
        )

    flt = SafetyFilter([make()], [0.0, -2.0], [1.0, 2.0])
    states = []
    while len(states) < 150:
        x = np.array([rng.uniform(0, 5), rng.uniform(-2, 2), rng.uniform(-np.pi, np.pi)])
        if (((x[None, :2] - centres) ** 2).sum(1) > 0.06).all():
            states.append(x)
    answers = [flt.filter([1.0, 0.3], x) for x in states]
    monkeypatch.setattr(exact, "WORKING_ROWS", 10**9)
    ref = SafetyFilter([make()], [0.0, -2.0], [1.0, 2.0])
    n_proj = 0
    for x, got in zip(states, answers):
        want = ref.filter([1.0, 0.3], x)
        assert got.status == want.status
        np.testing.assert_allclose(got.u, want.u, atol=1e-9)
        n_proj += got.status is FilterStatus.PROJECTED
    assert n_proj >= 30


@pytest.mark.parametrize("create_graph", [False, True])
def test_one_row_jacobian_is_the_row_by_row_gradient(create_graph):
    """A scalar h's Jacobian is taken without indexing its one row: the same numbers as the
    gradient of that row (also as a graph for the next HOCBF level)."""
    bar = unicycle_disc(grad=False)
    x = torch.tensor([0.7, -0.2, 0.4], dtype=torch.float64, requires_grad=True)
    psi = (((x[:2] - torch.as_tensor(C)) ** 2).sum() - R**2).reshape(1) * torch.sin(x[2] + 1.0)
    (ref,) = torch.autograd.grad(psi[0], x, retain_graph=True, create_graph=create_graph)
    J = bar._jacobian(psi, x, create_graph=create_graph)
    assert J.shape == (1, 3) and torch.equal(J[0], ref)
    assert J.requires_grad == create_graph
    if create_graph:  # the second derivative through it is the one through the row
        (h1,) = torch.autograd.grad(J.sum(), x, retain_graph=True)
        (h2,) = torch.autograd.grad(ref.sum(), x, retain_graph=True)
        assert torch.equal(h1, h2)
