"""``SafetyFilterWrapper``: a gymnasium ActionWrapper that filters any policy's actions."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

pytest.importorskip("mujoco")
gym = pytest.importorskip("gymnasium")

from safefilter.barriers import FunctionBarrier
from safefilter.barriers.observation import TerrainObservation
from safefilter.errors import ConfigError, SimulationError
from safefilter.filter import SafetyFilter
from safefilter.loop import SafetyFilterWrapper
from safefilter.sim import LocalMapConfig, TerrainEnv
from safefilter.terrain import HeightMap

V_LIM = 0.3  # [m/s]


@pytest.fixture(scope="module")
def flat():
    return HeightMap(np.zeros((101, 51)), 0.02, (0.0, 0.0))


def make_env(flat, **kw):
    kw.setdefault("local_map", LocalMapConfig(size=1.0, resolution=0.02))
    kw.setdefault("timeout", 5.0)
    return TerrainEnv(heightmap=flat, **kw)


def speed_filter(env=None) -> SafetyFilter:
    """v ≤ V_LIM (h = V_LIM − v, γ = 1); the box is the env's action box when given."""
    barrier = FunctionBarrier(h_now=lambda obs: V_LIM, h_next=lambda obs, u: V_LIM - u[..., 0], gamma=1.0, name="speed")
    if env is None:
        return SafetyFilter([barrier], (-0.8, -1.5), (1.0, 1.5))
    return SafetyFilter([barrier], env.action_space.low, env.action_space.high)


def test_passes_gymnasiums_env_checker(flat):
    from gymnasium.utils.env_checker import check_env

    env = SafetyFilterWrapper(make_env(flat), speed_filter())
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*infinity.*")
        warnings.filterwarnings("ignore", message=".*symmetric and normalized.*")
        warnings.filterwarnings("ignore", message=".*different from the unwrapped version.*")
        check_env(env, skip_render_check=True)
    assert env.observation_space == env.env.observation_space
    assert env.action_space == env.env.action_space


def test_random_policy_actions_are_filtered(flat):
    base = make_env(flat)
    env = SafetyFilterWrapper(base, speed_filter(base))
    obs, info = env.reset(seed=0)
    assert isinstance(env.barrier_observation, TerrainObservation)
    rng = np.random.default_rng(0)
    low, high = env.action_space.low, env.action_space.high
    n_changed = 0
    for _ in range(20):
        action = rng.uniform(low, high).astype(np.float32)
        obs, reward, terminated, truncated, info = env.step(action)
        s = info["safety_filter"]
        np.testing.assert_array_equal(s["nominal"], action.astype(np.float64))
        assert s["command"][0] <= V_LIM + 1e-9
        # the env applied the filtered command (it lies in the env's box, so no clipping)
        np.testing.assert_allclose(info["command"], s["command"], atol=1e-12)
        assert s["intervened"] == (action[0] > V_LIM + 1e-9)
        if s["intervened"]:
            n_changed += 1
            assert s["status"] == "projected"
            assert s["command"][0] == pytest.approx(V_LIM)
            assert s["command"][1] == pytest.approx(float(action[1]))
        else:
            assert s["status"] == "passed" and not s["clipped"]
            np.testing.assert_array_equal(s["command"], s["nominal"])
        assert s["margin"]["speed"] >= -1e-9 and s["min_margin"] == s["margin"]["speed"]
        assert env.last_result.timings.total_s > 0
        assert env.last_result.status.value == s["status"]
        # the kept observation is the new step's, with the last command in it
        np.testing.assert_allclose(env.barrier_observation.last_command, info["command"])
        np.testing.assert_array_equal(env.barrier_observation.state, info["state"][:6])
        if terminated or truncated:
            break
    assert n_changed >= 5  # (v uniform on [−0.8, 2.1]: most draws exceed 0.3)


def test_custom_make_obs_and_step_before_reset(flat):
    seen = []

    def make_obs(obs, info):
        seen.append(info["time"])
        return obs["state"]  # a bare state for the barrier

    barrier = FunctionBarrier(h_now=lambda s: 1.0, h_next=lambda s, u: 1.0 - u[..., 1] ** 2, gamma=1.0, name="turn")
    flt = SafetyFilter([barrier], (-0.8, -1.5), (1.0, 1.5))
    env = SafetyFilterWrapper(make_env(flat), flt, make_obs=make_obs, info_key="cbf")
    with pytest.raises(SimulationError, match="reset"):
        env.step(np.zeros(2))
    env.reset(seed=1)
    _, _, _, _, info = env.step(np.array([0.2, 1.4]))
    assert seen == [0.0, pytest.approx(0.1)]
    assert "cbf" in info and "safety_filter" not in info
    assert info["cbf"]["command"][1] == pytest.approx(1.0, abs=1e-6)  # |ω| ≤ 1


def test_episode_end_requires_reset(flat):
    env = SafetyFilterWrapper(make_env(flat, timeout=0.2), speed_filter())
    env.reset(seed=0)
    env.step(np.zeros(2))
    _, _, terminated, truncated, info = env.step(np.zeros(2))
    assert truncated and info["event"] == "timeout"
    with pytest.raises(SimulationError):
        env.step(np.zeros(2))
    env.reset(seed=0)
    env.step(np.zeros(2))  # fine again


def test_bad_arguments(flat):
    with pytest.raises(ConfigError, match="filter"):
        SafetyFilterWrapper(make_env(flat), object())
    with pytest.raises(ConfigError, match="make_obs"):
        SafetyFilterWrapper(make_env(flat), speed_filter(), make_obs=42)
