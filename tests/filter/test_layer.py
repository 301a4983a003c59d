"""SafetyLayer: forward equals filter_batch, gradients are the QP's (gradcheck), one-sided on boundaries."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from safefilter import ControlAffineBarrier, FilterStatus, FunctionBarrier, SafetyFilter, SafetyLayer
from safefilter.errors import ConfigError, InputError

F64 = torch.float64


def _affine_barrier(name: str, theta: torch.Tensor, *, rows: int | None = None, gamma: float = 0.5) -> FunctionBarrier:
    """h_next = c + g·u with (c, g) read from the parameter tensor θ (and the obs tensor x)."""
    r = 1 if rows is None else rows

    def h_now(x: torch.Tensor) -> torch.Tensor:  # x (B, 2) → (B,) or (B, r)
        h = theta[0 : 3 * r : 3] + 0.5 * x[:, :1]
        return h[:, 0] if rows is None else h

    def h_next(x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:  # u (..., B, 2) → (..., B) or (..., B, r)
        c = theta[0 : 3 * r : 3] + 0.3 * x[:, :1]  # (B, r)
        g = torch.stack([theta[1 : 3 * r : 3], theta[2 : 3 * r : 3]], dim=-1) * (1.0 + 0.1 * x[:, 1:2, None])
        out = c + (g * u[..., None, :]).sum(-1)
        return out[..., 0] if rows is None else out

    return FunctionBarrier(h_now=h_now, h_next=h_next, gamma=gamma, name=name, rows=rows)


def _problem(seed: int, *, rows: int | None = None, B: int = 4):
    gen = torch.Generator().manual_seed(seed)
    r = 1 if rows is None else rows
    theta = torch.randn(3 * r, generator=gen, dtype=F64)
    theta[::3] = theta[::3].abs() * 0.3 - 0.2  # rows near the nominal commands: some active, some not
    theta = theta.requires_grad_(True)
    x = (0.5 * torch.randn(B, 2, generator=gen, dtype=F64)).requires_grad_(True)
    u = (1.5 * torch.randn(B, 2, generator=gen, dtype=F64)).requires_grad_(True)
    bar = _affine_barrier("lin", theta, rows=rows)
    filt = SafetyFilter([bar], u_min=[-2.0, -1.5], u_max=[2.0, 1.5], solver="closed_form")
    return SafetyLayer(filt), u, x, theta


def _clear_of_kinks(layer: SafetyLayer, u: torch.Tensor, x: torch.Tensor, gap: float = 1e-3) -> bool:
    """No constraint within ``gap`` of switching between active and inactive at these inputs."""
    res = layer.safety_filter.filter_batch(u.detach().numpy(), x.detach())
    if not all(s in (FilterStatus.PASSED, FilterStatus.PROJECTED) for s in res.status):
        return False
    for key in res.margin:
        m = np.asarray(res.margin[key])
        act = np.asarray(res.active[key])
        if np.any((~act) & (np.abs(m) < gap)):
            return False
    U = res.u
    lb, ub = layer.safety_filter.u_min, layer.safety_filter.u_max
    near = (np.abs(U - lb) < gap) | (np.abs(U - ub) < gap)
    U_nom = u.detach().numpy()
    pinned = (U_nom < lb - gap) | (U_nom > ub + gap)
    return not np.any(near & ~pinned & (np.abs(U - U_nom) < gap))


@pytest.mark.parametrize("rows", [None, 3])
def test_forward_equals_filter_batch(rows):
    layer, u, x, _ = _problem(0, rows=rows, B=6)
    out = layer(u, x)
    ref = layer.safety_filter.filter_batch(u.detach().numpy(), x.detach())
    assert out.dtype == F64 and out.shape == (6, 2)
    np.testing.assert_array_equal(out.detach().numpy(), ref.u)
    assert list(layer.last_result.status) == list(ref.status)


def test_forward_keeps_the_dtype_and_a_single_command():
    layer, u, x, _ = _problem(1, B=1)
    out = layer(u[0].detach().float(), x[:1].detach())
    assert out.dtype == torch.float32 and out.shape == (2,)
    np.testing.assert_allclose(out.detach().numpy(), layer.last_result.u[0], rtol=1e-6)


@pytest.mark.parametrize("rows", [None, 3])
def test_gradcheck_on_random_affine_problems(rows):
    checked = 0
    statuses: set = set()
    for seed in range(40):
        layer, u, x, theta = _problem(seed, rows=rows, B=3)
        if not _clear_of_kinks(layer, u, x):
            continue
        statuses |= {s.value for s in layer.safety_filter.filter_batch(u.detach().numpy(), x.detach()).status}
        assert torch.autograd.gradcheck(lambda uu, xx, th: _rebuild(layer, th, rows)(uu, xx), (u, x, theta), eps=1e-6, atol=1e-6)
        checked += 1
        if checked >= 6 and "projected" in statuses:
            break
    assert checked >= 6 and {"passed", "projected"} <= statuses


def _rebuild(layer: SafetyLayer, theta: torch.Tensor, rows: int | None) -> SafetyLayer:
    """The same problem with the barrier reading ``theta`` (gradcheck hands in perturbed copies)."""
    f = layer.safety_filter
    bar = _affine_barrier("lin", theta, rows=rows)
    return SafetyLayer(SafetyFilter([bar], u_min=f.u_min, u_max=f.u_max, solver="closed_form"))


def test_half_plane_gradient_is_the_projection():
    # one row a·u ≥ b with W = I: J = I − a aᵀ / ‖a‖² where the row is active
    a = torch.tensor([1.0, 2.0], dtype=F64)
    bar = FunctionBarrier(h_now=lambda x: 0.0, h_next=lambda x, u: 1.0 - (u * a).sum(-1), gamma=1.0, name="hp")
    layer = SafetyLayer(SafetyFilter([bar], u_min=[-10, -10], u_max=[10, 10]))
    u = torch.tensor([[2.0, 3.0]], dtype=F64, requires_grad=True)
    J = torch.autograd.functional.jacobian(lambda v: layer(v, None), u)[0, :, 0, :]
    an = a.numpy()
    np.testing.assert_allclose(J.numpy(), np.eye(2) - np.outer(an, an) / (an @ an), atol=1e-12)
    np.testing.assert_allclose(layer(u, None).detach().numpy()[0] @ an, 1.0, atol=1e-9)


def test_weighted_projection_gradient():
    W = np.diag([1.0, 4.0])
    a = np.array([1.0, 1.0])
    at = torch.from_numpy(a)
    bar = FunctionBarrier(h_now=lambda x: 0.0, h_next=lambda x, u: 1.0 - (u * at).sum(-1), gamma=1.0, name="hp")
    layer = SafetyLayer(SafetyFilter([bar], u_min=[-10, -10], u_max=[10, 10], weights=W))
    u = torch.tensor([[2.0, 3.0]], dtype=F64, requires_grad=True)
    J = torch.autograd.functional.jacobian(lambda v: layer(v, None), u)[0, :, 0, :].numpy()
    Wi = np.linalg.inv(W)
    np.testing.assert_allclose(J, np.eye(2) - np.outer(Wi @ a, a) / (a @ Wi @ a), atol=1e-12)


def test_box_and_vertex_gradients():
    a = torch.tensor([1.0, 1.0], dtype=F64)
    bar = FunctionBarrier(h_now=lambda x: 0.0, h_next=lambda x, u: 1.0 - (u * a).sum(-1), gamma=1.0, name="hp")
    layer = SafetyLayer(SafetyFilter([bar], u_min=[-1.0, -1.0], u_max=[1.0, 1.0]))
    # outside the box in v only: v pinned at u_max, ω free
    u = torch.tensor([[3.0, -0.5]], dtype=F64, requires_grad=True)
    J = torch.autograd.functional.jacobian(lambda v: layer(v, None), u)[0, :, 0, :].numpy()
    np.testing.assert_allclose(J, [[0.0, 0.0], [0.0, 1.0]], atol=1e-12)
    # the row and the box meet at a vertex (v = 1, ω = 0): the answer does not move
    u = torch.tensor([[3.0, 0.5]], dtype=F64, requires_grad=True)
    out = layer(u, None)
    np.testing.assert_allclose(out.detach().numpy(), [[1.0, 0.0]], atol=1e-9)
    J = torch.autograd.functional.jacobian(lambda v: layer(v, None), u)[0, :, 0, :].numpy()
    np.testing.assert_allclose(J, np.zeros((2, 2)), atol=1e-12)


def test_boundary_gradient_is_the_feasible_side():
    # u_nom exactly on the row's boundary: multiplier 0, the row counts as inactive
    a = torch.tensor([1.0, 0.0], dtype=F64)
    bar = FunctionBarrier(h_now=lambda x: 0.0, h_next=lambda x, u: 1.0 - (u * a).sum(-1), gamma=1.0, name="hp")
    layer = SafetyLayer(SafetyFilter([bar], u_min=[-5, -5], u_max=[5, 5]))
    u = torch.tensor([[1.0, 0.2]], dtype=F64, requires_grad=True)
    J = torch.autograd.functional.jacobian(lambda v: layer(v, None), u)[0, :, 0, :].numpy()
    np.testing.assert_allclose(J, np.eye(2), atol=1e-12)

    def f(v: float) -> float:
        return float(layer(torch.tensor([[v, 0.2]], dtype=F64), None)[0, 0].detach())

    eps = 1e-3  # above the filter's tol, which lets a violation that small pass
    inside = (f(1.0) - f(1.0 - eps)) / eps  # from the feasible side: 1
    outside = (f(1.0 + eps) - f(1.0)) / eps  # from the violating side: 0
    assert inside == pytest.approx(J[0, 0], abs=1e-6)
    assert outside == pytest.approx(0.0, abs=1e-6)


def test_nonlinear_barrier_gradient_is_the_linearized_qp():
    # disc keep-out in command space: h_next = ‖u − c‖² − r²; at the answer the gradient is the
    # projection onto the tangent line (no curvature term)
    c = torch.tensor([0.0, 0.0], dtype=F64)
    bar = FunctionBarrier(
        h_now=lambda x: 0.0, h_next=lambda x, u: ((u - c) ** 2).sum(-1) - 1.0, gamma=1.0, name="disc"
    )
    layer = SafetyLayer(SafetyFilter([bar], u_min=[-5, -5], u_max=[5, 5], max_relinearizations=20))
    u = torch.tensor([[0.3, 0.4]], dtype=F64, requires_grad=True)
    out = layer(u, None)
    assert layer.last_result.status[0] is FilterStatus.PROJECTED
    us = out.detach().numpy()[0]
    n = us / np.linalg.norm(us)
    J = torch.autograd.functional.jacobian(lambda v: layer(v, None), u)[0, :, 0, :].numpy()
    np.testing.assert_allclose(J, np.eye(2) - np.outer(n, n), atol=1e-6)


def test_fallback_rows_get_no_gradient_and_other_rows_keep_theirs():
    # v ≥ 3 is outside the box: infeasible; the brake policy answers with the backup (a constant)
    x_min = torch.tensor([3.0, -10.0], dtype=F64)

    def h_next(x, u):
        return u[..., 0] - x[..., 0]

    bar = FunctionBarrier(h_now=lambda x: x[..., 0] * 0.0, h_next=h_next, gamma=1.0, name="vmin")
    layer = SafetyLayer(SafetyFilter([bar], u_min=[-2, -1], u_max=[2, 1]))
    obs = torch.stack([x_min, torch.tensor([0.5, 0.0], dtype=F64)])
    u = torch.tensor([[1.0, 0.5], [0.2, 0.1]], dtype=F64, requires_grad=True)
    out = layer(u, obs)
    st = list(layer.last_result.status)
    assert st[0] is not FilterStatus.PROJECTED and st[0] is not FilterStatus.PASSED
    assert st[1] is FilterStatus.PROJECTED
    out.sum().backward()
    np.testing.assert_array_equal(u.grad[0].numpy(), [0.0, 0.0])
    np.testing.assert_allclose(u.grad[1].numpy(), [0.0, 1.0], atol=1e-12)


def test_own_gradient_barrier_differentiates_through_u_nom():
    # speed limit as a control-affine barrier on the state x = (v,): ẋ = u_0, h = 1 − x
    bar = ControlAffineBarrier(
        h=lambda x: 1.0 - x[0], f=lambda x: np.zeros(1), g=lambda x: np.array([[1.0, 0.0]]),
        alpha=2.0, name="speed",
    )
    layer = SafetyLayer(SafetyFilter([bar], u_min=[-3, -3], u_max=[3, 3]))
    x = np.array([0.5])
    u = torch.tensor([[2.0, 0.7]], dtype=F64, requires_grad=True)
    out = layer(u, x)
    np.testing.assert_allclose(out.detach().numpy(), [[1.0, 0.7]], atol=1e-9)  # −u₀ + 2(1 − x) ≥ 0
    assert torch.autograd.gradcheck(lambda v: layer(v, x), (u,), eps=1e-6, atol=1e-6)


def test_bad_input_is_the_library_error():
    layer, u, x, _ = _problem(2)
    with pytest.raises(InputError):
        layer(u.detach().numpy(), x)
    with pytest.raises(InputError):
        layer(torch.zeros(4, 3, dtype=F64), x)
    with pytest.raises(InputError):
        layer(torch.tensor([[float("nan"), 0.0]] * 4, dtype=F64), x)
    with pytest.raises(InputError):
        layer(torch.zeros(4, 2, dtype=torch.int64), x)
    with pytest.raises(ConfigError):
        SafetyLayer("not a filter")  # type: ignore[arg-type]
    wide = SafetyFilter(
        [FunctionBarrier(h_now=lambda x: 1.0, h_next=lambda x, u: 1.0 - u[..., 0], gamma=1.0, name="w")],
        u_min=[-1] * 4, u_max=[1] * 4, solver="osqp",
    )
    with pytest.raises(ConfigError):
        SafetyLayer(wide)


def test_no_grad_mode_skips_the_backward_path():
    layer, u, x, _ = _problem(3)
    with torch.no_grad():
        out = layer(u, x)
    assert not out.requires_grad
    np.testing.assert_array_equal(out.numpy(), layer.last_result.u)
