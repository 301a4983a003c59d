"""Natural terrain families (hills, side slopes, ridges): registry, determinism, ranges, slopes, pads, MuJoCo."""

import math

import numpy as np
import pytest
from scipy import ndimage

import safefilter.terrain as terrain
from safefilter.errors import ConfigError, TerrainError
from safefilter.terrain import HeightMap
from safefilter.terrain.analysis import TraversabilityLimits, analyze
from safefilter.terrain.generate import (
    DIFFICULTIES,
    EVAL_SEEDS,
    GENERATORS,
    NATURAL_FAMILIES,
    TERRAIN_KINDS,
    Testbed,
    TestbedLayout,
    generate,
    seed_split,
    testbed_seeds,
)
from safefilter.terrain.natural import (
    NATURAL_PARAMS,
    SIDE_SLOPE_LAYOUTS,
    HillsParams,
    RidgesParams,
    SideSlopeParams,
    generate_natural,
)

SEEDS = (0, 1, 2, 3, 4)
RES = 0.02
FOOTPRINT_SIGMA = 0.06  # [m], TraversabilityLimits.slope_sigma: how the analysis (and the generators) measure slope


@pytest.fixture(scope="module")
def beds():
    return {(f, s): generate(f, seed=s) for f in NATURAL_FAMILIES for s in SEEDS}


def steepest_deg(hm: HeightMap) -> float:
    """The steepest footprint slope [°]: gradient of the heights smoothed over the robot's footprint."""
    smooth = ndimage.gaussian_filter(hm.heights, FOOTPRINT_SIGMA / hm.resolution, mode="nearest")
    gx, gy = np.gradient(smooth, hm.resolution)
    return math.degrees(math.atan(float(np.hypot(gx, gy).max())))


# ---------------------------------------------------------------------- registry
def test_names_and_registry():
    assert NATURAL_FAMILIES == ("hills", "side_slope", "ridges")
    assert TERRAIN_KINDS == ("low", "medium", "high", "hills", "side_slope", "ridges")
    assert terrain.TERRAIN_KINDS == TERRAIN_KINDS and terrain.NATURAL_FAMILIES == NATURAL_FAMILIES
    assert len(terrain.__all__) == len(set(terrain.__all__))
    assert {"TERRAIN_KINDS", "NATURAL_FAMILIES", "generate_natural"} <= set(terrain.__all__)
    assert tuple(GENERATORS) == TERRAIN_KINDS and all(callable(g) for g in GENERATORS.values())
    assert set(DIFFICULTIES) == {"low", "medium", "high"}  # the rock parameters are untouched
    assert tuple(NATURAL_PARAMS) == NATURAL_FAMILIES
    codes = [p.code for p in DIFFICULTIES.values()] + [p.code for p in NATURAL_PARAMS.values()]
    assert len(set(codes)) == len(codes) == 6


def test_dataset_has_a_code_for_every_terrain_kind():
    from safefilter.data.dataset import DIFFICULTY_NAMES

    assert DIFFICULTY_NAMES == TERRAIN_KINDS
    assert DIFFICULTY_NAMES[:3] == ("low", "medium", "high")  # the old integer codes keep their meaning


def test_generate_hills_through_the_registry():
    tb = generate("hills", seed=3)
    assert isinstance(tb, Testbed) and tb.difficulty == "hills" and tb.seed == 3 and tb.lane is None
    np.testing.assert_array_equal(tb.heightmap.heights, generate_natural("hills", seed=3).heightmap.heights)
    np.testing.assert_array_equal(tb.heightmap.heights, GENERATORS["hills"](seed=3).heightmap.heights)


def test_unknown_names_and_bad_arguments():
    for bad in ("dunes", "Hills", "", None, 3):
        with pytest.raises(ConfigError):
            generate(bad, seed=0)
    with pytest.raises(ConfigError):
        testbed_seeds("dunes", 3)
    with pytest.raises(ConfigError):
        generate_natural("low", seed=0)  # a rock difficulty is not a natural family
    with pytest.raises(ConfigError):
        generate_natural("hills", seed=0, params=RidgesParams())
    with pytest.raises(ConfigError):
        generate("ridges", seed=-1)
    with pytest.raises(ConfigError):
        generate("side_slope", seed=1.5)
    with pytest.raises(ConfigError):
        HillsParams(wavelength=(3.0, 1.0))
    with pytest.raises(ConfigError):
        HillsParams(persistence=(0.0, 0.5))
    with pytest.raises(ConfigError):
        SideSlopeParams(layouts=("bank", "cliff"))
    with pytest.raises(ConfigError):
        SideSlopeParams(cross_slope=(0.5, 0.2))
    with pytest.raises(ConfigError):
        RidgesParams(ridges=(3, 1))


def test_seed_scheme_is_shared_with_the_rocks():
    for f in NATURAL_FAMILIES:
        assert testbed_seeds(f, 3, split="train") == [0, 1, 2]
        assert testbed_seeds(f, 2, split="eval", offset=1) == [EVAL_SEEDS[1], EVAL_SEEDS[2]]
    assert seed_split(testbed_seeds("ridges", 1)[0]) == "eval"


def test_no_draw_passes_impossible_limits():
    impossible = TraversabilityLimits(safe_step=1e-4, hazard_step=1e-4)
    with pytest.raises(TerrainError, match="passed the traversability checks"):
        generate("hills", seed=0, limits=impossible, max_attempts=2)


# ---------------------------------------------------------------------- determinism
@pytest.mark.parametrize("family", NATURAL_FAMILIES)
def test_reproducible_and_seed_dependent(beds, family):
    a = beds[family, 0]
    b = generate(family, seed=0)
    np.testing.assert_array_equal(a.heightmap.heights, b.heightmap.heights)
    assert a.start == b.start and a.goal == b.goal and a.hazards == b.hazards
    others = [beds[family, s].heightmap.heights for s in SEEDS[1:]]
    assert not any(np.array_equal(a.heightmap.heights, h) for h in others)
    # equal seeds in another family are unrelated draws
    assert all(beds[g, 0].start != a.start for g in NATURAL_FAMILIES if g != family)


# ---------------------------------------------------------------------- geometry
@pytest.mark.parametrize("family", NATURAL_FAMILIES)
def test_layout_heights_and_flat_border(beds, family):
    lay = TestbedLayout()
    border = int(round(lay.border / RES))
    for s in SEEDS:
        tb = beds[family, s]
        hm = tb.heightmap
        assert hm.resolution == RES and hm.shape == (251, 156) and hm.origin == (0.0, 0.0)
        assert hm.size == pytest.approx((5.0, 3.1))
        h = hm.heights
        assert np.isfinite(h).all()
        assert h.min() >= -0.3 and h.max() <= 0.6  # within the MuJoCo-friendly range
        assert np.ptp(h) > 0.05  # it is not flat
        for edge in (h[:border], h[-border:], h[:, :border], h[:, -border:]):
            np.testing.assert_array_equal(edge, 0.0)  # the floor band at z = 0, as on the rock beds


@pytest.mark.parametrize("family", NATURAL_FAMILIES)
def test_start_and_goal_on_flat_pads_with_a_route(beds, family):
    for s in SEEDS:
        tb = beds[family, s]
        an = analyze(tb.heightmap)
        assert tb.start[0] == pytest.approx(0.45) and tb.goal[0] == pytest.approx(4.55)
        assert tb.start[2] == pytest.approx(math.atan2(tb.goal[1] - tb.start[1], tb.goal[0] - tb.start[0]))
        for x, y in (tb.start[:2], tb.goal):
            assert tb.heightmap.contains(x, y)
            i, j = an.cell_of(x, y)
            assert an.free[i, j]
            assert an.slope[i, j] < math.radians(5) and an.step[i, j] < 0.01
            r = np.linspace(-0.26, 0.26, 14)
            assert np.ptp(tb.heightmap.height_at(x + r[:, None], y + r[None, :])) < 0.03
        assert an.connected(tb.start[:2], tb.goal)


# ---------------------------------------------------------------------- family character
def test_side_slope_steepest_cross_slope_is_drawn_in_10_to_40_degrees(beds):
    steep = [steepest_deg(beds["side_slope", s].heightmap) for s in SEEDS]
    assert all(10.0 - 1e-6 <= v <= 40.0 + 1e-6 for v in steep), steep
    assert np.ptp(steep) > 5.0 and len({round(v, 1) for v in steep}) == len(SEEDS)
    for s in SEEDS:  # the steepest spot is recorded as a hazard for aimed drives
        tb = beds["side_slope", s]
        assert tb.hazards and {hz.kind for hz in tb.hazards} == {"mound"}
        an = analyze(tb.heightmap)
        i, j = np.unravel_index(int(np.argmax(an.slope)), an.slope.shape)
        assert min(math.hypot(hz.x - i * RES, hz.y - j * RES) for hz in tb.hazards) < 0.5


@pytest.mark.parametrize("layout", SIDE_SLOPE_LAYOUTS)
def test_each_side_slope_layout_hits_its_cross_slope(layout):
    theta = math.radians(30.0)
    tb = generate_natural("side_slope", seed=1, params=SideSlopeParams(cross_slope=(theta, theta), layouts=(layout,)))
    assert steepest_deg(tb.heightmap) == pytest.approx(30.0, abs=1e-6)
    h = tb.heightmap.heights
    if layout == "valley":  # a trench along the route
        assert h.min() < -0.1 and h.max() < 0.05
    else:  # a raised bank
        assert h.max() > 0.1 and h.min() > -0.05


def test_hills_have_several_roughness_scales(beds):
    inner = (slice(20, -20), slice(20, -20))
    hp, share = [], []
    for s in SEEDS:
        h = beds["hills", s].heightmap.heights
        high = (h - ndimage.gaussian_filter(h, 0.25 / RES))[inner]  # wavelengths below ≈ 1.5 m
        hp.append(float(high.std()))
        share.append(float(high.std() / h[inner].std()))
    assert max(hp) / min(hp) > 1.5, hp  # the rough part's size differs across seeds
    assert max(share) - min(share) > 0.1, share  # and so does its share of the relief
    steep = [steepest_deg(beds["hills", s].heightmap) for s in SEEDS]
    assert all(5.0 < v <= 38.0 + 1e-6 for v in steep), steep  # the drawn cap holds


def test_ridges_have_crests_and_gullies(beds):
    kinds = set()
    for s in SEEDS:
        tb = beds["ridges", s]
        h = tb.heightmap.heights
        for hz in tb.hazards:
            kinds.add(hz.kind)
            r = np.linspace(-hz.size, hz.size, 15)
            z = tb.heightmap.height_at(hz.x + r[:, None], hz.y + r[None, :])
            at = float(tb.heightmap.height_at(hz.x, hz.y))
            if hz.kind == "mound":  # a crest: above the ground around it
                assert hz.height > 0 and at - z.min() > 0.02
            else:  # a gully: below it
                assert hz.kind == "gap" and hz.height < 0 and z.max() - at > 0.02
        assert steepest_deg(tb.heightmap) <= 45.0 + 1e-6
        assert np.ptp(h) > 0.1
    assert kinds == {"mound", "gap"}


@pytest.mark.parametrize("family", NATURAL_FAMILIES)
def test_hazards_are_aimable_by_the_hazard_driver(beds, family):
    from safefilter.data.drivers import DriverConfig, make_driver

    for s in SEEDS[:3]:
        tb = beds[family, s]
        assert tb.hazards and {hz.kind for hz in tb.hazards} <= {"mound", "gap"}
        assert all(tb.heightmap.contains(hz.x, hz.y) and hz.size > 0 for hz in tb.hazards)
        driver = make_driver("hazard", tb, np.random.default_rng(s), DriverConfig(), 0.1)
        x, y, _ = driver.start_pose()
        assert driver.aim is not None and tb.heightmap.contains(x, y)


def test_custom_layout_resolution():
    tb = generate("ridges", seed=2, layout=TestbedLayout(resolution=0.04))
    assert tb.heightmap.resolution == 0.04 and tb.heightmap.shape == (126, 79)


# ---------------------------------------------------------------------- physics
@pytest.mark.parametrize("family", NATURAL_FAMILIES)
def test_loads_in_mujoco_and_drives(beds, family):
    pytest.importorskip("mujoco")
    from safefilter.sim.env import TerrainEnv

    tb = beds[family, 0]
    env = TerrainEnv(heightmap=tb.heightmap)
    obs, _ = env.reset(options={"start": tb.start, "goal": tb.goal})
    x0 = float(obs["state"][0])
    for _ in range(20):
        obs, _, terminated, truncated, _ = env.step([0.5, 0.0])
        assert np.isfinite(obs["state"]).all()
        if terminated or truncated:
            break
    assert float(obs["state"][0]) > x0 + 0.3  # it drove forward, towards the goal
