"""HeightMap: axis convention, bilinear lookup, slope, filling, resampling, immutability."""

import math

import numpy as np
import pytest

from safefilter.errors import TerrainError
from safefilter.terrain import HeightMap


def plane_map(a=0.2, b=-0.1, c=0.05, shape=(41, 31), res=0.05, origin=(-1.0, 0.5)):
    i = np.arange(shape[0])[:, None]
    j = np.arange(shape[1])[None, :]
    x = origin[0] + i * res
    y = origin[1] + j * res
    return HeightMap(a * x + b * y + c + 0 * (x + y), res, origin)


def test_axis_convention_first_axis_is_x():
    h = np.zeros((5, 3))
    h[4, 0] = 1.0  # x = origin_x + 4 res, y = origin_y
    hm = HeightMap(h, 0.5, origin=(10.0, 20.0))
    assert hm.height_at(12.0, 20.0) == 1.0
    assert hm.height_at(10.0, 21.0) == 0.0
    assert hm.extent == (10.0, 12.0, 20.0, 21.0)
    assert hm.size == (2.0, 1.0)


def test_bilinear_exact_on_plane_and_nan_off_map():
    hm = plane_map()
    rng = np.random.default_rng(0)
    x = rng.uniform(-1.0, 1.0, 200)
    y = rng.uniform(0.5, 2.0, 200)
    np.testing.assert_allclose(hm.height_at(x, y), 0.2 * x - 0.1 * y + 0.05, atol=1e-12)
    assert np.isnan(hm.height_at(-1.01, 1.0))
    assert np.isnan(hm.height_at(0.0, 2.01))
    # batched shapes broadcast
    assert hm.height_at(x.reshape(10, 20), 1.0).shape == (10, 20)


def test_unknown_cells_give_nan_lookups():
    h = np.zeros((4, 4))
    h[1, 1] = np.nan
    hm = HeightMap(h, 1.0)
    assert np.isnan(hm.height_at(1.5, 1.5))
    assert hm.height_at(2.5, 2.5) == 0.0
    assert not hm.known[1, 1] and hm.known.sum() == 15


def test_unknown_neighbour_matters_only_with_nonzero_weight():
    h = np.zeros((4, 4))
    h[2, 1] = np.nan
    hm = HeightMap(h, 1.0)
    assert hm.height_at(1.0, 1.0) == 0.0  # exactly on a known cell centre next to the unknown one
    assert np.isnan(hm.height_at(1.0 + 1e-9, 1.0))  # any weight on the unknown cell
    assert hm.height_at(1.0, 1.5) == 0.0  # between two known cells along y, on the x grid line
    assert np.isnan(hm.height_at(2.0, 1.0))


def test_immutable():
    src = np.zeros((3, 3))
    hm = HeightMap(src, 0.1)
    src[0, 0] = 5.0  # the map copied its input
    assert hm.heights[0, 0] == 0.0
    with pytest.raises(ValueError):
        hm.heights[0, 0] = 1.0
    with pytest.raises(Exception):
        hm.resolution = 2.0
    with pytest.raises(ValueError):
        hm.known[0, 0] = False
    gx, _ = hm.gradient()
    with pytest.raises(ValueError):
        gx[0, 0] = 1.0


def test_slope_of_plane_closed_form():
    hm = plane_map(a=0.3, b=0.4)
    expected = math.atan(0.5)
    np.testing.assert_allclose(hm.slope(), expected, atol=1e-12)
    gx, gy = hm.gradient()
    np.testing.assert_allclose(gx, 0.3, atol=1e-12)
    np.testing.assert_allclose(gy, 0.4, atol=1e-12)
    np.testing.assert_allclose(hm.slope_at([-0.5, 0.3], [1.0, 1.7]), expected, atol=1e-12)
    assert np.isnan(hm.slope_at(5.0, 1.0))


def test_slope_at_of_45_degree_ramp():
    x = np.arange(30) * 0.02
    hm = HeightMap(np.repeat(x[:, None], 20, axis=1), 0.02)
    np.testing.assert_allclose(hm.slope_at(0.3, 0.2), math.pi / 4, atol=1e-12)


def test_filled_variants():
    h = np.array([[0.0, 1.0, 2.0], [np.nan, 5.0, np.nan], [3.0, np.nan, 4.0]])
    hm = HeightMap(h, 1.0)
    f = hm.filled()
    assert f[1, 0] == 0.0 and f[1, 2] == 0.0 and f[2, 1] == 0.0
    np.testing.assert_array_equal(hm.filled("min"), f)
    assert hm.filled(-1.0)[1, 0] == -1.0
    n = hm.filled("nearest")
    assert n[1, 1] == 5.0 and not np.isnan(n).any()
    # nearest: each filled cell takes a value of a cell at distance 1
    assert n[1, 0] in (0.0, 5.0, 3.0) and n[2, 1] in (3.0, 5.0, 4.0)
    assert np.isnan(hm.heights[1, 0])  # original untouched
    v = hm.filled_view()
    assert v is hm.filled_view() and not v.flags.writeable
    with pytest.raises(TerrainError):
        hm.filled("median")
    empty = HeightMap(np.full((2, 2), np.nan), 1.0)
    assert np.all(empty.filled() == 0.0)


def test_resampled_plane_is_exact():
    hm = plane_map(res=0.05, shape=(41, 31))  # 2.0 × 1.5 m
    fine = hm.resampled(0.02)
    assert fine.shape == (101, 76)
    assert fine.origin == hm.origin
    i = np.arange(fine.shape[0])[:, None]
    j = np.arange(fine.shape[1])[None, :]
    x = hm.origin[0] + i * 0.02
    y = hm.origin[1] + j * 0.02
    np.testing.assert_allclose(fine.heights, 0.2 * x - 0.1 * y + 0.05, atol=1e-12)
    coarse = hm.resampled(0.1)
    assert coarse.shape == (21, 16)
    with pytest.raises(TerrainError):
        hm.resampled(0.0)
    with pytest.raises(TerrainError):
        hm.resampled(10.0)


@pytest.mark.parametrize(
    "heights, res, origin",
    [
        (np.zeros(5), 0.1, (0, 0)),
        (np.zeros((1, 5)), 0.1, (0, 0)),
        (np.array([[0.0, np.inf], [0.0, 0.0]]), 0.1, (0, 0)),
        (np.zeros((3, 3)), 0.0, (0, 0)),
        (np.zeros((3, 3)), float("nan"), (0, 0)),
        (np.zeros((3, 3)), 0.1, (0, 0, 0)),
        (np.zeros((3, 3)), 0.1, (np.nan, 0)),
    ],
)
def test_bad_input_raises_terrain_error(heights, res, origin):
    with pytest.raises(TerrainError):
        HeightMap(heights, res, origin)
