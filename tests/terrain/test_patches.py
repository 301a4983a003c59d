"""Robot-centred patches: index convention, forward offset, numpy/torch agreement, gradients, unknown cells."""

import math

import numpy as np
import pytest
import torch

from safefilter.errors import ConfigError, InputError
from safefilter.terrain import (
    HeightMap,
    MapTensor,
    PatchSpec,
    extract_patches,
    extract_patches_torch,
    normalize_heights,
    patch_points,
)

RES = 0.02


def ramp_x(slope=0.5, shape=(251, 156)):
    """h = slope · x on a 5 m × 3.1 m map at 0.02 m."""
    x = np.arange(shape[0]) * RES
    return HeightMap(np.repeat((slope * x)[:, None], shape[1], axis=1), RES)


def smooth_map(shape=(151, 121)):
    x = np.arange(shape[0])[:, None] * RES
    y = np.arange(shape[1])[None, :] * RES
    return HeightMap(0.1 * np.sin(2.1 * x + 0.3) * np.cos(1.7 * y) + 0.05 * x * y, RES)


def test_default_spec_geometry():
    spec = PatchSpec()
    assert spec.shape == (100, 40) and spec.resolution == 0.008
    assert spec.length == pytest.approx(0.792) and spec.width == pytest.approx(0.312)
    s = spec.along()
    assert s[0] == pytest.approx(0.14 - 0.396) and s[-1] == pytest.approx(0.14 + 0.396)
    assert np.mean(s) == pytest.approx(spec.forward_offset)
    lat = spec.across()
    assert lat[0] == pytest.approx(-0.156) and lat[-1] == pytest.approx(0.156)
    # the default patch's cells cover the whole 0.523 m body (to 2 mm) and > 0.25 m of ground ahead
    half = spec.resolution / 2
    assert s[0] - half <= -0.523 / 2 + 0.002 and s[-1] + half > 0.523 / 2 + 0.25


@pytest.mark.parametrize("kw", [dict(rows=0), dict(cols=2.5), dict(resolution=-1.0), dict(forward_offset=np.nan)])
def test_bad_spec(kw):
    with pytest.raises(ConfigError):
        PatchSpec(**kw)


def test_ramp_yaw0_rows_go_back_to_front():
    hm = ramp_x(0.5)
    spec = PatchSpec()
    x0, y0 = 2.0, 1.5
    p = extract_patches(hm, [x0, y0, 0.0], spec)
    assert p.heights.shape == (100, 40) and p.valid.all()
    # relative height = 0.5 · s_r, constant across columns
    expected = 0.5 * spec.along()[:, None] * np.ones((1, 40))
    np.testing.assert_allclose(p.heights, expected, atol=1e-12)
    assert p.z_ref == pytest.approx(1.0)
    assert p.heights[-1, 0] > p.heights[0, 0]  # front (last row) is uphill


def test_ramp_rotated_90_degrees_transposes_pattern():
    """Heading +y: the robot's left is world −x, so heights fall with the column and rows are constant."""
    hm = ramp_x(0.5)
    spec = PatchSpec()
    p = extract_patches(hm, [2.0, 1.5, math.pi / 2], spec)
    expected = -0.5 * spec.across()[None, :] * np.ones((100, 1))
    np.testing.assert_allclose(p.heights, expected, atol=1e-12)
    assert p.heights[0, -1] < p.heights[0, 0]  # left edge lower than right edge
    # heading −y: the left is +x, heights rise with the column
    q = extract_patches(hm, [2.0, 1.5, -math.pi / 2], spec)
    np.testing.assert_allclose(q.heights, -expected, atol=1e-12)
    # heading −x: the front is downhill
    r = extract_patches(hm, [2.0, 1.5, math.pi], spec)
    np.testing.assert_allclose(r.heights, -0.5 * spec.along()[:, None] * np.ones((1, 40)), atol=1e-12)


def test_patch_points_world_coordinates():
    spec = PatchSpec(rows=3, cols=2, resolution=0.1, forward_offset=0.5)
    X, Y = patch_points([1.0, 2.0, math.pi / 2], spec)
    # rows at s = 0.4, 0.5, 0.6 ahead (+y), columns at l = -0.05 (right = +x) and +0.05 (left = -x)
    np.testing.assert_allclose(X, [[1.05, 0.95]] * 3, atol=1e-12)
    np.testing.assert_allclose(Y, [[2.4, 2.4], [2.5, 2.5], [2.6, 2.6]], atol=1e-12)


@pytest.mark.parametrize("offset", [0.14, 0.0, 0.3])
@pytest.mark.parametrize("yaw", [0.0, math.pi / 2])
def test_forward_offset_places_a_step_at_the_expected_row(offset, yaw):
    """A 0.1 m step whose cells start 0.32 m ahead of the robot: bilinear ramp over s ∈ [0.30, 0.32] m."""
    n, k0 = 251, 125  # robot on cell (125, 125) = (2.5 m, 2.5 m)
    idx = np.arange(n)
    step = np.where(idx >= k0 + 16, 0.1, 0.0)  # first raised cell 16 · 0.02 = 0.32 m ahead
    h = np.repeat(step[:, None], n, axis=1) if yaw == 0.0 else np.repeat(step[None, :], n, axis=0)
    hm = HeightMap(h, RES)
    spec = PatchSpec(forward_offset=offset)
    p = extract_patches(hm, [k0 * RES, k0 * RES, yaw], spec)
    s = spec.along()
    expected = 0.1 * np.clip((s - 0.30) / RES, 0.0, 1.0)
    np.testing.assert_allclose(p.heights, expected[:, None] * np.ones((1, spec.cols)), atol=1e-9)
    # the first row at full height: s_r ≥ 0.32 m ⇔ r ≥ (0.32 − offset)/res + (rows − 1)/2
    first = int(np.argmax(np.isclose(p.heights[:, 0], 0.1)))
    assert first == math.ceil((0.32 - offset) / spec.resolution + (spec.rows - 1) / 2 - 1e-9)
    assert 0 < first < spec.rows - 1


def test_z_ref_and_normalize():
    hm = ramp_x(0.5)
    p = extract_patches(hm, [[2.0, 1.5, 0.0], [3.0, 1.0, 0.0]], z_ref=[0.0, 2.0])
    absolute = extract_patches(hm, [[2.0, 1.5, 0.0], [3.0, 1.0, 0.0]], z_ref=0.0)
    np.testing.assert_allclose(p.heights[0], absolute.heights[0])
    np.testing.assert_allclose(p.heights[1], absolute.heights[1] - 2.0)
    # normalized form: clip(h − z, ±0.5) / 0.5
    steep = ramp_x(2.0)
    n = extract_patches(steep, [2.0, 1.5, 0.0], normalize=True)
    raw = extract_patches(steep, [2.0, 1.5, 0.0])
    np.testing.assert_allclose(n.heights, np.clip(raw.heights, -0.5, 0.5) / 0.5)
    assert n.heights.max() == 1.0 and n.heights[0, 0] == -1.0  # 2.0 · (−0.256 m) clipped to −0.5 m
    assert n.heights[1, 0] == pytest.approx(2.0 * (-0.248) / 0.5)  # inside the clip range
    np.testing.assert_allclose(normalize_heights(np.array([-1.0, 0.25, 3.0])), [-1.0, 0.5, 1.0])
    with pytest.raises(InputError):
        extract_patches(hm, [[2.0, 1.5, 0.0]], z_ref=[0.0, 1.0])


def test_numpy_and_torch_agree_float64_and_float32():
    hm = smooth_map()
    rng = np.random.default_rng(1)
    poses = np.column_stack([rng.uniform(0.5, 2.5, 16), rng.uniform(0.5, 1.9, 16), rng.uniform(-np.pi, np.pi, 16)])
    ref = extract_patches(hm, poses)
    mt64 = MapTensor(hm, dtype=torch.float64)
    t64 = extract_patches_torch(mt64, torch.tensor(poses))
    np.testing.assert_allclose(t64.heights.numpy(), ref.heights, atol=1e-12)
    np.testing.assert_array_equal(t64.valid.numpy(), ref.valid)
    np.testing.assert_allclose(t64.z_ref.numpy(), ref.z_ref, atol=1e-12)
    mt32 = MapTensor(hm)
    t32 = extract_patches_torch(mt32, torch.tensor(poses, dtype=torch.float32))
    assert t32.heights.dtype == torch.float32
    np.testing.assert_allclose(t32.heights.numpy(), ref.heights, atol=2e-5)
    # the float32 map converts to float64 on demand (cached) and agrees too
    again = extract_patches_torch(mt32, torch.tensor(poses))
    np.testing.assert_allclose(again.heights.numpy(), ref.heights, atol=1e-12)
    # a single pose drops the batch axis
    one = extract_patches_torch(mt64, torch.tensor(poses[3]))
    np.testing.assert_allclose(one.heights.numpy(), ref.heights[3], atol=1e-12)
    # normalize agrees
    nn = extract_patches_torch(mt64, torch.tensor(poses), normalize=True)
    np.testing.assert_allclose(nn.heights.numpy(), extract_patches(hm, poses, normalize=True).heights, atol=1e-12)


def test_gradcheck_wrt_pose_float64():
    hm = smooth_map()
    mt = MapTensor(hm, dtype=torch.float64)
    spec = PatchSpec(rows=10, cols=6, resolution=0.013, forward_offset=0.15)
    poses = torch.tensor([[1.234, 1.111, 0.37], [2.047, 0.913, -2.21]], dtype=torch.float64, requires_grad=True)

    def f(p):
        return extract_patches_torch(mt, p, spec).heights

    assert torch.autograd.gradcheck(f, (poses,), eps=1e-6, atol=1e-6)

    def g(p):  # absolute heights (z_ref = 0) depend on the pose only through the samples
        return extract_patches_torch(mt, p, spec, z_ref=0.0).heights

    assert torch.autograd.gradcheck(g, (poses,), eps=1e-6, atol=1e-6)


def test_gradient_matches_ramp_slope():
    """On h = 0.5 x with z_ref = 0, ∂patch/∂x = 0.5 everywhere and ∂/∂yaw = 0.5 · ∂X/∂yaw."""
    hm = ramp_x(0.5)
    mt = MapTensor(hm, dtype=torch.float64)
    spec = PatchSpec()
    pose = torch.tensor([2.0, 1.5, 0.3], dtype=torch.float64, requires_grad=True)
    out = extract_patches_torch(mt, pose, spec, z_ref=0.0).heights
    out.sum().backward()
    s = spec.along()[:, None]
    lat = spec.across()[None, :]
    dX_dyaw = -math.sin(0.3) * s - math.cos(0.3) * lat
    np.testing.assert_allclose(pose.grad.numpy(), [0.5 * 4000, 0.0, 0.5 * dX_dyaw.sum()], atol=1e-9)


def test_unknown_and_off_map_cells_masked_without_nan_gradients():
    h = smooth_map().heights.copy()
    h[60:70, 50:60] = np.nan  # an unknown blob right ahead of the robot
    hm = HeightMap(h, RES)
    pose_np = np.array([[1.05, 1.1, 0.0], [0.1, 1.2, math.pi]])  # second looks off the map's x = 0 edge
    ref = extract_patches(hm, pose_np)
    mt = MapTensor(hm, dtype=torch.float64)
    pose = torch.tensor(pose_np, requires_grad=True)
    out = extract_patches_torch(mt, pose, nan_unknown=True)
    np.testing.assert_array_equal(out.valid.numpy(), ref.valid)
    X, Y = patch_points(pose_np)
    expected_valid = ~np.isnan(hm.height_at(X, Y))
    np.testing.assert_array_equal(ref.valid, expected_valid)
    assert (~ref.valid[0]).sum() > 0 and (~ref.valid[1]).sum() > 0
    assert np.isnan(out.heights.detach().numpy()[~ref.valid]).all()
    assert np.isfinite(out.heights.detach().numpy()[ref.valid]).all()
    # values without nan_unknown are finite everywhere
    plain = extract_patches_torch(mt, pose)
    assert torch.isfinite(plain.heights).all()
    assert np.isfinite(ref.heights).all()
    np.testing.assert_allclose(plain.heights.detach().numpy(), ref.heights, atol=1e-12)
    # gradients of a masked loss are finite
    loss = torch.where(out.valid, out.heights, torch.zeros_like(out.heights)).pow(2).sum()
    loss.backward()
    assert torch.isfinite(pose.grad).all() and pose.grad.abs().sum() > 0
    # and so are gradients of the unmasked (filled) values
    pose.grad = None
    plain = extract_patches_torch(mt, pose)
    plain.heights.sum().backward()
    assert torch.isfinite(pose.grad).all()
    # numpy nan_unknown
    assert np.isnan(extract_patches(hm, pose_np, nan_unknown=True).heights[~ref.valid]).all()


def test_validity_on_grid_aligned_samples():
    """Samples exactly on cell centres next to unknown cells: numpy, torch and height_at agree."""
    h = np.zeros((40, 40))
    h[20, 10:30] = np.nan
    hm = HeightMap(h, RES)
    spec = PatchSpec(rows=9, cols=7, resolution=RES, forward_offset=0.0)
    pose = [20 * RES, 20 * RES, 0.0]  # samples on cell centres 16..24 × 17..23
    ref = extract_patches(hm, pose, spec)
    X, Y = patch_points(pose, spec)
    np.testing.assert_array_equal(ref.valid, ~np.isnan(hm.height_at(X, Y)))
    assert (~ref.valid).sum() == 7  # only the unknown row itself
    t = extract_patches_torch(MapTensor(hm, dtype=torch.float64), torch.tensor(pose, dtype=torch.float64), spec)
    np.testing.assert_array_equal(t.valid.numpy(), ref.valid)


def test_nearest_fill_option():
    h = np.zeros((60, 60))
    h[:, 30:] = np.nan  # unknown for y ≥ 0.6 m
    h[:, 29] = 0.2  # the last known column
    hm = HeightMap(h, RES)
    spec = PatchSpec(rows=10, cols=10)
    pose = [0.5, 0.6, math.pi / 2]  # looking +y into the unknown half: samples at y ∈ [0.70, 0.78] m
    near = extract_patches(hm, pose, spec, fill="nearest", z_ref=0.0)
    np.testing.assert_allclose(near.heights, 0.2)  # the nearest known cell's height
    assert not near.valid.any()
    lowest = extract_patches(hm, pose, spec, z_ref=0.0)
    np.testing.assert_allclose(lowest.heights, 0.0)  # default fill: the lowest known height
    mt = MapTensor(hm, dtype=torch.float64, fill="nearest")
    tn = extract_patches_torch(mt, torch.tensor(pose, dtype=torch.float64), spec, z_ref=0.0)
    np.testing.assert_allclose(tn.heights.numpy(), near.heights, atol=1e-12)
    assert not tn.valid.any()


def test_map_tensor_height_at_matches_heightmap():
    hm = smooth_map()
    mt = MapTensor(hm, dtype=torch.float64)
    x = torch.tensor([[0.3, 1.7], [2.9, 0.05]], dtype=torch.float64, requires_grad=True)
    y = torch.tensor([[0.2, 1.3], [2.3, 0.9]], dtype=torch.float64)
    z, valid = mt.height_at(x, y)
    np.testing.assert_allclose(z.detach().numpy(), hm.height_at(x.detach().numpy(), y.numpy()), atol=1e-12)
    assert valid.all()
    z.sum().backward()
    assert torch.isfinite(x.grad).all()


@pytest.mark.parametrize("poses", [np.zeros((2, 2)), np.zeros((2, 3, 1)), [np.nan, 0.0, 0.0]])
def test_bad_poses(poses):
    hm = smooth_map()
    with pytest.raises(InputError):
        extract_patches(hm, poses)
    with pytest.raises(InputError):
        extract_patches_torch(MapTensor(hm), torch.tensor(np.asarray(poses, dtype=np.float32)))


def test_wrong_terrain_type():
    with pytest.raises(InputError):
        extract_patches(np.zeros((3, 3)), [0.0, 0.0, 0.0])
    with pytest.raises(InputError):
        extract_patches_torch(np.zeros((3, 3)), [0.0, 0.0, 0.0])
