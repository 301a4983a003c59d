"""DEM import: a real DEM shipped with matplotlib, .npz round trips, GeoTIFF via tifffile, errors."""

import math
import sys
import zipfile

import numpy as np
import pytest

from safefilter.errors import FileFormatError, TerrainError
from safefilter.terrain import HeightMap
from safefilter.terrain.dem import from_array, load_dem, resample, save_dem

cbook = pytest.importorskip("matplotlib.cbook")

EARTH_M_PER_DEG = 111_320.0


@pytest.fixture(scope="module")
def jacksboro():
    """The Jacksboro fault DEM (3 arc-second cells, elevations in metres) and its cell size in metres."""
    path = cbook.get_sample_data("jacksboro_fault_dem.npz", asfileobj=False)
    with np.load(path, allow_pickle=False) as z:
        elev = z["elevation"]
        lat = math.radians((float(z["ymin"]) + float(z["ymax"])) / 2)
        dx = float(z["dx"]) * EARTH_M_PER_DEG * math.cos(lat)  # east–west cell size [m]
        dy = float(z["dy"]) * EARTH_M_PER_DEG  # north–south [m]
    return path, elev, dx, dy


def _slope_deg(hm: HeightMap) -> np.ndarray:
    return np.degrees(hm.slope())


def test_real_dem_is_not_in_our_npz_format(jacksboro):
    path = jacksboro[0]
    with pytest.raises(FileFormatError, match="missing array 'heights'"):
        load_dem(path)


def test_real_dem_values_are_plausible(jacksboro):
    _, elev, dx, dy = jacksboro
    assert elev.ndim == 2 and elev.dtype.kind == "i"
    assert 200 < elev.min() < elev.max() < 1200  # metres above sea level in the Appalachians
    assert 70 < dx < 80 and 90 < dy < 95  # 3 arc-seconds at 36.6° N


def test_equal_factors_keep_slopes_exactly(jacksboro):
    _, elev, dx, dy = jacksboro
    native = from_array(elev, (dx, dy), layout="raster")  # resampled to square 74.5 m cells
    scale = 0.02 / min(dx, dy)  # → 0.02 m cells, the MuJoCo hfield's
    small = from_array(elev, (dx, dy), layout="raster", horizontal_scale=scale)
    assert small.resolution == pytest.approx(0.02)
    assert small.shape == native.shape
    np.testing.assert_allclose(small.size, np.array(native.size) * scale, rtol=1e-12)
    np.testing.assert_allclose(small.heights, native.heights * scale, rtol=1e-12)
    np.testing.assert_allclose(small.slope(), native.slope(), atol=1e-9)
    # the robot-scale terrain: ≈ 8 m across, relief ≈ 0.23 m, real slopes up to ≈ 36°
    assert 7 < small.size[0] < 9 and 0.2 < np.ptp(small.heights) < 0.26


def test_slopes_survive_resampling(jacksboro):
    """Square-cell resampling and a resample to 0.02 m keep the slope distribution of the raw grid."""
    _, elev, dx, dy = jacksboro
    gx, gy = np.gradient(elev.astype(np.float64), dy, dx)  # rows: y, columns: x
    raw = np.degrees(np.arctan(np.hypot(gx, gy)))
    scale = 0.05 / min(dx, dy)  # 0.05 m cells, then upsampled to 0.02 m
    coarse = from_array(elev, (dx, dy), layout="raster", horizontal_scale=scale)
    fine = from_array(elev, (dx, dy), layout="raster", horizontal_scale=scale, target_resolution=0.02)
    assert fine.resolution == 0.02 and fine.shape[0] > 2 * coarse.shape[0]
    q = [50, 90, 99]
    p_raw, p_coarse, p_fine = (np.percentile(a, q) for a in (raw, _slope_deg(coarse), _slope_deg(fine)))
    np.testing.assert_allclose(p_coarse, p_raw, rtol=0.03)
    np.testing.assert_allclose(p_fine, p_raw, rtol=0.05)
    assert abs(_slope_deg(coarse).max() - raw.max()) < 2.0
    hist_raw = np.histogram(raw, bins=12, range=(0, 36), density=True)[0]
    hist_fine = np.histogram(_slope_deg(fine), bins=12, range=(0, 36), density=True)[0]
    assert np.abs(hist_raw - hist_fine).sum() * 3 < 0.1  # total variation distance (bin width 3°)


def test_vertical_factor_scales_heights_and_tangent_of_slope(jacksboro):
    _, elev, dx, dy = jacksboro
    hs = 1e-4
    same = from_array(elev, (dx, dy), layout="raster", horizontal_scale=hs)
    tall = from_array(elev, (dx, dy), layout="raster", horizontal_scale=hs, vertical_scale=3 * hs)
    np.testing.assert_allclose(tall.heights, 3 * same.heights, rtol=1e-12)
    np.testing.assert_allclose(np.tan(tall.slope()), 3 * np.tan(same.slope()), rtol=1e-9, atol=1e-12)
    # square cells: no resampling, heights are exactly the scaled raster in HeightMap order
    sq = from_array(elev, 90.0, layout="raster", horizontal_scale=1e-3, vertical_scale=2e-3)
    np.testing.assert_allclose(sq.heights, elev[::-1, :].T * 2e-3, rtol=1e-12)
    assert sq.resolution == pytest.approx(0.09)
    shifted = from_array(elev, 90.0, layout="raster", horizontal_scale=1e-3, subtract_min=True)
    assert shifted.heights.min() == 0.0
    np.testing.assert_allclose(shifted.heights, (elev[::-1, :].T - elev.min()) * 1e-3, rtol=1e-12)


def test_raster_layout_orientation():
    raster = np.array([[1.0, 2.0], [3.0, 4.0]])  # row 0 = north (top), columns run east
    hm = from_array(raster, 1.0, layout="raster")
    assert hm.height_at(0.0, 1.0) == 1.0  # west, north
    assert hm.height_at(1.0, 1.0) == 2.0  # east, north
    assert hm.height_at(0.0, 0.0) == 3.0  # west, south
    assert hm.height_at(1.0, 0.0) == 4.0
    xy = from_array(raster, 1.0)  # "xy": first axis is x
    assert xy.height_at(1.0, 0.0) == 3.0


def test_non_square_cells_resampled_exactly_on_a_plane():
    i = np.arange(11)[:, None]
    j = np.arange(7)[None, :]
    h = 0.3 * (i * 0.2) + 0.1 * (j * 0.5)  # a plane with cells 0.2 m (x) × 0.5 m (y)
    hm = from_array(h, (0.2, 0.5))
    assert hm.resolution == 0.2 and hm.shape == (11, 16)
    x = np.arange(11)[:, None] * 0.2
    y = np.arange(16)[None, :] * 0.2
    np.testing.assert_allclose(hm.heights, 0.3 * x + 0.1 * y, atol=1e-12)


def test_nodata_and_nan():
    h = np.arange(20, dtype=np.int16).reshape(4, 5)
    h[1, 2] = -32768
    hm = from_array(h, 1.0, nodata=-32768)
    assert np.isnan(hm.heights[1, 2]) and np.isnan(hm.heights).sum() == 1
    f = np.arange(20, dtype=np.float32).reshape(4, 5)
    f[0, 0] = np.float32(-3.4028235e38)  # the usual float32 sentinel
    assert np.isnan(from_array(f, 1.0, nodata=-3.4028235e38).heights[0, 0])
    # NaN survives scaling and resampling (cells touching it become unknown)
    g = np.zeros((6, 6))
    g[2, 2] = np.nan
    r = from_array(g, 1.0, horizontal_scale=0.1, target_resolution=0.05)
    assert np.isnan(r.heights).any() and np.isfinite(r.heights[:2]).all()


def test_resample_helper():
    hm = HeightMap(np.arange(12.0).reshape(4, 3), 1.0)
    r = resample(hm, 0.5)
    assert r.shape == (7, 5) and r.height_at(1.5, 0.5) == pytest.approx(hm.height_at(1.5, 0.5))
    with pytest.raises(TerrainError):
        resample(np.zeros((3, 3)), 0.5)


def test_npz_round_trip(tmp_path):
    h = np.random.default_rng(0).uniform(0, 1, (30, 20))
    h[3, 4] = np.nan
    hm = HeightMap(h, 0.04, origin=(1.0, -2.0))
    p = save_dem(tmp_path / "bed.npz", hm)
    back = load_dem(p)
    np.testing.assert_array_equal(back.heights, hm.heights)
    assert back.resolution == 0.04 and back.origin == (1.0, -2.0)
    scaled = load_dem(p, horizontal_scale=0.5, target_resolution=0.01)
    assert scaled.resolution == 0.01 and scaled.size == pytest.approx((0.58, 0.38))
    assert scaled.height_at(1.0 + 0.3, -2.0 + 0.2) == pytest.approx(0.5 * hm.height_at(1.6, -1.6))
    np.savez(tmp_path / "nd.npz", heights=np.array([[1.0, -1.0], [2.0, 3.0]]), resolution=0.1, nodata=-1.0)
    assert np.isnan(load_dem(tmp_path / "nd.npz").heights[0, 1])


@pytest.mark.parametrize(
    "arrays, match",
    [
        (dict(resolution=0.1), "missing array 'heights'"),
        (dict(heights=np.zeros((3, 3))), "missing array 'resolution'"),
        (dict(heights=np.zeros(9), resolution=0.1), "2-D"),
        (dict(heights=np.zeros((2, 3, 3)), resolution=0.1), "2-D"),
        (dict(heights=np.zeros((3, 3)), resolution=0.0), "resolution"),
        (dict(heights=np.zeros((3, 3)), resolution=-0.5), "resolution"),
        (dict(heights=np.zeros((3, 3)), resolution=np.nan), "resolution"),
        (dict(heights=np.zeros((3, 3)), resolution=np.ones(3)), "resolution"),
        (dict(heights=np.zeros((3, 3)), resolution=0.1, origin=np.zeros(3)), "origin"),
        (dict(heights=np.array([["a", "b"], ["c", "d"]]), resolution=0.1), "numeric"),
    ],
)
def test_npz_format_errors(tmp_path, arrays, match):
    p = tmp_path / "bad.npz"
    np.savez(p, **arrays)
    with pytest.raises(FileFormatError, match=match):
        load_dem(p)


def test_npz_with_pickled_object_is_refused(tmp_path):
    p = tmp_path / "obj.npz"
    np.savez(p, heights=np.array([{"a": 1}], dtype=object), resolution=0.1)
    with pytest.raises(FileFormatError):
        load_dem(p)


def test_corrupt_missing_and_unknown_files(tmp_path):
    p = tmp_path / "broken.npz"
    p.write_bytes(b"PK\x03\x04 not really a zip")
    with pytest.raises(FileFormatError):
        load_dem(p)
    with zipfile.ZipFile(tmp_path / "empty.npz", "w"):
        pass
    with pytest.raises(FileFormatError, match="missing array"):
        load_dem(tmp_path / "empty.npz")
    with pytest.raises(FileFormatError, match="not found"):
        load_dem(tmp_path / "nope.npz")
    (tmp_path / "x.asc").write_text("1 2 3")
    with pytest.raises(FileFormatError, match="unknown DEM format"):
        load_dem(tmp_path / "x.asc")


# ---------------------------------------------------------------------- GeoTIFF
tifffile = pytest.importorskip("tifffile")


def _write_tif(path, data, *, scale=(0.5, 0.5, 0.0), geokeys=None, nodata=None):
    tags = []
    if scale is not None:
        tags.append((33550, "d", 3, scale, True))
    if geokeys is not None:
        tags.append((34735, "H", len(geokeys), geokeys, True))
    if nodata is not None:
        tags.append((42113, "s", 0, nodata, True))
    tifffile.imwrite(path, data, extratags=tags)


def test_geotiff_round_trip(tmp_path):
    raster = np.arange(12, dtype=np.float32).reshape(3, 4)  # rows north → south, columns west → east
    raster[0, 3] = -9999.0
    p = tmp_path / "dem.tif"
    _write_tif(p, raster, scale=(0.5, 0.25, 0.0), geokeys=(1, 1, 0, 1, 1024, 0, 1, 1), nodata="-9999")
    hm = load_dem(p)
    # non-square (0.5 m × 0.25 m) cells resampled to 0.25 m
    assert hm.resolution == 0.25 and hm.size == pytest.approx((1.5, 0.5))
    assert hm.height_at(0.0, 0.5) == 0.0  # north-west corner = raster[0, 0]
    assert hm.height_at(1.0, 0.0) == 10.0  # south, third column = raster[2, 2]
    assert np.isnan(hm.height_at(1.5, 0.5))  # the nodata cell (north-east)
    scaled = load_dem(p, horizontal_scale=0.1, vertical_scale=0.01)
    assert scaled.resolution == pytest.approx(0.025)
    assert scaled.height_at(0.1, 0.0) == pytest.approx(0.1)


def test_geotiff_units_and_missing_scale(tmp_path):
    data = np.ones((4, 4), dtype=np.int16)
    feet = tmp_path / "feet.tiff"
    _write_tif(feet, data, scale=(10.0, 10.0, 0.0), geokeys=(1, 1, 0, 2, 1024, 0, 1, 1, 3076, 0, 1, 9002))
    assert load_dem(feet).resolution == pytest.approx(3.048)
    degrees = tmp_path / "deg.tif"
    _write_tif(degrees, data, scale=(0.001, 0.001, 0.0), geokeys=(1, 1, 0, 1, 1024, 0, 1, 2))
    with pytest.raises(FileFormatError, match="degrees"):
        load_dem(degrees)
    assert load_dem(degrees, resolution=90.0).resolution == 90.0
    bare = tmp_path / "bare.tif"
    _write_tif(bare, data, scale=None)
    with pytest.raises(FileFormatError, match="resolution="):
        load_dem(bare)
    assert load_dem(bare, resolution=2.0).shape == (4, 4)
    rgb = tmp_path / "rgb.tif"
    tifffile.imwrite(rgb, np.zeros((4, 4, 3), dtype=np.uint8))
    with pytest.raises(FileFormatError, match="one band"):
        load_dem(rgb, resolution=1.0)
    junk = tmp_path / "junk.tif"
    junk.write_bytes(b"not a tiff at all")
    with pytest.raises(FileFormatError):
        load_dem(junk, resolution=1.0)


def test_missing_tifffile_names_the_install(tmp_path, monkeypatch):
    p = tmp_path / "dem.tif"
    _write_tif(p, np.zeros((3, 3), dtype=np.float32))
    monkeypatch.setitem(sys.modules, "tifffile", None)  # makes `import tifffile` fail
    with pytest.raises(TerrainError, match="pip install tifffile"):
        load_dem(p)


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(heights=np.zeros(5), resolution=1.0),
        dict(heights=np.array([["a"]]), resolution=1.0),
        dict(heights=np.array([[0.0, np.inf], [0, 0]]), resolution=1.0),
        dict(heights=np.zeros((3, 3)), resolution=0.0),
        dict(heights=np.zeros((3, 3)), resolution="big"),
        dict(heights=np.zeros((3, 3)), resolution=1.0, horizontal_scale=0.0),
        dict(heights=np.zeros((3, 3)), resolution=1.0, vertical_scale=-1.0),
        dict(heights=np.zeros((3, 3)), resolution=1.0, layout="yx"),
        dict(heights=np.zeros((3, 3)), resolution=1.0, target_resolution=5.0),
    ],
)
def test_from_array_bad_input(kwargs):
    with pytest.raises(TerrainError):
        from_array(**kwargs)
