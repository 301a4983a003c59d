"""The closed loop ``run_episode`` / ``EpisodeResult`` and the env → TerrainObservation conversion."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

pytest.importorskip("mujoco")
pytest.importorskip("gymnasium")

from safefilter.barriers import FunctionBarrier
from safefilter.barriers.observation import TerrainObservation
from safefilter.errors import ConfigError, InputError
from safefilter.filter import SafetyFilter
from safefilter.loop.episode import EpisodeResult, accepts_obs, run_episode
from safefilter.loop.observe import EnvObserver, terrain_observation
from safefilter.nominal import GoToGoalController
from safefilter.sim import LocalMapConfig, TerrainEnv
from safefilter.terrain import HeightMap

V_LIM = 0.3  # [m/s]


@pytest.fixture(scope="module")
def flat():
    return HeightMap(np.zeros((101, 51)), 0.02, (0.0, 0.0))  # 2 m × 1 m


@pytest.fixture(scope="module")
def env(flat):
    # start (0.4, 0.5) facing +x, goal (1.6, 0.5): 1.2 m straight ahead
    return TerrainEnv(heightmap=flat, local_map=LocalMapConfig(size=1.0, resolution=0.02), timeout=20.0)


def speed_limit() -> FunctionBarrier:
    """h = V_LIM − v with γ = 1: the condition h_next ≥ 0 is exactly v ≤ V_LIM."""
    return FunctionBarrier(h_now=lambda obs: V_LIM, h_next=lambda obs, u: V_LIM - u[..., 0], gamma=1.0, name="speed")


def test_go_to_goal_reaches_the_goal_on_flat_ground(env):
    r = run_episode(env, GoToGoalController(), seed=0)
    assert r.event == "goal" and r.success and not r.unsafe
    assert r.final_distance <= 0.1 + 1e-9
    n = r.n_steps
    assert r.states.shape == (n + 1, 12) and r.time.shape == (n + 1,)
    assert r.nominal.shape == r.command.shape == r.applied.shape == (n, 2)
    np.testing.assert_array_equal(r.command, r.nominal)  # unfiltered: the nominal is sent
    assert r.status == ["unfiltered"] * n and r.n_interventions == 0 and not r.filtered
    assert r.events[:-1] == [None] * (n - 1) and r.events[-1] == "goal"
    assert r.time_s == pytest.approx(n * 0.1)
    # the straight 1.2 m drive minus the 0.1 m tolerance, give or take the settle and wobble
    assert 1.05 <= r.path_length <= 1.25
    assert r.max_abs_roll < 0.05 and r.max_abs_pitch < 0.05
    assert r.mean_abs_roll <= r.max_abs_roll
    assert (r.planner_s > 0).all() and (r.env_s > 0).all() and (r.filter_s == 0).all()


def test_speed_limit_filter_caps_every_command_and_records_interventions(env):
    flt = SafetyFilter([speed_limit()], (-0.8, -1.5), (1.0, 1.5))
    r = run_episode(env, GoToGoalController(), flt, seed=0)
    assert r.success
    assert r.command[:, 0].max() <= V_LIM + 1e-9
    assert r.applied[:, 0].max() <= V_LIM + 1e-6
    # GoToGoal asks for v = distance > V_LIM at first: those steps are projected
    asked = r.nominal[:, 0] > V_LIM + 1e-9
    assert asked.sum() >= 5
    np.testing.assert_array_equal(r.intervened, asked)
    assert r.n_interventions == int(asked.sum())
    assert set(r.status[i] for i in np.nonzero(asked)[0]) == {"projected"}
    # the projection of (v, ω) onto v ≤ V_LIM keeps ω and sets v = V_LIM
    np.testing.assert_allclose(r.command[asked, 0], V_LIM, atol=1e-9)
    np.testing.assert_allclose(r.command[asked, 1], r.nominal[asked, 1], atol=1e-9)
    assert r.barrier_names == ["speed"]
    np.testing.assert_allclose(r.h_next["speed"], V_LIM - r.command[:, 0], atol=1e-9)
    np.testing.assert_allclose(r.margin["speed"], r.h_next["speed"], atol=1e-12)  # γ = 1
    assert (r.margin["speed"] >= -1e-9).all()
    assert np.allclose(r.intervention_points, r.states[:-1][asked, :2])
    assert (r.filter_s > 0).all()
    # slower than the unfiltered drive
    assert r.time_s > run_episode(env, GoToGoalController(), seed=0).time_s


def test_to_dict_round_trips_through_json(env):
    flt = SafetyFilter([speed_limit()], (-0.8, -1.5), (1.0, 1.5))
    r = run_episode(env, GoToGoalController(), flt, seed=3, max_steps=15, meta={"what": "round trip"})
    assert r.n_steps == 15 and r.event is None  # max_steps stopped it first
    text = json.dumps(r.to_dict())
    d = json.loads(text)
    assert d["summary"]["n_interventions"] == r.n_interventions
    assert d["summary"]["event"] is None and d["seed"] == 3 and d["meta"] == {"what": "round trip"}
    back = EpisodeResult.from_dict(d)
    for name in EpisodeResult._ARRAYS:
        np.testing.assert_array_equal(getattr(back, name), getattr(r, name), err_msg=name)
    assert back.plan_margin.shape == (15,) and np.isnan(back.plan_margin).all()  # NaN → null → NaN
    for name in ("status", "events", "plan_fallback", "barrier_names"):
        assert getattr(back, name) == getattr(r, name)
    for name in ("h_now", "h_next", "margin"):
        assert getattr(back, name).keys() == getattr(r, name).keys()
        np.testing.assert_array_equal(getattr(back, name)["speed"], getattr(r, name)["speed"])
    assert back.summary() == r.summary()
    short = json.loads(json.dumps(r.to_dict(arrays=False)))
    assert "states" not in short and short["summary"] == d["summary"]
    with pytest.raises(InputError):
        EpisodeResult.from_dict(short)


class _RecordingController:
    """Takes the barrier observation as ``obs=``; drives straight at 0.2 m/s."""

    def __init__(self):
        self.seen = []
        self.seeds = []

    def reset(self, *, seed=None):
        self.seeds.append(seed)

    def act(self, state, terrain, goal, *, obs=None):
        self.seen.append((np.array(state), terrain, np.array(goal), obs))
        return np.array([0.2, 0.0])


class _NoObs:
    def reset(self, *, seed=None):
        pass

    def act(self, state, terrain, goal):
        return np.zeros(2)


def test_controller_gets_the_same_observation_as_the_filter(env):
    seen_by_filter = []

    def h_now(obs):
        seen_by_filter.append(obs)
        return 1.0

    barrier = FunctionBarrier(h_now=h_now, h_next=lambda obs, u: 1.0 - 0.0 * u[..., 0], gamma=0.5, name="probe")
    ctrl = _RecordingController()
    assert accepts_obs(ctrl) and not accepts_obs(_NoObs()) and not accepts_obs(GoToGoalController())
    r = run_episode(env, ctrl, SafetyFilter([barrier], (-0.8, -1.5), (1.0, 1.5)), seed=7, max_steps=4)
    assert ctrl.seeds == [7]
    assert len(ctrl.seen) == 4 and len(seen_by_filter) == 4
    for k, (state, terrain, goal, obs) in enumerate(ctrl.seen):
        assert obs is seen_by_filter[k]
        assert isinstance(obs, TerrainObservation)
        assert terrain is obs.heightmap  # planner_map="observed": the local map
        np.testing.assert_array_equal(state, r.states[k, :6])
        np.testing.assert_array_equal(obs.state, r.states[k, :6])
        np.testing.assert_array_equal(goal, env.goal)
        assert obs.dt == pytest.approx(0.1)
        # last command: zeros after reset, then what the env applied over the previous step
        expected = np.zeros(2) if k == 0 else r.applied[k - 1]
        np.testing.assert_array_equal(obs.last_command, expected)
        # the local map: 1 m at 0.02 m, NaN where unseen
        assert obs.heightmap.shape == (50, 50) and obs.heightmap.resolution == pytest.approx(0.02)
        assert np.isnan(obs.heightmap.heights).any() and obs.heightmap.known.any()
    # privileged variants
    ctrl2 = _RecordingController()
    run_episode(env, ctrl2, seed=7, max_steps=2, observe="full", planner_map="full")
    _, terrain, _, obs = ctrl2.seen[0]
    assert terrain is env.heightmap and obs.heightmap is env.heightmap
    ctrl3 = _RecordingController()
    run_episode(env, ctrl3, seed=7, max_steps=1, planner_map="none")
    assert ctrl3.seen[0][1] is None


def test_terrain_observation_uses_info_in_float64(env):
    obs, info = env.reset(seed=0)
    tobs = EnvObserver(env, footprint_prior=False)(obs, info)
    np.testing.assert_array_equal(tobs.state, info["state"][:6])
    assert tobs.heightmap.origin == tuple(info["map_origin"])
    known = obs["known"].astype(bool)
    np.testing.assert_array_equal(tobs.heightmap.known, known)
    np.testing.assert_array_equal(tobs.heightmap.heights[known], obs["elevation"][known].astype(np.float64))
    # without info: the float32 observation alone
    bare = terrain_observation(obs, resolution=0.02, dt=0.1)
    np.testing.assert_allclose(bare.state, info["state"][:6], atol=1e-6)
    assert np.array_equal(bare.last_command, np.zeros(2))


def test_bad_arguments_raise_our_errors(env):
    with pytest.raises(ConfigError, match="planner_map"):
        run_episode(env, GoToGoalController(), planner_map="oracle")
    with pytest.raises(ConfigError, match="map source"):
        run_episode(env, GoToGoalController(), observe="satellite")
    with pytest.raises(ConfigError, match="max_steps"):
        run_episode(env, GoToGoalController(), max_steps=0)
    with pytest.raises(ConfigError, match="controller"):
        run_episode(env, object())
    with pytest.raises(ConfigError, match="resolution"):
        EnvObserver(None, dt=0.1)

    class Bad(_NoObs):
        def act(self, state, terrain, goal):
            return np.array([math.nan, 0.0])

    with pytest.raises(InputError, match="controller returned"):
        run_episode(env, Bad(), max_steps=2)


def test_footprint_prior_fills_only_unknown_cells_under_the_start_pose(env):
    obs, info = env.reset(seed=0)
    raw = EnvObserver(env, footprint_prior=False)(obs, info).heightmap
    observer = EnvObserver(env)
    filled = observer(obs, info).heightmap
    x, y, yaw = info["state"][0], info["state"][1], info["state"][5]
    X = raw.origin[0] + np.arange(raw.shape[0])[:, None] * raw.resolution
    Y = raw.origin[1] + np.arange(raw.shape[1])[None, :] * raw.resolution
    fwd = (X - x) * np.cos(yaw) + (Y - y) * np.sin(yaw)
    lat = -(X - x) * np.sin(yaw) + (Y - y) * np.cos(yaw)
    robot = env.params.robot
    body = (np.abs(fwd) <= robot.length / 2 - 1e-6) & (np.abs(lat) <= robot.width / 2 - 1e-6)
    outside = (np.abs(fwd) > robot.length / 2 + 1e-6) | (np.abs(lat) > robot.width / 2 + 1e-6)
    assert np.isnan(raw.heights[body]).sum() > 50  # the camera does not see under the robot
    assert filled.known[body].all()
    # flat ground at z = 0: the plane under the wheels of the settled robot
    np.testing.assert_allclose(filled.heights[body], 0.0, atol=0.01)
    # known cells keep their measured height; nothing outside the rectangle changes
    known = raw.known
    np.testing.assert_array_equal(filled.heights[known], raw.heights[known])
    np.testing.assert_array_equal(np.isnan(filled.heights[outside]), np.isnan(raw.heights[outside]))
    # later steps of the episode keep the start's prior (until the camera sees those cells)
    n_prior = len(observer.prior.x)
    obs2, *_, info2 = env.step(np.array([0.3, 0.0]))
    later = observer(obs2, info2).heightmap
    i = np.rint((observer.prior.x - later.origin[0]) / later.resolution).astype(int)
    j = np.rint((observer.prior.y - later.origin[1]) / later.resolution).astype(int)
    assert len(observer.prior.x) == n_prior and later.known[i, j].all()
    # a new episode records a new prior
    observer.reset()
    assert observer.prior is None
