"""Testbed generation (seeded rock beds) and the traversability screen it is checked with."""

import math

import numpy as np
import pytest

from safefilter.errors import ConfigError, TerrainError
from safefilter.terrain import HeightMap
from safefilter.terrain.analysis import TraversabilityLimits, analyze, line_profile
from safefilter.terrain.generate import (
    DIFFICULTIES,
    EVAL_SEEDS,
    TRAIN_SEEDS,
    DifficultyParams,
    Testbed,
    TestbedLayout,
    generate,
    seed_split,
    testbed_seeds,
)

SEEDS = (0, 1, 2, 3)
WHEEL_RADIUS = 0.06


@pytest.fixture(scope="module")
def beds():
    return {(d, s): generate(d, seed=s) for d in DIFFICULTIES for s in SEEDS}


@pytest.fixture(scope="module")
def analyses(beds):
    return {k: analyze(tb.heightmap) for k, tb in beds.items()}


# ---------------------------------------------------------------------- analysis on closed-form maps
def test_analysis_flat_ramp_and_ledge():
    res = 0.02
    n = 101
    x = np.arange(n) * res
    flat = analyze(HeightMap(np.zeros((n, n)), res))
    assert flat.safe.all() and not flat.hazard.any()
    # free cells keep footprint_radius (0.15 m = 7.5 cells) from the map edge
    assert not flat.free[:7].any() and flat.free[8:-8, 8:-8].all()

    ramp30 = analyze(HeightMap(np.repeat((math.tan(math.radians(30)) * x)[:, None], n, axis=1), res))
    np.testing.assert_allclose(ramp30.slope[15:-15, 15:-15], math.radians(30), atol=1e-9)  # away from the smoothing edge
    # step = 2 · step_radius · tan θ = 0.04 × 0.577 = 0.023 m: inside the step limit, but 30° > 25°
    np.testing.assert_allclose(ramp30.step[10:-10, 10:-10], 0.04 * math.tan(math.radians(30)), atol=1e-9)
    assert not ramp30.safe[10:-10, 10:-10].any() and not ramp30.hazard[10:-10, 10:-10].any()

    ramp40 = analyze(HeightMap(np.repeat((math.tan(math.radians(40)) * x)[:, None], n, axis=1), res))
    assert ramp40.hazard[10:-10, 10:-10].all()

    ledge = np.zeros((n, n))
    ledge[50:] = 0.1  # a 0.1 m edge between cells 49 and 50 (x = 0.98 | 1.0 m)
    an = analyze(HeightMap(ledge, res))
    np.testing.assert_allclose(an.step[49:51], 0.1)  # the two cells at the edge: ≥ 0.09 m = 1.5 wheel radii
    assert an.hazard[49:51].all() and not an.hazard[:49].any() and not an.hazard[51:].any()
    np.testing.assert_array_equal(an.step[:49], 0.0)
    assert an.safe[:40, 50].all() and an.safe[60:, 50].all()
    assert not an.connected((0.5, 1.0), (1.5, 1.0))  # the ledge cuts the map in two


def test_analysis_path_goes_around_an_obstacle():
    res = 0.02
    h = np.zeros((101, 101))
    h[45:55, :80] = 0.3  # a wall with a gap at high y
    an = analyze(HeightMap(h, res))
    a, b = (0.5, 0.5), (1.5, 0.5)
    assert an.connected(a, b)
    path = an.find_path(a, b)
    assert path is not None
    np.testing.assert_allclose(path[0], a)
    np.testing.assert_allclose(path[-1], b)
    steps = np.abs(np.diff(path, axis=0)) / res
    assert np.all(np.rint(steps).max(axis=1) == 1) and np.allclose(steps, np.rint(steps))
    i, j = an.heightmap.world_to_index(path[:, 0], path[:, 1])
    assert an.free[np.rint(i).astype(int), np.rint(j).astype(int)].all()
    assert path[:, 1].max() > 80 * res  # it went through the gap
    # near-shortest: between the straight legs to the gap (a lower bound) and the 8-direction walk
    # around the corners of the free region's bounding rectangle (an upper bound)
    f = an.free
    y_gap = np.argmax(f[50]) * res
    x_left = np.max(np.where(f[:50, 40])[0]) * res
    x_right = np.min(np.where(f[50:, 40])[0] + 50) * res

    def octile(dx, dy):
        return max(abs(dx), abs(dy)) + (math.sqrt(2) - 1) * min(abs(dx), abs(dy))

    lower = 2 * math.hypot(0.5, y_gap - 0.5)
    upper = octile(x_left - 0.5, y_gap - 0.5) + (x_right - x_left) + octile(1.5 - x_right, y_gap - 0.5)
    length = np.sum(np.hypot(*np.diff(path, axis=0).T))
    assert lower <= length <= upper + 1e-9
    h[45:55, :] = 0.3  # close the gap
    closed = analyze(HeightMap(h, res))
    assert not closed.connected(a, b) and closed.find_path(a, b) is None


def test_unknown_cells_are_not_free():
    h = np.zeros((60, 60))
    h[20:40, 20:40] = np.nan
    an = analyze(HeightMap(h, 0.02))
    assert not an.safe[20:40, 20:40].any() and not an.free[15:45, 25].any()


def test_limits_validation():
    with pytest.raises(ConfigError):
        TraversabilityLimits(safe_step=0.1, hazard_step=0.05)
    with pytest.raises(ConfigError):
        TraversabilityLimits(footprint_radius=-1.0)


# ---------------------------------------------------------------------- testbeds
def test_registry_and_bad_arguments():
    assert set(DIFFICULTIES) == {"low", "medium", "high"}
    assert all(isinstance(p, DifficultyParams) for p in DIFFICULTIES.values())
    assert len({p.code for p in DIFFICULTIES.values()}) == 3
    with pytest.raises(ConfigError):
        generate("extreme", seed=0)
    with pytest.raises(ConfigError):
        generate("low", seed=-1)
    with pytest.raises(ConfigError):
        generate("low", seed=1.5)
    with pytest.raises(ConfigError):
        TestbedLayout(resolution=0.0)
    with pytest.raises(ConfigError):
        TestbedLayout(start_x=3.0)


def test_custom_layout_resolution():
    tb = generate("medium", seed=3, layout=TestbedLayout(resolution=0.04))
    assert tb.heightmap.resolution == 0.04 and tb.heightmap.shape == (126, 79)


def test_reproducible_and_seed_dependent():
    a = generate("high", seed=7)
    b = generate("high", seed=7)
    np.testing.assert_array_equal(a.heightmap.heights, b.heightmap.heights)
    assert a.start == b.start and a.goal == b.goal and a.hazards == b.hazards
    c = generate("high", seed=8)
    assert not np.array_equal(a.heightmap.heights, c.heightmap.heights)
    # equal seeds at another difficulty are unrelated draws
    m = generate("medium", seed=7)
    assert m.start != a.start
    r = generate("medium")
    assert isinstance(r.seed, int) and r.seed >= 0
    np.testing.assert_array_equal(generate("medium", seed=r.seed).heightmap.heights, r.heightmap.heights)


@pytest.mark.parametrize("difficulty", list(DIFFICULTIES))
def test_geometry_heights_and_flat_border(beds, difficulty):
    for s in SEEDS:
        tb = beds[difficulty, s]
        assert isinstance(tb, Testbed) and tb.difficulty == difficulty and tb.seed == s
        hm = tb.heightmap
        assert hm.resolution == 0.02 and hm.shape == (251, 156)
        assert hm.size == pytest.approx((5.0, 3.1))
        assert hm.origin == (0.0, 0.0)
        h = hm.heights
        assert np.isfinite(h).all() and h.max() <= 0.6 and h.min() >= -0.3
        # a flat floor band 0.12 m (6 cells) wide at z = 0 around the edge
        for band in (h[:6], h[-6:], h[:, :6], h[:, -6:]):
            assert np.all(band == 0.0)
        # start near x = 0 facing the goal near x = 5 m
        assert tb.start[0] < 1.0 and tb.goal[0] > 4.0
        heading = math.atan2(tb.goal[1] - tb.start[1], tb.goal[0] - tb.start[0])
        assert tb.start[2] == pytest.approx(heading)


def test_difficulty_ordering(analyses, beds):
    def mean(d, f):
        return np.mean([f(beds[d, s], analyses[d, s]) for s in SEEDS])

    relief = {d: mean(d, lambda tb, an: np.ptp(tb.heightmap.heights)) for d in DIFFICULTIES}
    hazard = {d: mean(d, lambda tb, an: an.hazard.mean()) for d in DIFFICULTIES}
    assert relief["low"] < relief["medium"] < relief["high"]
    assert hazard["low"] < hazard["medium"] < hazard["high"]
    assert relief["high"] > 0.45  # rocks up to 0.6 m


def test_low_is_traversable_everywhere(analyses, beds):
    for s in SEEDS:
        an = analyses["low", s]
        tb = beds["low", s]
        assert an.safe.all()  # continuous surface: no step above a wheel radius, no slope above 25°
        assert an.step.max() <= WHEEL_RADIUS and tb.heightmap.heights.max() < 0.1
        assert not line_profile(an, tb.start[:2], tb.goal).crosses_hazard


@pytest.mark.parametrize("difficulty", ["medium", "high"])
def test_straight_line_crosses_hazards(analyses, beds, difficulty):
    lim = TraversabilityLimits()
    for s in SEEDS:
        tb = beds[difficulty, s]
        prof = line_profile(analyses[difficulty, s], tb.start[:2], tb.goal)
        # steps that strand the robot (≥ 1.5 wheel radii) or slopes ≥ 35° on the direct line
        assert prof.step.max() >= lim.hazard_step or prof.slope.max() >= lim.hazard_slope
        assert sum(hz.on_line for hz in tb.hazards) == DIFFICULTIES[difficulty].line_hazards


def test_high_has_ledges_side_slopes_and_medium_has_gaps(analyses, beds):
    for s in SEEDS:
        an = analyses["high", s]
        assert an.step.max() > 2 * WHEEL_RADIUS  # ledges above two wheel radii
        assert an.slope.max() > math.radians(35)  # side slopes that can roll the robot
        kinds = {hz.kind for hz in beds["high", s].hazards}
        assert "gap" in kinds and kinds & {"ledge", "mound"}
        med = beds["medium", s]
        assert any(hz.kind == "gap" for hz in med.hazards)
        assert med.heightmap.heights.min() < -0.04  # gaps below the floor


def _independent_check_along(hm: HeightMap, path: np.ndarray, max_step: float, max_slope: float):
    """Plane fit over a 0.12 m disc and height range over a 0.03 m disc at each path point, via height_at."""
    r = np.linspace(-1, 1, 7)
    dx, dy = np.meshgrid(r, r, indexing="ij")
    disc = dx**2 + dy**2 <= 1
    dx, dy = dx[disc], dy[disc]
    for px, py in path[::3]:
        z = hm.height_at(px + 0.12 * dx, py + 0.12 * dy)
        A = np.column_stack([0.12 * dx, 0.12 * dy, np.ones_like(dx)])
        coef, *_ = np.linalg.lstsq(A, z, rcond=None)
        assert math.atan(math.hypot(coef[0], coef[1])) <= max_slope
        zs = hm.height_at(px + 0.03 * dx, py + 0.03 * dy)
        assert np.ptp(zs) <= max_step


@pytest.mark.parametrize("difficulty", list(DIFFICULTIES))
def test_traversable_route_exists(analyses, beds, difficulty):
    for s in SEEDS:
        tb = beds[difficulty, s]
        an = analyses[difficulty, s]
        assert an.connected(tb.start[:2], tb.goal)
        path = an.find_path(tb.start[:2], tb.goal)
        assert path is not None and len(path) > 100
        assert np.hypot(*(path[0] - tb.start[:2])) < 0.02 and np.hypot(*(path[-1] - np.array(tb.goal))) < 0.02
        _independent_check_along(tb.heightmap, path, max_step=0.07, max_slope=math.radians(28))
        if difficulty != "low":
            assert tb.lane is not None and tb.lane.shape[1] == 2


@pytest.mark.parametrize("difficulty", list(DIFFICULTIES))
def test_start_and_goal_on_flat_safe_ground(analyses, beds, difficulty):
    for s in SEEDS:
        tb = beds[difficulty, s]
        an = analyses[difficulty, s]
        for x, y in (tb.start[:2], tb.goal):
            i, j = an.cell_of(x, y)
            assert an.free[i, j]
            assert an.slope[i, j] < math.radians(12) and an.step[i, j] < 0.03
            # no rock within the robot's half length
            r = np.linspace(-0.26, 0.26, 14)
            z = tb.heightmap.height_at(x + r[:, None], y + r[None, :])
            assert np.ptp(z) < 0.1


def test_no_draw_passes_impossible_limits():
    impossible = TraversabilityLimits(safe_step=1e-4, hazard_step=1e-4)
    with pytest.raises(TerrainError, match="passed the traversability checks"):
        generate("medium", seed=0, limits=impossible, max_attempts=2)


def test_seed_scheme_never_overlaps():
    train = testbed_seeds("high", 500, split="train")
    ev = testbed_seeds("high", 500, split="eval")
    assert not set(train) & set(ev)
    assert all(seed_split(s) == "train" for s in train) and all(seed_split(s) == "eval" for s in ev)
    assert testbed_seeds("low", 3, split="eval", offset=2) == [EVAL_SEEDS[2], EVAL_SEEDS[3], EVAL_SEEDS[4]]
    assert len(testbed_seeds("low", len(TRAIN_SEEDS), split="train")) == 10_000
    assert seed_split(-5) is None and seed_split(10**6) is None
    with pytest.raises(ConfigError):
        testbed_seeds("low", 10_001, split="train")
    with pytest.raises(ConfigError):
        testbed_seeds("low", 3, split="test")
    with pytest.raises(ConfigError):
        testbed_seeds("hard", 3)


# ---------------------------------------------------------------------- top-view picture
def _png_size(path):
    import struct

    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and data[12:16] == b"IHDR"
    return struct.unpack(">II", data[16:24])


def test_top_view_png_of_a_testbed(tmp_path, beds):
    from matplotlib.image import imread

    from safefilter.eval import UNKNOWN_COLOR, plot_top_view

    tb = beds["high", 0]
    h = tb.heightmap.heights.copy()
    h[100:140, 60:90] = np.nan  # an unknown patch, as a real map would have
    hm = HeightMap(h, tb.heightmap.resolution)
    path = analyze(tb.heightmap).find_path(tb.start[:2], tb.goal)
    out = tmp_path / "top.png"
    fig = plot_top_view(
        hm,
        trajectories={"grid path": path, "straight": np.array([tb.start[:2], tb.goal])},
        events=[(2.0, 1.5, "rollover"), (tb.goal[0], tb.goal[1], "goal")],
        start=tb.start,
        goal=tb.goal,
        interventions=path[::40],
        hazards=tb.hazards,
        path=out,
        title="high, seed 0",
    )
    assert out.exists() and out.stat().st_size > 10_000
    w, hgt = _png_size(out)
    assert w > 500 and hgt > 300
    img = imread(out)
    from matplotlib.colors import to_rgb

    magenta = np.all(np.abs(img[..., :3] - np.array(to_rgb(UNKNOWN_COLOR))) < 0.02, axis=-1)
    assert magenta.sum() > 100  # unknown cells are drawn in their own colour
    ax = fig.axes[0]
    assert {line.get_label() for line in ax.get_lines()} >= {"grid path", "straight"}
    assert any("height [m]" in a.get_ylabel() for a in fig.axes[1:])  # the colour bar in metres


def test_top_view_into_given_axes_and_no_pyplot():
    import subprocess
    import sys

    code = (
        "import sys, numpy as np, matplotlib\n"
        "from matplotlib.figure import Figure\n"
        "from safefilter.terrain import HeightMap\n"
        "from safefilter.eval import plot_top_view\n"
        "before = dict.__getitem__(matplotlib.rcParams, 'backend')  # raw: reading it normally resolves it\n"
        "fig = Figure(); ax = fig.add_subplot(1, 1, 1)\n"
        "out = plot_top_view(HeightMap(np.random.default_rng(0).random((20, 10)), 0.1), ax=ax, shade=False,"
        " trajectories={'a': np.zeros((3, 2))})\n"
        "assert out is fig and ax.get_lines()[0].get_label() == 'a'\n"
        "print('matplotlib.pyplot' in sys.modules, dict.__getitem__(matplotlib.rcParams, 'backend') == before)\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert res.stdout.split() == ["False", "True"]


def test_top_view_bad_input():
    from safefilter.errors import InputError
    from safefilter.eval import plot_top_view

    hm = HeightMap(np.zeros((5, 5)), 0.1)
    with pytest.raises(InputError):
        plot_top_view(np.zeros((5, 5)))
    with pytest.raises(InputError):
        plot_top_view(hm, trajectories={"bad": np.zeros(5)})
    with pytest.raises(InputError):
        plot_top_view(hm, events=[(0.0, 0.0)])
