"""The MuJoCo world: heightfield layout, in-place terrain updates, the robot model, Ackermann mapping."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("mujoco")

from safefilter.errors import ConfigError, InputError, TerrainError  # noqa: E402
from safefilter.robot import V4W  # noqa: E402
from safefilter.sim.ackermann import ackermann_targets  # noqa: E402
from safefilter.sim.model import CrawlerParams  # noqa: E402
from safefilter.sim.world import STATE_FIELDS, World  # noqa: E402
from safefilter.terrain import HeightMap  # noqa: E402


def triangle_height(hm: HeightMap, x, y) -> np.ndarray:
    """Height of MuJoCo's triangulation of the grid: each cell split along its (i, j)→(i+1, j+1) diagonal."""
    i, j = hm.world_to_index(x, y)
    i0 = np.minimum(np.floor(i).astype(int), hm.shape[0] - 2)
    j0 = np.minimum(np.floor(j).astype(int), hm.shape[1] - 2)
    fi, fj = i - i0, j - j0
    H = hm.heights
    h00, h10, h01, h11 = H[i0, j0], H[i0 + 1, j0], H[i0, j0 + 1], H[i0 + 1, j0 + 1]
    return np.where(
        fi >= fj,
        h00 + fi * (h10 - h00) + fj * (h11 - h10),
        h00 + fj * (h01 - h00) + fi * (h11 - h01),
    )


@pytest.fixture(scope="module")
def rough():
    rng = np.random.default_rng(7)
    return HeightMap(rng.uniform(0.0, 0.4, size=(40, 70)), 0.02, origin=(-0.3, 1.2))


@pytest.fixture(scope="module")
def world(rough):
    return World(rough)


def mj_heights(world, x, y):
    return np.array([world.mujoco_height_at(a, b) for a, b in zip(np.ravel(x), np.ravel(y))])


# ---------------------------------------------------------------------------- heightfield
def test_mujoco_height_equals_heightmap_at_cell_centres(world, rough):
    rng = np.random.default_rng(0)
    i = rng.integers(0, rough.shape[0], 200)
    j = rng.integers(0, rough.shape[1], 200)
    x = rough.origin[0] + i * rough.resolution
    y = rough.origin[1] + j * rough.resolution
    # x runs along the HeightMap's first axis, y along its second: a transposed hfield would fail here
    np.testing.assert_allclose(mj_heights(world, x, y), rough.heights[i, j], atol=1e-6)


def test_mujoco_height_inside_cells_is_the_triangulated_grid(world, rough):
    rng = np.random.default_rng(1)
    x0, x1, y0, y1 = rough.extent
    x = rng.uniform(x0, x1, 300)
    y = rng.uniform(y0, y1, 300)
    z = mj_heights(world, x, y)
    np.testing.assert_allclose(z, triangle_height(rough, x, y), atol=1e-6)
    # and within the documented bound of the bilinear HeightMap lookup
    i, j = rough.world_to_index(x, y)
    i0, j0 = np.floor(i).astype(int), np.floor(j).astype(int)
    H = rough.heights
    bound = np.abs(H[i0, j0] + H[i0 + 1, j0 + 1] - H[i0 + 1, j0] - H[i0, j0 + 1]) / 4
    assert np.all(np.abs(z - rough.height_at(x, y)) <= bound + 1e-6)


def test_planar_ramp_matches_height_at_everywhere():
    res = 0.02
    i = np.arange(60)[:, None]
    j = np.arange(45)[None, :]
    hm = HeightMap(0.3 * i * res - 0.2 * j * res + 0.1, res, origin=(2.0, -1.0))
    w = World(hm)
    rng = np.random.default_rng(2)
    x = rng.uniform(hm.extent[0], hm.extent[1], 100)
    y = rng.uniform(hm.extent[2], hm.extent[3], 100)
    np.testing.assert_allclose(mj_heights(w, x, y), hm.height_at(x, y), atol=1e-6)


def test_border_repeats_the_edge_heights(world, rough):
    x0, x1, y0, y1 = rough.extent
    # 0.3 m beyond each edge, the padded hfield continues the edge value
    assert world.mujoco_height_at(x0 - 0.3, y0 + 0.1) == pytest.approx(float(rough.height_at(x0, y0 + 0.1)), abs=1e-6)
    assert world.mujoco_height_at(x1 + 0.3, y1 + 0.3) == pytest.approx(float(rough.heights[-1, -1]), abs=1e-6)


def test_new_terrain_of_the_same_shape_is_written_in_place():
    rng = np.random.default_rng(3)
    a = HeightMap(rng.uniform(0.0, 0.3, (30, 40)), 0.02)
    b = HeightMap(rng.uniform(-2.0, -1.6, (30, 40)), 0.02, origin=(4.0, -3.0))
    w = World(a)
    model = w.model
    assert w.set_terrain(b) is False
    assert w.model is model  # no recompilation
    i = rng.integers(0, 30, 50)
    j = rng.integers(0, 40, 50)
    x = b.origin[0] + i * 0.02
    y = b.origin[1] + j * 0.02
    np.testing.assert_allclose(mj_heights(w, x, y), b.heights[i, j], atol=1e-6)
    assert w.heightmap is b


def test_other_shape_or_more_relief_rebuilds():
    w = World(HeightMap(np.zeros((30, 40)), 0.02))
    model = w.model
    assert w.set_terrain(HeightMap(np.zeros((31, 40)), 0.02)) is True
    assert w.model is not model
    assert w.layout.map_shape == (31, 40)
    tall = np.zeros((31, 40))
    tall[10, 10] = 3.0  # more relief than the 1 m span the model was built with
    assert w.set_terrain(HeightMap(tall, 0.02)) is True
    assert w.mujoco_height_at(10 * 0.02, 10 * 0.02) == pytest.approx(3.0, abs=1e-5)
    assert w.set_terrain(HeightMap(np.zeros((31, 40)), 0.025)) is True


def test_unknown_cells_are_rejected():
    h = np.zeros((20, 20))
    h[3, 4] = np.nan
    with pytest.raises(TerrainError, match="NaN"):
        World(HeightMap(h, 0.02))


# ---------------------------------------------------------------------------- robot
@pytest.fixture(scope="module")
def flat_world():
    return World(HeightMap(np.zeros((100, 100)), 0.02))


def test_mass_and_centre_of_mass_height(flat_world):
    w = flat_world
    w.reset((1.0, 1.0, 0.3))
    chassis = w.model.body("chassis").id
    assert w.model.body_subtreemass[chassis] == pytest.approx(V4W.mass, abs=1e-9)
    assert CrawlerParams().total_mass == pytest.approx(V4W.mass)
    com_z = float(w.data.subtree_com[chassis][2])
    assert com_z == pytest.approx(V4W.com_height, abs=0.005)


def test_reset_on_flat_ground_rests_at_the_pose(flat_world):
    s = flat_world.reset((0.8, 1.1, 0.7))
    assert s.time == 0.0
    np.testing.assert_allclose(s.position[:2], (0.8, 1.1), atol=2e-3)
    assert s.position[2] == pytest.approx(V4W.wheel_radius, abs=3e-3)  # static sag is preloaded away
    assert s.rpy[2] == pytest.approx(0.7, abs=5e-3)
    assert abs(s.rpy[0]) < 2e-3 and abs(s.rpy[1]) < 2e-3
    assert np.linalg.norm(s.lin_vel) < 0.01
    assert flat_world.robot_terrain_contacts() == {"fl_wheel", "fr_wheel", "rl_wheel", "rr_wheel"}
    assert s.as_vector().shape == (len(STATE_FIELDS),)


def test_reset_on_a_ramp_pitches_nose_up_when_facing_uphill():
    res = 0.02
    slope = math.radians(15.0)
    x = np.arange(100)[:, None] * res
    hm = HeightMap(np.tan(slope) * x * np.ones((1, 80)), res)
    w = World(hm)
    s = w.reset((1.0, 0.8, 0.0))
    # climbing gives a negative pitch (positive pitch = nose down)
    assert s.rpy[1] == pytest.approx(-slope, abs=math.radians(1.5))
    s = w.reset((1.0, 0.8, math.pi / 2))  # along the contour: the left (−x) side is lower
    assert s.rpy[0] == pytest.approx(-slope, abs=math.radians(4.0))


def test_reset_rejects_bad_poses(flat_world):
    with pytest.raises(InputError):
        flat_world.reset((np.nan, 1.0, 0.0))
    with pytest.raises(InputError, match="outside"):
        flat_world.reset((50.0, 1.0, 0.0))
    with pytest.raises(InputError):
        flat_world.reset((1.0, 1.0))


def test_body_frame_velocity(flat_world):
    w = flat_world
    w.reset((0.5, 0.5, math.pi / 2))
    w.set_command(0.6, 0.0)
    w.step(600)
    s = w.state()
    assert s.lin_vel[0] == pytest.approx(0.6, rel=0.05)  # forward in the body frame ...
    assert s.position[1] - 0.5 > 0.5  # ... which is +y in the world
    assert abs(s.position[0] - 0.5) < 0.02


def test_unstable_servo_configuration_is_refused():
    with pytest.raises(ConfigError, match="servo"):
        CrawlerParams(spin_armature=1e-4)


# ---------------------------------------------------------------------------- Ackermann
def test_ackermann_straight():
    t = ackermann_targets(0.9, 0.0)
    assert t.steer == 0.0 and t.steer_left == 0.0 and t.steer_right == 0.0
    np.testing.assert_allclose(t.wheel_speeds, 0.9 / V4W.wheel_radius)
    assert t.yaw_rate == 0.0


def test_ackermann_turn_geometry():
    v, omega = 0.8, 0.9
    t = ackermann_targets(v, omega)
    L, half_t = V4W.wheelbase, V4W.track / 2
    assert t.yaw_rate == pytest.approx(omega)  # within the steering limit: realized exactly
    R = v / omega  # turn radius of the rear-axle centre
    # each front wheel points at the centre of rotation
    assert math.tan(t.steer_left) == pytest.approx(L / (R - half_t))
    assert math.tan(t.steer_right) == pytest.approx(L / (R + half_t))
    # each wheel spins at omega times its own distance to the centre of rotation
    radii = [math.hypot(L, R - half_t), math.hypot(L, R + half_t), R - half_t, R + half_t]
    np.testing.assert_allclose(t.wheel_speeds * V4W.wheel_radius, omega * np.array(radii))


def test_ackermann_clips_to_the_steering_limit_and_mirrors():
    t = ackermann_targets(0.5, 5.0)
    assert t.steer == pytest.approx(V4W.steer_max)
    assert t.yaw_rate == pytest.approx(0.5 * math.tan(V4W.steer_max) / V4W.wheelbase)
    r = ackermann_targets(0.5, -5.0)
    assert r.steer == pytest.approx(V4W.steer_min)
    back = ackermann_targets(-0.5, 0.4)  # reversing: same yaw rate needs the opposite steer
    assert back.yaw_rate == pytest.approx(0.4)
    assert back.steer < 0
    assert np.all(back.wheel_speeds < 0)


def test_ackermann_at_standstill():
    t = ackermann_targets(0.0, 0.5)
    np.testing.assert_allclose(t.wheel_speeds, 0.0)
    assert t.yaw_rate == 0.0
    assert t.steer == pytest.approx(V4W.steer_max)
    assert ackermann_targets(0.0, 0.0).steer == 0.0


def test_turning_in_the_world_follows_the_commanded_side(flat_world):
    w = flat_world
    w.reset((1.0, 1.0, 0.0))
    w.set_command(0.5, 0.5)  # within the steering limit at this speed (0.64 rad/s)
    w.step(500)
    s = w.state()
    assert s.rpy[2] > 0.3  # turned left
    assert s.ang_vel[2] == pytest.approx(0.5, rel=0.1)


# ---------------------------------------------------------------------------- optional dependency
def test_event_and_map_modules_import_without_mujoco():
    code = (
        "import sys\n"
        "sys.modules['mujoco'] = None\n"
        "sys.modules['gymnasium'] = None\n"
        "import safefilter, safefilter.criteria, safefilter.sim.events, safefilter.sim.localmap\n"
        "import safefilter.sim.ackermann, safefilter.sim.model\n"
        "from safefilter.errors import SimulationError\n"
        "try:\n"
        "    from safefilter.sim import World\n"
        "except SimulationError as e:\n"
        "    assert \"pip install 'safefilter[sim]'\" in str(e), e\n"
        "    print('ok')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"
