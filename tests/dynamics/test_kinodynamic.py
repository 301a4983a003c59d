"""Tests of safefilter.dynamics: frames, height field lookup, kinodynamic model, rollouts."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from safefilter.dynamics import (
    HeightField,
    KinodynamicModel,
    rollout,
    rotation_matrix_from_rpy,
    rpy_from_quaternion,
    rpy_from_rotation_matrix,
    tilt_from_rpy,
)
from safefilter.errors import ConfigError, InputError, TerrainError
from safefilter.robot import V4W
from safefilter.terrain import HeightMap

F64 = torch.float64
RES = 0.02


def plane_map(a: float, b: float, c: float = 0.0, size=(4.0, 4.0), origin=(-2.0, -2.0)) -> HeightMap:
    """Heights z = a·x + b·y + c on a grid (bilinear interpolation reproduces it exactly)."""
    nx, ny = int(round(size[0] / RES)) + 1, int(round(size[1] / RES)) + 1
    x = origin[0] + RES * np.arange(nx)
    y = origin[1] + RES * np.arange(ny)
    X, Y = np.meshgrid(x, y, indexing="ij")
    return HeightMap(a * X + b * Y + c, RES, origin)


def smooth_map() -> HeightMap:
    x = -1.0 + RES * np.arange(101)
    y = -1.0 + RES * np.arange(121)
    X, Y = np.meshgrid(x, y, indexing="ij")
    return HeightMap(0.05 * np.sin(2.1 * X) * np.cos(1.7 * Y) + 0.03 * X, RES, (-1.0, -1.0))


def state(x=0.0, y=0.0, yaw=0.0, pitch=0.0, dtype=F64) -> torch.Tensor:
    return torch.tensor([x, y, 0.0, 0.0, pitch, yaw], dtype=dtype)


@pytest.fixture(scope="module")
def flat() -> HeightField:
    return HeightField(plane_map(0.0, 0.0, 0.1), dtype=F64)


@pytest.fixture(scope="module")
def model() -> KinodynamicModel:
    return KinodynamicModel()


# ---------------------------------------------------------------------- frames
def test_rpy_round_trip_numpy_and_torch():
    rng = np.random.default_rng(0)
    n = 200
    rpy = np.stack(
        [rng.uniform(-math.pi, math.pi, n), rng.uniform(-1.5, 1.5, n), rng.uniform(-math.pi, math.pi, n)], -1
    )
    R = rotation_matrix_from_rpy(rpy[:, 0], rpy[:, 1], rpy[:, 2])
    assert isinstance(R, np.ndarray) and R.shape == (n, 3, 3)
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), (n, 3, 3)), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
    np.testing.assert_allclose(rpy_from_rotation_matrix(R), rpy, atol=1e-10)
    Rt = rotation_matrix_from_rpy(*torch.tensor(rpy).unbind(-1))
    assert isinstance(Rt, torch.Tensor)
    np.testing.assert_allclose(Rt.numpy(), R, atol=1e-14)
    np.testing.assert_allclose(rpy_from_rotation_matrix(Rt).numpy(), rpy, atol=1e-10)


def test_rotation_is_zyx_product_and_signs():
    r, p, y = 0.3, -0.2, 1.1
    Rx = np.array([[1, 0, 0], [0, math.cos(r), -math.sin(r)], [0, math.sin(r), math.cos(r)]])
    Ry = np.array([[math.cos(p), 0, math.sin(p)], [0, 1, 0], [-math.sin(p), 0, math.cos(p)]])
    Rz = np.array([[math.cos(y), -math.sin(y), 0], [math.sin(y), math.cos(y), 0], [0, 0, 1]])
    np.testing.assert_allclose(rotation_matrix_from_rpy(r, p, y), Rz @ Ry @ Rx, atol=1e-14)
    # positive pitch puts the nose (body x) down; positive roll lifts the left side (body y)
    assert rotation_matrix_from_rpy(0.0, 0.2, 0.0)[2, 0] < 0
    assert rotation_matrix_from_rpy(0.2, 0.0, 0.0)[2, 1] > 0


def test_rpy_from_quaternion_mujoco_order():
    rng = np.random.default_rng(1)
    rpy = np.stack([rng.uniform(-3, 3, 50), rng.uniform(-1.5, 1.5, 50), rng.uniform(-3, 3, 50)], -1)
    h = rpy / 2
    cr, sr, cp, sp, cy, sy = np.cos(h[:, 0]), np.sin(h[:, 0]), np.cos(h[:, 1]), np.sin(h[:, 1]), np.cos(h[:, 2]), np.sin(h[:, 2])
    # q = qz(yaw) ⊗ qy(pitch) ⊗ qx(roll), (w, x, y, z)
    q = np.stack(
        [
            cy * cp * cr + sy * sp * sr,
            cy * cp * sr - sy * sp * cr,
            cy * sp * cr + sy * cp * sr,
            sy * cp * cr - cy * sp * sr,
        ],
        -1,
    )
    np.testing.assert_allclose(rpy_from_quaternion(3.0 * q), rpy, atol=1e-10)
    np.testing.assert_allclose(rpy_from_quaternion(torch.tensor(-q)).numpy(), rpy, atol=1e-10)


def test_tilt():
    np.testing.assert_allclose(tilt_from_rpy(0.3, 0.0), 0.3, atol=1e-12)
    np.testing.assert_allclose(tilt_from_rpy(0.0, -0.4), 0.4, atol=1e-12)
    R = rotation_matrix_from_rpy(0.3, 0.4, 2.0)
    np.testing.assert_allclose(tilt_from_rpy(0.3, 0.4), math.acos(R[2, 2]), atol=1e-12)
    assert float(tilt_from_rpy(torch.tensor(0.3), 0.4)) == pytest.approx(math.acos(R[2, 2]))


def test_frames_reject_bad_shapes():
    with pytest.raises(InputError):
        rpy_from_rotation_matrix(np.eye(2))
    with pytest.raises(InputError):
        rpy_from_quaternion([1.0, 0.0, 0.0])


# ---------------------------------------------------------------------- height field
def test_lookup_matches_heightmap_and_plane_exactly():
    hm = smooth_map()
    hf = HeightField(hm, dtype=F64)
    rng = np.random.default_rng(2)
    x = rng.uniform(-1.0, 1.0, 500)
    y = rng.uniform(-1.0, 1.4, 500)
    np.testing.assert_allclose(hf.height(torch.tensor(x), torch.tensor(y)).numpy(), hm.height_at(x, y), atol=1e-12)
    # a plane is reproduced exactly, value and gradient
    pf = HeightField(plane_map(0.3, -0.2, 0.05), dtype=F64)
    xt = torch.tensor(x, requires_grad=True)
    yt = torch.tensor(y, requires_grad=True)
    z = pf.height(xt, yt)
    np.testing.assert_allclose(z.detach().numpy(), 0.3 * x - 0.2 * y + 0.05, atol=1e-12)
    z.sum().backward()
    np.testing.assert_allclose(xt.grad.numpy(), 0.3, atol=1e-9)
    np.testing.assert_allclose(yt.grad.numpy(), -0.2, atol=1e-9)


def test_lookup_broadcasts_and_keeps_dtype():
    hf = HeightField(smooth_map())  # float32 default
    z = hf.height(torch.zeros(3, 1, dtype=F64), torch.zeros(1, 4, dtype=F64))
    assert z.shape == (3, 4) and z.dtype == F64
    z32 = hf.height([0.1, 0.2], [0.3, 0.4])
    assert z32.dtype == torch.float32 and z32.shape == (2,)
    np.testing.assert_allclose(z32.numpy(), smooth_map().height_at([0.1, 0.2], [0.3, 0.4]), atol=1e-6)


def test_lookup_gradcheck_float64():
    hf = HeightField(smooth_map(), dtype=F64)
    g = torch.Generator().manual_seed(3)
    x = (torch.rand(20, generator=g, dtype=F64) * 1.8 - 0.9).requires_grad_()
    y = (torch.rand(20, generator=g, dtype=F64) * 2.2 - 0.9).requires_grad_()
    assert torch.autograd.gradcheck(hf.height, (x, y), eps=1e-7, atol=1e-6)


def test_nan_cells_filled_with_known_minimum_or_given_value():
    h = np.full((5, 6), 0.4)
    h[1, 2] = -0.1
    h[3, 3] = np.nan
    hm = HeightMap(h, 0.1)
    hf = HeightField(hm, dtype=F64)
    assert hf.fill == -0.1
    assert float(hf.heights[3, 3]) == -0.1
    assert float(hf.height(0.3, 0.3)) == pytest.approx(-0.1)
    assert float(HeightField(hm, fill=2.0, dtype=F64).height(0.3, 0.3)) == pytest.approx(2.0)
    known = hf.is_known(torch.tensor([0.3, 0.05, 0.25, 0.6]), torch.tensor([0.3, 0.05, 0.05, 0.2]))
    assert known.tolist() == [False, True, True, False]  # last point is off the map (x_max = 0.4)
    assert not bool(hf.heights.isnan().any())
    with pytest.warns(RuntimeWarning):
        allnan = HeightField(HeightMap(np.full((3, 3), np.nan), 0.1))
    assert allnan.fill == 0.0
    with pytest.raises(TerrainError):
        HeightField(hm, fill=float("nan"))
    with pytest.raises(TerrainError):
        HeightField(h)  # not a HeightMap


def test_off_map_clamps_to_border_with_zero_gradient():
    hm = plane_map(0.3, -0.2, size=(1.0, 1.0), origin=(0.0, 0.0))
    hf = HeightField(hm, dtype=F64)
    x = torch.tensor([1.5, -0.7, 0.5], dtype=F64, requires_grad=True)
    y = torch.tensor([0.5, 0.5, 2.0], dtype=F64, requires_grad=True)
    z = hf.height(x, y)
    np.testing.assert_allclose(z.detach().numpy(), [0.3 * 1.0 - 0.1, -0.1, 0.15 - 0.2], atol=1e-12)
    z.sum().backward()
    np.testing.assert_allclose(x.grad.numpy(), [0.0, 0.0, 0.3], atol=1e-9)
    np.testing.assert_allclose(y.grad.numpy(), [-0.2, -0.2, 0.0], atol=1e-9)
    assert hf.contains(x, y).tolist() == [False, False, False]
    assert hf.contains(0.5, 0.5).item() and not hf.contains(0.5, 0.5, margin=0.6).item()


# ---------------------------------------------------------------------- model: flat ground
@pytest.mark.parametrize("yaw", [0.0, 0.7, -2.5])
def test_straight_on_flat_ground(flat, model, yaw):
    v, dt, T = 0.9, 0.1, 12
    U = torch.tensor([v, 0.0], dtype=F64).expand(1, T, 2)
    S = rollout(model, state(0.2, -0.3, yaw), U, flat, dt)[0]
    d = v * dt * torch.arange(T + 1, dtype=F64)
    np.testing.assert_allclose(S[:, 0].numpy(), 0.2 + d * math.cos(yaw), atol=1e-12)
    np.testing.assert_allclose(S[:, 1].numpy(), -0.3 + d * math.sin(yaw), atol=1e-12)
    assert float(torch.hypot(S[-1, 0] - 0.2, S[-1, 1] + 0.3)) == pytest.approx(v * dt * T, abs=1e-12)
    np.testing.assert_allclose(S[1:, 2].numpy(), 0.1 + model.ride_height, atol=1e-12)
    np.testing.assert_allclose(S[1:, 3:5].numpy(), 0.0, atol=1e-12)
    np.testing.assert_allclose(S[:, 5].numpy(), yaw, atol=1e-12)
    assert model.ride_height == V4W.wheel_radius


@pytest.mark.parametrize("v, w", [(1.0, 0.8), (0.5, -0.6), (-0.6, 0.5)])
def test_constant_turn_traces_circle(flat, model, v, w):
    dt, T, yaw0 = 0.1, 30, 0.4
    U = torch.tensor([v, w], dtype=F64).expand(1, T, 2)
    S = rollout(model, state(0.1, 0.2, yaw0), U, flat, dt)[0]
    t = dt * torch.arange(T + 1, dtype=F64)
    R = v / w  # signed radius; centre to the left of the heading when R > 0
    cx, cy = 0.1 - R * math.sin(yaw0), 0.2 + R * math.cos(yaw0)
    psi = yaw0 + w * t
    np.testing.assert_allclose(S[:, 0].numpy(), (cx + R * torch.sin(psi)).numpy(), atol=1e-12)
    np.testing.assert_allclose(S[:, 1].numpy(), (cy - R * torch.cos(psi)).numpy(), atol=1e-12)
    np.testing.assert_allclose(torch.hypot(S[:, 0] - cx, S[:, 1] - cy).numpy(), abs(R), atol=1e-12)
    wrapped = torch.remainder(psi + math.pi, 2 * math.pi) - math.pi
    np.testing.assert_allclose(S[:, 5].numpy(), wrapped.numpy(), atol=1e-12)


def test_yaw_rate_clamped_to_steering_limit(flat, model):
    L = V4W.wheelbase
    k_max, k_min = math.tan(V4W.steer_max) / L, math.tan(V4W.steer_min) / L
    u = torch.tensor(
        [[1.0, 5.0], [1.0, -5.0], [-0.5, 5.0], [-0.5, -5.0], [0.0, 1.0], [3.0, 0.0], [-2.0, 0.0], [1.0, 1.0]],
        dtype=F64,
    )
    dt = 0.05
    out = model.step(state().expand(len(u), 6), u, flat, dt)
    yaw_rate = out[:, 5] / dt
    expected = [k_max, k_min, -0.5 * k_min, -0.5 * k_max, 0.0, 0.0, 0.0, 1.0]
    np.testing.assert_allclose(yaw_rate.numpy(), expected, atol=1e-12)
    assert k_max == pytest.approx(1.2802, abs=1e-4) and k_min == pytest.approx(-1.4699, abs=1e-4)
    # speed limited to [v_min, v_max]: straight lines of length v·dt
    np.testing.assert_allclose(out[5, 0].item(), V4W.v_max * dt, atol=1e-12)
    np.testing.assert_allclose(out[6, 0].item(), V4W.v_min * dt, atol=1e-12)
    np.testing.assert_allclose(out[4, :2].numpy(), 0.0, atol=1e-15)  # v = 0 does not move or turn
    np.testing.assert_allclose(model.limit_command(u).numpy()[:, 1], expected, atol=1e-12)
    free = KinodynamicModel(limit_speed=False).step(state(), torch.tensor([3.0, 0.0], dtype=F64), flat, dt)
    assert free[0].item() == pytest.approx(3.0 * dt, abs=1e-12)


def test_gradient_vanishes_when_saturated_unless_soft(flat):
    u = torch.tensor([1.0, 5.0], dtype=F64, requires_grad=True)
    out = KinodynamicModel().step(state(), u, flat, 0.1)
    (gv, gw) = torch.autograd.grad(out[5], u)[0]
    assert gw.item() == 0.0 and gv.item() == pytest.approx(0.1 * math.tan(V4W.steer_max) / V4W.wheelbase)
    soft = KinodynamicModel(limit="soft", soft_sharpness=5.0)
    gw_soft = torch.autograd.grad(soft.step(state(), u, flat, 0.1)[5], u)[0][1]
    assert gw_soft.item() > 0.0
    # the soft limit stays close to the hard one well inside and at the limit
    sharp = KinodynamicModel(limit="soft", soft_sharpness=200.0)
    uu = torch.tensor([[1.0, 0.5], [1.0, 5.0], [0.0, 1.0]], dtype=F64)
    np.testing.assert_allclose(sharp.limit_command(uu).numpy(), KinodynamicModel().limit_command(uu).numpy(), atol=math.log(2) / 200 + 1e-12)
    assert sharp.limit_command(uu)[2, 1].item() == 0.0


# ---------------------------------------------------------------------- model: tilted terrain
ALPHA = 0.3


@pytest.fixture(scope="module")
def slope_x() -> HeightField:
    return HeightField(plane_map(math.tan(ALPHA), 0.0), dtype=F64)


def test_climbing_along_x_pitches_nose_up_negative(slope_x, model):
    out = model.step(state(0.0, 0.0, 0.0), torch.tensor([0.5, 0.0], dtype=F64), slope_x, 0.1)
    assert out[4].item() == pytest.approx(-ALPHA, abs=1e-12)  # nose up = negative pitch
    assert out[3].item() == pytest.approx(0.0, abs=1e-12)
    assert out[2].item() == pytest.approx(math.tan(ALPHA) * out[0].item() + model.ride_height, abs=1e-12)
    down = model.step(state(0.0, 0.0, math.pi), torch.tensor([0.5, 0.0], dtype=F64), slope_x, 0.1)
    assert down[4].item() == pytest.approx(ALPHA, abs=1e-12)  # descending: nose down = positive pitch


def test_driving_across_slope_rolls(slope_x, model):
    # heading +y: the left side points to −x, which is lower → negative roll
    left_low = model.step(state(0.0, 0.0, math.pi / 2), torch.tensor([0.5, 0.0], dtype=F64), slope_x, 0.1)
    assert left_low[3].item() == pytest.approx(-ALPHA, abs=1e-12)
    assert left_low[4].item() == pytest.approx(0.0, abs=1e-12)
    right_low = model.step(state(0.0, 0.0, -math.pi / 2), torch.tensor([0.5, 0.0], dtype=F64), slope_x, 0.1)
    assert right_low[3].item() == pytest.approx(ALPHA, abs=1e-12)


def test_slope_projection_shortens_planar_step(slope_x):
    dt, v = 0.1, 0.5
    settled = KinodynamicModel().pose_on_terrain(*(torch.tensor(a, dtype=F64) for a in (0.0, 0.0, 0.0)), slope_x)
    out = KinodynamicModel().step(settled, torch.tensor([v, 0.0], dtype=F64), slope_x, dt)
    assert out[0].item() == pytest.approx(v * math.cos(ALPHA) * dt, abs=1e-12)
    plain = KinodynamicModel(slope_projection=False).step(settled, torch.tensor([v, 0.0], dtype=F64), slope_x, dt)
    assert plain[0].item() == pytest.approx(v * dt, abs=1e-12)


@pytest.mark.parametrize("a, b, yaw", [(0.3, -0.2, 0.4), (-0.5, 0.4, 2.6), (0.1, 0.7, -1.9)])
def test_pose_matches_plane_normal(model, a, b, yaw):
    """rpy of the pose: body z axis = plane normal, body x axis heads along yaw (frames convention)."""
    hf = HeightField(plane_map(a, b), dtype=F64)
    s = model.pose_on_terrain(torch.tensor(0.1, dtype=F64), torch.tensor(-0.2, dtype=F64), torch.tensor(yaw, dtype=F64), hf)
    R = rotation_matrix_from_rpy(s[3].item(), s[4].item(), s[5].item())
    n = np.array([-a, -b, 1.0]) / math.sqrt(1 + a * a + b * b)
    np.testing.assert_allclose(R[:, 2], n, atol=1e-12)
    heading = R[:2, 0] / np.linalg.norm(R[:2, 0])
    np.testing.assert_allclose(heading, [math.cos(yaw), math.sin(yaw)], atol=1e-12)
    assert s[2].item() == pytest.approx(0.1 * a - 0.2 * b + model.ride_height, abs=1e-12)


def test_contact_points_layout(model):
    cx, cy = model.contact_points(torch.tensor(1.0, dtype=F64), torch.tensor(2.0, dtype=F64), torch.tensor(math.pi / 2, dtype=F64))
    hl, hw = V4W.wheelbase / 2, V4W.track / 2
    # heading +y: front is +y, left is −x; order FL, FR, RL, RR
    np.testing.assert_allclose(cx.numpy(), [1 - hw, 1 + hw, 1 - hw, 1 + hw], atol=1e-12)
    np.testing.assert_allclose(cy.numpy(), [2 + hl, 2 + hl, 2 - hl, 2 - hl], atol=1e-12)


def test_on_map(model):
    hm = plane_map(0.0, 0.0, size=(2.0, 1.0), origin=(0.0, 0.0))
    s = torch.tensor([[1.0, 0.5, 0, 0, 0, 0], [0.1, 0.5, 0, 0, 0, 0], [1.0, 0.5, 0, 0, 0, math.pi / 2], [5.0, 5.0, 0, 0, 0, 0]], dtype=F64)
    assert model.on_map(s, hm).tolist() == [True, False, True, False]
    assert model.on_map(s[2], HeightField(hm), margin=0.35).item() is False


# ---------------------------------------------------------------------- gradients, batching, rollouts
def test_step_gradcheck_wrt_u_and_state(model):
    hf = HeightField(smooth_map(), dtype=F64)
    g = torch.Generator().manual_seed(4)
    s = torch.stack(
        [
            torch.rand(6, generator=g, dtype=F64) - 0.5,
            torch.rand(6, generator=g, dtype=F64) - 0.5,
            torch.zeros(6, dtype=F64),
            torch.zeros(6, dtype=F64),
            0.2 * (torch.rand(6, generator=g, dtype=F64) - 0.5),
            6.0 * (torch.rand(6, generator=g, dtype=F64) - 0.5),
        ],
        -1,
    ).requires_grad_()
    u = torch.stack(
        [0.2 + 1.5 * torch.rand(6, generator=g, dtype=F64), 0.4 * (torch.rand(6, generator=g, dtype=F64) - 0.5)], -1
    ).requires_grad_()
    assert torch.autograd.gradcheck(lambda s_, u_: model.step(s_, u_, hf, 0.1), (s, u), eps=1e-7, atol=1e-6)
    soft = KinodynamicModel(limit="soft")
    u_sat = torch.tensor([[1.0, 3.0], [2.5, -0.1]], dtype=F64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda u_: soft.step(s[:2].detach(), u_, hf, 0.1), (u_sat,), eps=1e-7, atol=1e-6)


def test_step_broadcasts(flat, model):
    s = torch.tensor([[0, 0, 0, 0, 0, 0.1], [1, 1, 0, 0, 0, -0.3], [0.5, -1, 0, 0, 0, 2.0]], dtype=F64)
    u = torch.tensor([[0.5, 0.2], [1.0, -0.4]], dtype=F64)
    out = model.step(s[:, None, :], u[None, :, :], flat, 0.1)
    assert out.shape == (3, 2, 6)
    for i in range(3):
        for j in range(2):
            np.testing.assert_allclose(out[i, j].numpy(), model.step(s[i], u[j], flat, 0.1).numpy(), atol=1e-15)
    assert model.step(s, u[0], flat, 0.1).shape == (3, 6)
    assert model.step(s[0], u, flat, 0.1).shape == (2, 6)


def test_next_pose_accepts_array_likes_and_keeps_graph(flat, model):
    u = torch.tensor([0.8, 0.3], dtype=F64, requires_grad=True)
    p = model.next_pose([0.0, 0.0, 0.0, 0.0, 0.0, 0.0], u, flat, 0.1)
    assert isinstance(p, torch.Tensor) and p.dtype == F64 and p.requires_grad
    np.testing.assert_allclose(p.detach().numpy(), model.step(state(), u.detach(), flat, 0.1).numpy(), atol=1e-15)
    (g,) = torch.autograd.grad(p[5], u)
    np.testing.assert_allclose(g.numpy(), [0.0, 0.1], atol=1e-15)
    assert model.next_pose(np.zeros(6), [1, 0], flat, 0.1).dtype == F64  # ints take the field's dtype


@pytest.mark.parametrize("dtype", [torch.float32, F64])
def test_rollout_equals_python_loop(model, dtype):
    hf = HeightField(smooth_map(), dtype=dtype)
    g = torch.Generator().manual_seed(5)
    K, T = 7, 6
    U = torch.stack([2.0 * torch.rand(K, T, generator=g) - 0.5, 2.0 * torch.rand(K, T, generator=g) - 1.0], -1).to(dtype)
    s0 = torch.tensor([0.1, -0.2, 0.0, 0.0, 0.0, 0.5], dtype=dtype)
    S = rollout(model, s0, U, hf, 0.1)
    assert S.shape == (K, T + 1, 6) and S.dtype == dtype
    for k in range(K):
        s = s0
        np.testing.assert_array_equal(S[k, 0].numpy(), s0.numpy())
        for t in range(T):
            s = model.step(s, U[k, t], hf, 0.1)
            np.testing.assert_allclose(S[k, t + 1].numpy(), s.numpy(), atol=1e-6 if dtype == torch.float32 else 1e-14)
    # per-sequence start states, and the no-grad path gives the same numbers without a graph
    S2 = rollout(model, s0.expand(K, 6), U.requires_grad_(), hf, 0.1, grad=False)
    assert not S2.requires_grad
    np.testing.assert_array_equal(S2.numpy(), S.detach().numpy())


def test_rollout_grad_flows_to_commands(model):
    hf = HeightField(smooth_map(), dtype=F64)
    U = torch.full((3, 4, 2), 0.5, dtype=F64, requires_grad=True)
    S = rollout(model, torch.zeros(6, dtype=F64), U, hf, 0.1)
    S[:, -1, 0].sum().backward()
    assert U.grad is not None and torch.all(U.grad[..., 0] > 0)


# ---------------------------------------------------------------------- errors
def test_bad_inputs_raise_library_errors(flat, model):
    s, u = state(), torch.tensor([0.5, 0.0], dtype=F64)
    with pytest.raises(InputError, match="state"):
        model.step(torch.zeros(5, dtype=F64), u, flat, 0.1)
    with pytest.raises(InputError, match="u must"):
        model.step(s, torch.zeros(3, dtype=F64), flat, 0.1)
    with pytest.raises(InputError, match="dt"):
        model.step(s, u, flat, 0.0)
    with pytest.raises(InputError, match="NaN"):
        model.step(torch.full((6,), float("nan"), dtype=F64), u, flat, 0.1)
    with pytest.raises(InputError, match="broadcast"):
        model.step(s.expand(3, 6), u.expand(4, 2), flat, 0.1)
    with pytest.raises(InputError):
        model.step([0.0] * 6, u, flat, 0.1)
    with pytest.raises(TerrainError):
        model.step(s, u, np.zeros((4, 4)), 0.1)
    with pytest.raises(InputError, match="U must"):
        rollout(model, s, torch.zeros(3, 4, 3, dtype=F64), flat, 0.1)
    with pytest.raises(InputError, match="state0"):
        rollout(model, torch.zeros(5, 6, dtype=F64), torch.zeros(3, 4, 2, dtype=F64), flat, 0.1)
    with pytest.raises(ConfigError, match="limit"):
        KinodynamicModel(limit="tanh")
    with pytest.raises(ConfigError):
        KinodynamicModel(soft_sharpness=0.0)
