"""Event detection (pure NumPy, synthetic sequences), the local elevation map, and ``TerrainEnv``."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from safefilter.criteria import DEFAULT_CRITERIA, SafetyCriteria
from safefilter.errors import ConfigError, InputError, SimulationError
from safefilter.sim.events import EventDetector, first_event, tilt_angle
from safefilter.sim.localmap import LocalMapConfig, LocalMapper, local_heightmap
from safefilter.terrain import HeightMap


def state(x=0.0, y=0.0, roll=0.0, pitch=0.0, yaw=0.0):
    return np.array([x, y, 0.06, roll, pitch, yaw, 0, 0, 0, 0, 0, 0], dtype=np.float64)


# ============================================================================ events
C = DEFAULT_CRITERIA


def test_rollover_by_roll_pitch_and_tilt():
    det = EventDetector(C)
    assert det.update(0.0, state(roll=C.roll_thresh - 1e-6), (0, 0)) is None
    assert det.update(0.1, state(roll=-C.roll_thresh), (0, 0)) == "rollover"
    assert EventDetector(C).update(0.0, state(pitch=C.pitch_thresh), (0, 0)) == "rollover"
    assert EventDetector(C).update(0.0, state(pitch=-C.pitch_thresh + 1e-6), (0, 0)) is None
    # both below their own thresholds, but together tilted beyond tilt_thresh
    r = p = 0.65
    assert r < C.roll_thresh and p < C.pitch_thresh
    assert tilt_angle(r, p) == pytest.approx(math.acos(math.cos(r) * math.cos(p)))
    assert tilt_angle(r, p) > C.tilt_thresh
    assert EventDetector(C).update(0.0, state(roll=r, pitch=p), (0, 0)) == "rollover"
    assert EventDetector(C).update(0.0, state(roll=0.6, pitch=0.6), (0, 0)) is None  # tilt 0.84 < 0.87


def run(det, positions, commands, dt=0.1):
    events = []
    for k, ((x, y), u) in enumerate(zip(positions, commands)):
        events.append(det.update(k * dt, state(x, y), u))
    return events


def test_immobilized_exactly_after_the_window():
    det = EventDetector(C)
    n = 30
    events = run(det, [(1.0, 1.0)] * n, [(0.5, 0.0)] * n)
    k_first = int(round(C.stuck_window / 0.1))  # the sample at t = stuck_window
    assert events[:k_first] == [None] * k_first
    assert events[k_first] == "immobilized"


def test_not_immobilized_when_moving_or_not_commanded():
    n = 40
    # creeping just over stuck_distance per window: not stuck
    speed = 1.05 * C.stuck_distance / C.stuck_window
    moving = [(1.0 + speed * 0.1 * k, 1.0) for k in range(n)]
    assert set(run(EventDetector(C), moving, [(0.5, 0.0)] * n)) == {None}
    # creeping just under it: stuck
    speed = 0.9 * C.stuck_distance / C.stuck_window
    creeping = [(1.0, 1.0 + speed * 0.1 * k) for k in range(n)]
    assert "immobilized" in run(EventDetector(C), creeping, [(0.5, 0.0)] * n)
    # standing still with a command below stuck_speed once inside every window: not stuck
    cmds = [(0.5, 0.0) if k % 10 else (0.5 * C.stuck_speed, 0.0) for k in range(n)]
    assert set(run(EventDetector(C), [(1.0, 1.0)] * n, cmds)) == {None}
    # reversing counts as commanded motion
    assert "immobilized" in run(EventDetector(C), [(1.0, 1.0)] * n, [(-0.5, 0.0)] * n)


def test_oscillating_in_place_is_immobilized_but_wandering_is_not():
    n = 40
    jitter = [(1.0 + 0.02 * math.sin(k), 1.0) for k in range(n)]
    assert "immobilized" in run(EventDetector(C), jitter, [(0.5, 0.0)] * n)
    # out and back beyond stuck_distance within the window
    wander = [(1.0 + 0.2 * math.sin(0.3 * k), 1.0) for k in range(n)]
    assert set(run(EventDetector(C), wander, [(0.5, 0.0)] * n)) == {None}


def test_off_map_and_goal_and_priority():
    det = EventDetector(C, bounds=(0.0, 3.0, 0.0, 5.0), goal=(2.0, 4.0), off_map_margin=0.1)
    assert det.update(0.0, state(1.0, 1.0), (0, 0)) is None
    assert det.update(0.1, state(0.05, 1.0), (0, 0)) == "off_map"
    assert det.update(0.2, state(2.0 + C.goal_tolerance * 0.99, 4.0), (0, 0)) == "goal"
    assert det.update(0.3, state(2.0, 4.0 + C.goal_tolerance * 1.01), (0, 0)) is None
    # a rollover at the goal is a rollover
    assert det.update(0.4, state(2.0, 4.0, roll=1.0), (0, 0)) == "rollover"
    assert EventDetector(C).update(0.0, state(-100.0, 7.0), (0, 0)) is None  # no bounds, no goal


def test_reset_forgets_history():
    det = EventDetector(C)
    run(det, [(1.0, 1.0)] * 15, [(0.5, 0.0)] * 15)
    det.reset()
    events = run(det, [(1.0, 1.0)] * 15, [(0.5, 0.0)] * 15)
    assert set(events) == {None}


def test_first_event_on_a_logged_drive():
    t = np.arange(50) * 0.1
    states = np.stack([state(0.1 * k, 0.0) for k in range(50)])
    states[30:, 3] = 1.0  # rolled at sample 30
    cmds = np.tile([0.5, 0.0], (50, 1))
    rec = first_event(t, states, cmds)
    assert (rec.event, rec.index, rec.time) == ("rollover", 30, pytest.approx(3.0))
    assert first_event(t[:30], states[:30], cmds[:30]) is None
    with pytest.raises(InputError):
        first_event(t, states[:10], cmds)


def test_detector_input_errors():
    det = EventDetector(C)
    det.update(1.0, state(), (0, 0))
    with pytest.raises(InputError, match="increase"):
        det.update(1.0, state(), (0, 0))
    with pytest.raises(InputError):
        det.update(2.0, [0.0, 1.0, np.nan, 0, 0, 0], (0, 0))
    with pytest.raises(InputError):
        det.update(3.0, [0.0, 1.0], (0, 0))
    with pytest.raises(ConfigError):
        EventDetector(C, bounds=(1.0, 0.0, 0.0, 1.0))
    with pytest.raises(ConfigError):
        SafetyCriteria(stuck_window=0.0)
    with pytest.raises(ConfigError):
        SafetyCriteria(roll_thresh=-0.1)


# ============================================================================ local map
def flat_map(nx=150, ny=100, res=0.02, origin=(0.0, 0.0)):
    return HeightMap(np.zeros((nx, ny)), res, origin)


def test_window_is_centred_snapped_and_holds_true_heights():
    rng = np.random.default_rng(0)
    hm = HeightMap(rng.uniform(0, 0.2, (150, 100)), 0.02, origin=(1.0, -2.0))
    cfg = LocalMapConfig(size=1.0, resolution=0.01)
    m = LocalMapper(cfg, hm)
    m.observe((1.8, -1.0, 0.5), yaw=0.0)
    elev, known, origin = m.window(1.8037, -1.0012)
    n = cfg.n_cells
    assert elev.shape == known.shape == (n, n) and elev.dtype == np.float32 and known.dtype == np.uint8
    # snapped to the world-fixed grid of cell centres, robot in the middle cell
    k = (origin - np.array(hm.origin)) / cfg.resolution
    np.testing.assert_allclose(k, np.round(k), atol=1e-9)
    np.testing.assert_allclose(origin + n // 2 * cfg.resolution, (1.80, -1.00), atol=1e-9)
    lhm = local_heightmap({"elevation": elev, "known": known, "map_origin": origin}, cfg.resolution)
    kn = known.astype(bool)
    assert kn.any() and (~kn).any()
    assert np.all(np.isnan(lhm.heights[~kn]))
    i, j = np.nonzero(kn)
    x = origin[0] + i * cfg.resolution
    y = origin[1] + j * cfg.resolution
    np.testing.assert_allclose(lhm.heights[i, j], hm.height_at(x, y), atol=1e-6)


def test_camera_sees_ahead_not_behind_and_remembers():
    hm = flat_map()
    cfg = LocalMapConfig(size=2.0, resolution=0.02)
    m = LocalMapper(cfg, hm)
    cam = (1.0, 1.0, 0.3)
    m.observe(cam, yaw=0.0)
    lhm = local_heightmap(dict(zip(("elevation", "known", "map_origin"), m.window(1.0, 1.0))), 0.02)
    assert np.isfinite(lhm.height_at(1.8, 1.0))  # ahead
    assert np.isnan(lhm.height_at(0.5, 1.0))  # behind
    assert np.isnan(lhm.height_at(1.0, 1.9))  # to the side, outside the 87° field of view
    assert np.isnan(lhm.height_at(1.05, 1.0))  # too close: below the vertical field of view
    # turn left: the side comes into view, and what was seen ahead stays known
    m.observe(cam, yaw=math.pi / 2)
    lhm = local_heightmap(dict(zip(("elevation", "known", "map_origin"), m.window(1.0, 1.0))), 0.02)
    assert np.isfinite(lhm.height_at(1.0, 1.9)) and np.isfinite(lhm.height_at(1.8, 1.0))
    # without memory only the current view is known
    m2 = LocalMapper(LocalMapConfig(size=2.0, resolution=0.02, memory=False), hm)
    m2.observe(cam, yaw=0.0)
    m2.observe(cam, yaw=math.pi / 2)
    lhm = local_heightmap(dict(zip(("elevation", "known", "map_origin"), m2.window(1.0, 1.0))), 0.02)
    assert np.isnan(lhm.height_at(1.8, 1.0)) and np.isfinite(lhm.height_at(1.0, 1.9))


def test_a_wall_hides_what_is_behind_it():
    h = np.zeros((150, 100))
    h[70:73, :] = 0.25  # a 0.25 m wall across x ∈ [1.40, 1.44]
    hm = HeightMap(h, 0.02)
    m = LocalMapper(LocalMapConfig(size=2.88, resolution=0.02), hm)
    m.observe((0.9, 1.0, 0.3), yaw=0.0)
    seen = m.seen
    assert seen.shape == hm.shape
    assert seen[60, 50]  # in front of the wall (x = 1.2)
    assert seen[70, 50]  # the wall's top
    assert not seen[80:120, 40:60].any()  # shadowed behind it (x = 1.6 … 2.4)
    # a camera higher up sees over it
    m.observe((0.9, 1.0, 0.8), yaw=0.0)
    assert m.seen[100, 50]
    # a 0.5 m wall's top lies above the camera's vertical field of view (9° up) from 0.3 m
    h[70:73, :] = 0.5
    m = LocalMapper(LocalMapConfig(size=2.88, resolution=0.02), HeightMap(h, 0.02))
    m.observe((0.9, 1.0, 0.3), yaw=0.0)
    assert m.seen[60, 50] and not m.seen[70, 50] and not m.seen[80:120, 40:60].any()


def test_cells_off_the_terrain_are_never_known():
    hm = flat_map(50, 50)
    m = LocalMapper(LocalMapConfig(size=2.88, resolution=0.008), hm)
    m.observe((0.9, 0.5, 0.3), yaw=0.0)  # looking off the +x edge
    elev, known, origin = m.window(0.9, 0.5)
    lhm = local_heightmap({"elevation": elev, "known": known, "map_origin": origin}, 0.008)
    i, j = np.nonzero(known)
    x = origin[0] + i * 0.008
    y = origin[1] + j * 0.008
    assert np.all(hm.contains(x, y, margin=-1e-9))
    assert np.isnan(lhm.height_at(1.2, 0.5))


def test_local_heightmap_input_errors():
    with pytest.raises(InputError):
        local_heightmap({"elevation": np.zeros((3, 3))}, 0.01)
    with pytest.raises(InputError):
        local_heightmap({"elevation": np.zeros((3, 3)), "known": np.zeros((2, 3)), "map_origin": (0, 0)}, 0.01)
    with pytest.raises(ConfigError):
        LocalMapConfig(min_range=3.0, max_range=2.0)


# ============================================================================ environment
pytest.importorskip("mujoco")
gymnasium = pytest.importorskip("gymnasium")

from safefilter.sim.env import RewardWeights, TerrainEnv  # noqa: E402


@pytest.fixture(scope="module")
def rocky():
    rng = np.random.default_rng(5)
    h = np.zeros((155, 100))
    for _ in range(25):
        cx, cy, r, a = rng.uniform(40, 150), rng.uniform(0, 100), rng.uniform(3, 8), rng.uniform(0.02, 0.06)
        i, j = np.ogrid[:155, :100]
        h += a * np.exp(-((i - cx) ** 2 + (j - cy) ** 2) / (2 * r * r))
    return HeightMap(h, 0.02)


def small_env(hm, **kw):
    kw.setdefault("local_map", LocalMapConfig(size=1.0, resolution=0.02))
    return TerrainEnv(heightmap=hm, **kw)


def test_check_env(rocky):
    from gymnasium.utils.env_checker import check_env

    env = small_env(rocky, timeout=5.0)
    with warnings.catch_warnings():
        # the checker's advice about unbounded positions and a non-normalized action box
        warnings.filterwarnings("ignore", message=".*infinity.*")
        warnings.filterwarnings("ignore", message=".*symmetric and normalized.*")
        check_env(env, skip_render_check=True)


def test_default_observation_is_the_real_robots_map(rocky):
    env = TerrainEnv(heightmap=rocky)
    obs, info = env.reset(seed=0)
    assert obs["elevation"].shape == obs["known"].shape == (360, 360)
    assert env.observation_space.contains(obs)
    assert info["event"] is None and info["time"] == 0.0
    np.testing.assert_allclose(obs["state"], info["state"].astype(np.float32))
    np.testing.assert_allclose(obs["goal"], env.goal.astype(np.float32))
    lhm = local_heightmap(obs, 0.008)
    known = obs["known"].astype(bool)
    # info carries the window origin in float64 (the float32 one can sit 1e-8 m off the map's edge)
    np.testing.assert_allclose(lhm.origin, info["map_origin"], atol=1e-6)
    i, j = np.nonzero(known)
    x = info["map_origin"][0] + i * 0.008
    y = info["map_origin"][1] + j * 0.008
    np.testing.assert_allclose(lhm.heights[i, j], rocky.height_at(x, y), atol=1e-5)
    # the robot sits in the middle of the window, and at reset only what lies ahead is known
    np.testing.assert_allclose(info["map_origin"] + 180 * 0.008, info["state"][:2], atol=0.0041)
    assert not known[:170].any()  # behind the robot (facing +x)
    assert known[250:300, 170:190].mean() > 0.9  # 0.55–0.95 m ahead


def test_drive_to_the_goal_reward_telescopes():
    hm = flat_map(150, 100)
    env = small_env(hm, start=(0.4, 1.0, 0.0), goal=(1.6, 1.0), reward=RewardWeights(tilt=0.0))
    obs, info = env.reset()
    d0 = info["distance_to_goal"]
    total, steps = 0.0, 0
    while True:
        obs, r, term, trunc, info = env.step(np.array([0.8, 0.0], dtype=np.float32))
        total += r
        steps += 1
        if term or trunc:
            break
    assert info["event"] == "goal" and term and not trunc
    assert info["distance_to_goal"] <= DEFAULT_CRITERIA.goal_tolerance
    assert total == pytest.approx(d0 - info["distance_to_goal"] + env.reward_weights.goal_bonus, abs=1e-9)
    assert info["time"] == pytest.approx(0.1 * steps)
    with pytest.raises(SimulationError, match="reset"):
        env.step(np.zeros(2))


def test_off_map_ends_the_episode_before_the_robot_falls():
    hm = flat_map(60, 60)  # 1.2 m square
    env = small_env(hm, start=(0.9, 0.6, 0.0), goal=(0.2, 0.2))
    env.reset()
    for _ in range(30):
        obs, r, term, trunc, info = env.step(np.array([2.1, 0.0]))  # full speed off the +x edge
        if term:
            break
    assert info["event"] == "off_map" and term
    assert r < -env.reward_weights.failure_penalty + 1.0
    assert info["state"][2] == pytest.approx(0.06, abs=0.01)  # still on the (padded) ground


def test_timeout_truncates():
    env = small_env(flat_map(), start=(0.4, 1.0, 0.0), goal=(2.5, 1.0), timeout=0.5)
    env.reset()
    outcomes = [env.step(np.array([0.3, 0.0]))[2:4] for _ in range(5)]
    assert outcomes[:-1] == [(False, False)] * 4
    assert outcomes[-1] == (False, True)


def test_rollover_on_a_steep_side_slope():
    y = np.arange(100)[None, :] * 0.02
    hm = HeightMap(np.tan(math.radians(50)) * y * np.ones((150, 1)), 0.02)
    env = small_env(hm, start=(0.5, 1.0, 0.0), goal=(2.5, 1.0))
    env.reset()
    info = {}
    for _ in range(20):
        *_, term, trunc, info = env.step(np.array([0.3, 0.0]))
        if term:
            break
    assert info["event"] == "rollover"


def test_actions_are_clipped_and_validated(rocky):
    env = small_env(rocky)
    with pytest.raises(SimulationError):
        env.step(np.zeros(2))  # before reset
    env.reset()
    *_, info = env.step(np.array([10.0, -10.0]))
    np.testing.assert_allclose(info["command"], [env.action_space.high[0], env.action_space.low[1]], rtol=1e-6)
    with pytest.raises(InputError):
        env.step(np.array([np.nan, 0.0]))
    with pytest.raises(InputError):
        env.step(np.zeros(3))
    with pytest.raises(InputError, match="unknown reset options"):
        env.reset(options={"start_pose": (0, 0, 0)})


def test_reset_options_override_and_are_deterministic(rocky):
    env = small_env(rocky)
    other = flat_map(100, 80, origin=(10.0, 20.0))
    opts = {"heightmap": other, "start": (10.5, 20.8, 0.3), "goal": (11.5, 21.0)}
    obs1, info1 = env.reset(options=opts)
    np.testing.assert_allclose(info1["state"][:2], (10.5, 20.8), atol=0.005)
    np.testing.assert_allclose(obs1["goal"], (11.5, 21.0))
    assert env.heightmap is other
    a = np.array([0.5, 0.2])
    s1 = [env.step(a)[0]["state"] for _ in range(5)]
    env.reset(options=opts)
    s2 = [env.step(a)[0]["state"] for _ in range(5)]
    np.testing.assert_array_equal(np.array(s1), np.array(s2))
    obs3, _ = env.reset()  # back to the constructor's map and default start
    assert env.heightmap is rocky
    assert obs3["state"][0] == pytest.approx(rocky.extent[0] + 0.4, abs=0.01)


def test_control_rate():
    env = small_env(flat_map(), control_rate=20.0)
    env.reset()
    *_, info = env.step(np.zeros(2))
    assert info["time"] == pytest.approx(0.05)
    with pytest.raises(ConfigError, match="whole number"):
        small_env(flat_map(), control_rate=30.0)  # 1/30 s is not a multiple of 2 ms
    # the padding grows with the distance the robot can drive between event checks
    assert small_env(flat_map(), control_rate=2.0).border > 2.1 / 2.0 + 0.26
    with pytest.raises(ConfigError, match="too narrow"):
        small_env(flat_map(), border=0.4)


def test_generated_testbed_when_no_map_is_given():
    env = TerrainEnv("low", local_map=LocalMapConfig(size=1.0, resolution=0.02))
    obs, info = env.reset(seed=11)
    hm = env.heightmap
    assert hm.resolution == pytest.approx(0.02)
    assert bool(hm.contains(*info["state"][:2]))
    obs2, _ = env.reset(seed=11)
    np.testing.assert_array_equal(obs["elevation"], obs2["elevation"])
