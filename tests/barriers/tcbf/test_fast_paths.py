"""The T-CBF barrier's trimmed per-call paths give the numbers of the checked public paths, bit for bit.

``TCBFBarrier.h_next`` skips the public functions' input checks (``KinodynamicModel._step``,
``MapTensor.sample_patches``), ``HeightField`` and ``MapGrid`` read a few wheel cells without building
their coefficient tables, and the network applies its layers as functions. Each is compared here
with the path it replaces.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn

from safefilter.barriers.observation import TerrainObservation
from safefilter.barriers.tcbf import TCBFBarrier, load_default
from safefilter.barriers.tcbf.network import TCBF, TCBFConfig
from safefilter.barriers.tcbf.onnx_geometry import F32, MapGrid
from safefilter.dynamics import HeightField, KinodynamicModel
from safefilter.terrain import HeightMap, MapTensor, extract_patches_torch

RES = 0.02


def rough_map(seed: int = 0, holes: bool = True) -> HeightMap:
    rng = np.random.default_rng(seed)
    x = np.arange(120) * RES
    h = 0.05 * np.sin(3 * x)[:, None] * np.cos(2 * x)[None, :] + 0.01 * rng.standard_normal((120, 120))
    if holes:
        h[40:55, 60:75] = np.nan
        h[:8, :] = np.nan
    return HeightMap(h, RES, (-1.0, -1.2))


def points(n: int, seed: int = 1) -> np.ndarray:
    """World points over the map and just beyond its border, some exactly on cell corners."""
    rng = np.random.default_rng(seed)
    p = rng.uniform([-1.1, -1.3], [1.5, 1.3], size=(n, 2))
    p[: n // 4] = np.round(p[: n // 4] / RES) * RES  # on cell corners
    p[0] = (-1.0, -1.2)  # the first cell centre
    p[1] = (-1.0 + 119 * RES, -1.2 + 119 * RES)  # the last one
    return p


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_heightfield_few_points_equal_the_table(dtype):
    hm = rough_map()
    xy = torch.tensor(points(16), dtype=dtype).reshape(4, 4, 2)  # 16 points: read cell by cell
    few = HeightField(hm, dtype=dtype).height_xy(xy)
    table_field = HeightField(hm, dtype=dtype)
    table_field.height_xy(torch.tensor(points(200, seed=5), dtype=dtype))  # > FEW_POINTS: builds the table
    assert (dtype, torch.device("cpu")) in table_field._coef_cache
    table = table_field.height_xy(xy)
    assert torch.equal(few, table)
    # gradients too (the coefficients are constants either way)
    a, b = xy.clone().requires_grad_(True), xy.clone().requires_grad_(True)
    HeightField(hm, dtype=dtype).height_xy(a).sum().backward()
    table_field.height_xy(b).sum().backward()
    assert torch.equal(a.grad, b.grad)


def test_map_grid_few_points_equal_the_table():
    hm = rough_map()
    p = points(40).astype(F32)
    few = MapGrid(hm).height_xy_slopes(p[:, 0], p[:, 1])
    grid = MapGrid(hm)
    _ = grid.coef  # build the table
    table = grid.height_xy_slopes(p[:, 0], p[:, 1])
    for a, b in zip(few, table):
        np.testing.assert_array_equal(a, b)


def _module_h(model: TCBF, patch: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    """The network through its modules' own calls (what ``TCBF._h`` did before it applied them as functions)."""
    x = model.cnn(model.normalize(patch))
    features = model.features(x.flatten(1))
    enc = model.encoder(u / model.command_scale.to(u.dtype))
    head = model.head
    if hasattr(head, "film"):
        scale, shift = head.film(enc).chunk(2, dim=-1)
        return head.mlp(head.act(torch.addcmul(shift, features, scale))).squeeze(-1)
    return head.mlp(torch.cat([head.act(features), enc], dim=-1)).squeeze(-1)


@pytest.mark.parametrize("head", ["film", "concat"])
@pytest.mark.parametrize("activation", ["silu", "relu", "tanh"])
def test_network_layers_as_functions_equal_the_module_calls(head, activation):
    torch.manual_seed(0)
    model = TCBF(TCBFConfig(head=head, activation=activation)).eval()
    patch = 0.2 * torch.randn(3, 100, 40)
    u = torch.randn(3, 2)
    p1, p2 = patch.clone().requires_grad_(True), patch.clone().requires_grad_(True)
    h1, h2 = model._h(p1, u), _module_h(model, p2, u)
    assert torch.equal(h1, h2)
    h1.sum().backward()
    h2.sum().backward()
    assert torch.equal(p1.grad, p2.grad)


def test_a_conv_with_another_padding_mode_is_called_as_a_module():
    torch.manual_seed(0)
    model = TCBF().eval()
    model.cnn[0].padding_mode = "circular"  # F.conv2d with `padding` would pad with zeros
    patch = 0.2 * torch.randn(1, 100, 40)
    u = torch.randn(1, 2)
    assert torch.equal(model._h(patch, u), _module_h(model, patch, u))


def test_one_partly_unknown_patch_takes_the_conservative_minimum():
    torch.manual_seed(0)
    model = TCBF().eval().double()
    patch = 0.2 * torch.randn(2, 100, 40, dtype=torch.float64)
    patch[:, :20, :10] = float("nan")
    u = torch.randn(2, 2, dtype=torch.float64)
    cfg = model.config
    expected = torch.minimum(model._h(patch, u), model._h(torch.nan_to_num(patch, nan=cfg.ground_fill), u))
    one = torch.cat([model(patch[i : i + 1], u[i : i + 1]) for i in range(2)])  # the B = 1 path
    torch.testing.assert_close(one, expected, rtol=0, atol=1e-12)
    torch.testing.assert_close(model(patch, u), expected, rtol=0, atol=1e-12)  # the indexed B > 1 path


@pytest.mark.parametrize("horizon", [1, 3])
def test_h_next_equals_the_public_functions(horizon):
    """h_next and its gradient: the checked path (next_pose, extract_patches_torch, model) gives the same bits."""
    hm = rough_map(holes=True)
    bar = TCBFBarrier(load_default(), horizon=horizon)
    obs = TerrainObservation(
        state=np.array([0.1, 0.0, 0.02, 0.0, 0.0, 0.3]), heightmap=hm, last_command=np.zeros(2), dt=0.1
    )
    prep = bar._prepare(obs)
    dyn: KinodynamicModel = bar.dynamics
    for u0 in ([0.8, 0.4], [-0.5, -1.0], [0.0, 0.0], [1.0, 1.5]):
        u1 = torch.tensor(u0, dtype=torch.float32, requires_grad=True)
        h1 = bar.h_next(obs, u1)
        (g1,) = torch.autograd.grad(h1, u1)
        u2 = torch.tensor(u0, dtype=torch.float32, requires_grad=True)
        U = u2[None]
        poses = [dyn.next_pose(prep.state[None], U, prep.heightfield, obs.dt)]
        for _ in range(horizon - 1):
            poses.append(dyn.next_pose(poses[-1], U, prep.heightfield, obs.dt))
        nxt = torch.cat(poses)
        z_ref = prep.z + (nxt[:, 2] - prep.z_stay)
        patches = extract_patches_torch(
            prep.map_tensor, nxt[:, [0, 1, 5]], bar.patch_spec, z_ref=z_ref, nan_unknown=True
        )
        h2 = bar.model(patches.heights, U.repeat(horizon, 1), nxt[:, 3:5]).amin()
        (g2,) = torch.autograd.grad(h2, u2)
        assert torch.equal(h1, h2), u0
        assert torch.equal(g1, g2), u0


def test_h_now_equals_the_public_functions():
    hm = rough_map()
    bar = TCBFBarrier(load_default(), crop=False)  # the crop moves the grid: the same heights, other rounding
    state = np.array([0.2, -0.1, 0.03, 0.02, -0.05, 2.0])
    obs = TerrainObservation(state=state, heightmap=hm, last_command=np.array([0.4, 0.2]), dt=0.1)
    s = torch.tensor(state, dtype=torch.float32)
    mt = MapTensor(hm, dtype=torch.float32)
    patch = extract_patches_torch(mt, s[[0, 1, 5]][None], bar.patch_spec, z_ref=s[2:3], nan_unknown=True).heights
    with torch.no_grad():
        expected = float(bar.model(patch, torch.tensor([[0.4, 0.2]])))
    assert bar.h_now(obs) == expected


def test_a_non_finite_predicted_pose_is_an_error():
    class Broken(nn.Module):
        def next_pose(self, state, u, hf, dt):
            return torch.full((u.shape[0], 6), float("nan")) + 0 * u.sum()

    from safefilter.errors import InputError

    bar = TCBFBarrier(load_default(), model_dynamics=Broken())
    obs = TerrainObservation(state=np.zeros(6), heightmap=rough_map(holes=False), last_command=np.zeros(2), dt=0.1)
    with pytest.raises(InputError, match="non-finite pose"):
        bar.h_next(obs, torch.zeros(2))


def test_a_new_barrier_never_reads_a_freed_barriers_cache_entries():
    """The per-observation cache key is a sentinel of the instance, not ``id(self)``: CPython hands a freed
    barrier's id to the next object of its size, and a horizon-3 barrier reading a horizon-1 barrier's
    (smaller) map crop was off by 4e-3 (the flaky horizon test of session 7)."""
    hm = rough_map(holes=False)
    obs = TerrainObservation(state=np.array([0.1, 0.0, 0.02, 0.0, 0.0, 0.3]), heightmap=hm, dt=0.1)
    U = torch.tensor([[0.0, 0.0], [0.5, 0.0], [1.0, 0.3], [-0.5, -0.5]])
    net = load_default()
    fresh = TerrainObservation(state=obs.state, heightmap=hm, dt=0.1)
    expected = TCBFBarrier(net, horizon=3).h_next(fresh, U)
    reused = 0
    for _ in range(20):
        first = TCBFBarrier(net, horizon=1)
        first.h_next(obs, U)
        old_id = id(first)
        del first
        second = TCBFBarrier(net, horizon=3)
        reused += id(second) == old_id
        assert torch.equal(second.h_next(obs, U), expected)
        obs.cache.clear()
    assert reused > 0  # the case the test is about did happen


def test_the_numpy_guard_gives_the_torch_guards_values_and_gradients(monkeypatch):
    """``TCBFBarrier.numpy_guard``: the guard checked by its NumPy twin gives the torch guard's flags, so
    the same h_now, h_next and gradients, bit for bit; on a map with speckle ahead of the robot both a
    flagged current patch and flagged predicted patches (of an unflagged current one) occur."""
    from safefilter.barriers.tcbf.barrier import guard_path
    from safefilter.barriers.tcbf.guard import PatchGuard
    from safefilter.barriers.tcbf.io import default_model_path

    rng = np.random.default_rng(3)
    h = 0.03 * np.sin(np.arange(300) * 0.05)[:, None] * np.ones((1, 200)) + 0.002 * rng.standard_normal((300, 200))
    h[150:, :] += rng.uniform(-0.2, 0.2, (150, 200)) * (rng.random((150, 200)) < 0.02)  # speckle beyond x = 1.2 m
    h[60:80, 90:110] = np.nan
    hm = HeightMap(h, 0.008)
    guard = PatchGuard.load(guard_path(default_model_path()))
    commands = torch.tensor([[1.0, 0.0], [0.5, 1.0], [0.0, 0.0], [-0.8, -1.5], [1.0, 1.5]], dtype=torch.float32)
    seen = {"now": 0, "clean": 0, "next": 0, "next clean": 0}
    for x in np.linspace(0.2, 1.3, 12):
        out = {}
        for fast in (True, False):
            monkeypatch.setattr(TCBFBarrier, "numpy_guard", fast)
            bar = TCBFBarrier(load_default(), guard=guard)
            obs = TerrainObservation(
                state=np.array([x, 0.8, 0.0, 0.0, 0.0, 0.05]), heightmap=hm, last_command=np.array([0.5, 0.0]), dt=0.1
            )
            u = commands.clone().requires_grad_(True)
            hn = bar.h_next(obs, u)
            (g,) = torch.autograd.grad(hn.sum(), u)
            out[fast] = (bar.h_now(obs), hn.detach(), g, bar._prepare(obs).flagged)
        (a_now, a_next, a_g, a_flag), (b_now, b_next, b_g, b_flag) = out[True], out[False]
        assert a_now == b_now and a_flag == b_flag, x
        assert torch.equal(a_next, b_next) and torch.equal(a_g, b_g), x
        seen["now" if a_flag else "clean"] += 1
        if not a_flag:
            seen["next"] += int((a_next <= -guard.unsafe_value).sum())
            seen["next clean"] += int((a_next > -guard.unsafe_value).sum())
    assert all(v > 0 for v in seen.values()), seen
