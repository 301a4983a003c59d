"""``VectorSafetyFilterWrapper`` (one ``filter_batch`` call per step for a gymnasium vector env) and
``SafetyFilter.filter_batch(obs_per_row=True)`` under it."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

pytest.importorskip("mujoco")
gym = pytest.importorskip("gymnasium")

from safefilter.barriers import FunctionBarrier
from safefilter.barriers.analytic import UnicycleCircleBarrier
from safefilter.barriers.observation import TerrainObservation
from safefilter.barriers.terrain import RollPitchBarrier
from safefilter.errors import BarrierError, ConfigError, InputError, SimulationError
from safefilter.filter import FilterCascade, SafetyFilter
from safefilter.loop import SafetyFilterWrapper, VectorSafetyFilterWrapper
from safefilter.loop.observe import EnvObserver
from safefilter.sim import LocalMapConfig, TerrainEnv
from safefilter.terrain import HeightMap

VERIFIED = {"passed", "projected"}

# -- the pendulum: |θ̇| ≤ W_MAX at the next step ------------------------------------------------
# Pendulum-v1 (g = 10, m = l = 1, dt = 0.05): θ̇' = θ̇ + (15 sin θ + 3 u) dt, obs (cos θ, sin θ, θ̇),
# torque u ∈ [−2, 2]. The torque moves θ̇' by at most ±0.3 rad/s, gravity by up to ±0.75: from many
# states no torque keeps |θ̇'| ≤ W_MAX, so the policies act.
W_MAX, DT = 1.5, 0.05


def _speed_next(x, u):
    return x[2] + (15.0 * x[1] + 3.0 * u[..., 0]) * DT


def pendulum_filter(policy: str = "brake") -> SafetyFilter:
    fast = FunctionBarrier(
        h_now=lambda x: W_MAX - x[2], h_next=lambda x, u: W_MAX - _speed_next(x, u), gamma=1.0, name="w_max"
    )
    slow = FunctionBarrier(
        h_now=lambda x: W_MAX + x[2], h_next=lambda x, u: W_MAX + _speed_next(x, u), gamma=1.0, name="w_min"
    )
    return SafetyFilter([fast, slow], [-2.0], [2.0], on_infeasible=policy)


def pendulum_obs(obs, info):
    return np.asarray(obs, dtype=np.float64)


def make_pendulum(steps: int = 200):
    return lambda: gym.make("Pendulum-v1", max_episode_steps=steps)


def pendulum_vector(n: int = 3, steps: int = 200, **kw):
    return gym.vector.SyncVectorEnv([make_pendulum(steps)] * n, **kw)


def run_vector(wrapper, seed: int, actions: np.ndarray, *, reset: bool = True) -> list[dict]:
    """Step ``wrapper`` through ``actions`` (T, N, n); per step the mask, summaries, obs and ends."""
    if reset:
        wrapper.reset(seed=seed)
    out = []
    for a in actions:
        obs, _, term, trunc, infos = wrapper.step(a)
        s = infos["safety_filter"]
        out.append(
            {
                "applied": infos["_safety_filter"].copy(),
                "status": s["status"].copy(),
                "command": s["command"].copy(),
                "margin": {k: v.copy() for k, v in s["margin"].items() if not k.startswith("_")},
                "obs": obs,
                "ended": term | trunc,
            }
        )
    return out


def assert_matches_single_env_wrappers(records, make_env, make_filter, make_obs, seed, actions):
    """Env by env: a SafetyFilterWrapper on one env (``make_env(i)``), seeded as the vector env seeds
    it and given the same actions, gives the same commands, statuses and margins; the vector env's
    autoreset steps (mask False) are its resets."""
    for i in range(actions.shape[1]):
        single = SafetyFilterWrapper(make_env(i), make_filter(), make_obs)
        obs, _ = single.reset(seed=seed + i)
        for t, rec in enumerate(records):
            if not rec["applied"][i]:  # the vector env reset env i in this step, ignoring its action
                obs, _ = single.reset()
            else:
                obs, _, term, trunc, info = single.step(actions[t, i])
                s = info["safety_filter"]
                assert rec["status"][i] == s["status"], (i, t)
                np.testing.assert_allclose(rec["command"][i], s["command"], rtol=0, atol=1e-9)
                for k, v in s["margin"].items():
                    assert rec["margin"][k][i] == pytest.approx(v, abs=1e-9)
                assert bool(rec["ended"][i]) == bool(term or trunc)
            if isinstance(obs, dict):
                for k in obs:
                    np.testing.assert_array_equal(rec["obs"][k][i], obs[k])
            else:
                np.testing.assert_array_equal(rec["obs"][i], obs)


# ---------------------------------------------------------------------------------------------
# filter_batch(obs_per_row=True)
# ---------------------------------------------------------------------------------------------
def _disk():
    return FunctionBarrier(
        h_now=lambda x: 1.0 - x[0] ** 2 - x[1] ** 2,
        h_next=lambda x, u: 1.0 - (x[0] + 0.1 * u[..., 0]) ** 2 - (x[1] + 0.1 * u[..., 1]) ** 2,
        gamma=0.3,
        name="disk",
    )


def _band():  # a vector barrier: −1 ≤ x' ≤ 1
    return FunctionBarrier(
        h_now=lambda x: torch.tensor([1.0 - x[0], 1.0 + x[0]], dtype=torch.float64),
        h_next=lambda x, u: torch.stack([1.0 - (x[0] + 0.1 * u[..., 0]), 1.0 + (x[0] + 0.1 * u[..., 0])], -1),
        gamma=0.5,
        name="band",
        rows=2,
    )


@pytest.mark.parametrize("policy", ["brake", "slack"])
@pytest.mark.parametrize("kind", ["autograd", "vector", "own_gradient"])
def test_obs_per_row_equals_filter_row_by_row(policy, kind):
    barriers = {
        "autograd": lambda: [_disk()],
        "vector": lambda: [_disk(), _band()],
        "own_gradient": lambda: [UnicycleCircleBarrier([0.5, 0.0], 0.3, dt=0.1)],
    }[kind]()
    single = SafetyFilter(barriers, (-2.0, -2.0), (2.0, 2.0), on_infeasible=policy)
    batch = SafetyFilter(barriers, (-2.0, -2.0), (2.0, 2.0), on_infeasible=policy)
    rng = np.random.default_rng(7)
    statuses = set()
    for _ in range(6):
        obs = [np.array([rng.uniform(-1.1, 1.1), rng.uniform(-1.1, 1.1), rng.uniform(-3, 3)]) for _ in range(8)]
        U = rng.uniform(-3.0, 3.0, (8, 2))
        res = batch.filter_batch(U, obs, obs_per_row=True)
        assert res.u.shape == (8, 2)
        for i in range(8):
            one = single.filter(U[i], obs[i])
            assert res.status[i] is one.status
            np.testing.assert_allclose(res.u[i], one.u, rtol=0, atol=1e-9)
            for k in one.margin:
                assert res.h_now[k][i] == pytest.approx(one.h_now[k], abs=1e-12)
                assert res.margin[k][i] == pytest.approx(one.margin[k], abs=1e-9)
            statuses.add(one.status.value)
    assert "passed" in statuses and len(statuses) >= 2  # the rows really differ
    # a (B, d) array is B observations too
    np.testing.assert_array_equal(batch.filter_batch(U, np.array(obs), obs_per_row=True).u, res.u)


def test_obs_per_row_bad_observations_and_barrier_errors():
    flt = SafetyFilter([_disk()], (-2.0, -2.0), (2.0, 2.0))
    U = np.zeros((3, 2))
    with pytest.raises(InputError, match="one observation per command"):
        flt.filter_batch(U, [np.zeros(3)] * 2, obs_per_row=True)
    with pytest.raises(InputError, match="sequence"):
        flt.filter_batch(U, {"x": 1}, obs_per_row=True)
    # a barrier failing on one row's observation names itself; "brake" brakes every row
    bad = [np.zeros(3), np.array([np.nan, 0.0, 0.0]), np.zeros(3)]
    with pytest.raises(BarrierError, match="disk"):
        flt.filter_batch(U, bad, obs_per_row=True)
    braking = SafetyFilter([_disk()], (-2.0, -2.0), (2.0, 2.0), on_barrier_error="brake")
    res = braking.filter_batch(np.ones((3, 2)), bad, obs_per_row=True)
    assert [s.value for s in res.status] == ["fallback_barrier_error"] * 3
    np.testing.assert_array_equal(res.u, np.zeros((3, 2)))


# ---------------------------------------------------------------------------------------------
# the wrapper on a vector of pendulums
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("policy", ["brake", "slack"])
def test_commands_equal_single_env_wrappers_env_by_env(policy):
    N, T, seed = 3, 20, 3
    actions = np.random.default_rng(0).uniform(-2.0, 2.0, (T, N, 1))
    venv = pendulum_vector(N, steps=6)  # truncation after 6 steps: autoresets at steps 7, 14
    records = run_vector(VectorSafetyFilterWrapper(venv, pendulum_filter(policy), pendulum_obs), seed, actions)
    applied = np.array([r["applied"] for r in records])
    assert (~applied).sum(axis=0).tolist() == [2, 2, 2]  # every env autoreset twice, its action ignored
    # the policy acted in some env while another, in the same step, kept a verified command
    fallback = {"brake": "fallback_brake", "slack": "relaxed"}[policy]
    assert any(fallback in r["status"].tolist() and VERIFIED & set(r["status"][r["applied"]].tolist()) for r in records)
    assert any("projected" in r["status"].tolist() for r in records)
    assert_matches_single_env_wrappers(
        records, lambda i: make_pendulum(6)(), lambda: pendulum_filter(policy), pendulum_obs, seed, actions
    )


@pytest.mark.parametrize("policy", ["brake", "slack", "hold"])
def test_the_policy_acts_per_environment(policy):
    """Env 1's bound v ≤ b_1 is infeasible (b_1 < u_min); envs 0 and 2 get exactly the commands
    they get when env 1 is feasible, and env 1 alone the policy's."""
    U = np.array([[1.5], [0.0], [-0.3]])

    def run(bounds):
        bar = FunctionBarrier(h_now=lambda b: 1.0, h_next=lambda b, u: b[0] - u[..., 0], gamma=1.0, name="bound")
        flt = SafetyFilter([bar], [-2.0], [2.0], on_infeasible=policy, backup=[0.0])
        make_obs = [lambda obs, info, b=b: np.array([b]) for b in bounds]  # one observer per env
        env = VectorSafetyFilterWrapper(pendulum_vector(3), flt, make_obs)
        env.reset(seed=0)
        out = [env.step(U)[4]["safety_filter"] for _ in range(2)]
        env.close()
        return out

    for infeasible, feasible in zip(run([0.5, -5.0, 1.0]), run([0.5, 1.0, 1.0])):
        assert infeasible["status"][[0, 2]].tolist() == feasible["status"][[0, 2]].tolist() == ["projected", "passed"]
        np.testing.assert_array_equal(infeasible["command"][[0, 2]], feasible["command"][[0, 2]])
        np.testing.assert_allclose(infeasible["command"][0], [0.5], atol=1e-9)
        assert (
            infeasible["status"][1] == {"brake": "fallback_brake", "slack": "relaxed", "hold": "fallback_hold"}[policy]
        )
        assert infeasible["intervened"].tolist() == [True, True, False]
        assert infeasible["min_margin"][1] < -1.0 and feasible["status"][1] == "passed"
    # brake and hold (nothing held yet, then the backup held) give the backup; slack the least violation
    assert infeasible["command"][1, 0] == pytest.approx(-2.0 if policy == "slack" else 0.0, abs=1e-6)


def test_hold_holds_each_environments_own_last_command():
    """Without autoresets "hold" holds, per env, the env's previous command (as single-env wrappers do)."""
    N, T, seed = 3, 12, 5
    actions = np.random.default_rng(1).uniform(-2.0, 2.0, (T, N, 1))
    records = run_vector(
        VectorSafetyFilterWrapper(pendulum_vector(N), pendulum_filter("hold"), pendulum_obs), seed, actions
    )
    assert any("fallback_hold" in r["status"].tolist() for r in records)
    assert_matches_single_env_wrappers(
        records, lambda i: make_pendulum()(), lambda: pendulum_filter("hold"), pendulum_obs, seed, actions
    )


def test_one_filter_batch_call_per_step():
    flt = pendulum_filter("slack")
    calls = {"batch": 0, "one": 0}
    batch, one = flt.filter_batch, flt.filter

    def counted_batch(*args, **kw):
        calls["batch"] += 1
        assert kw == {"obs_per_row": True} and args[0].shape == (3, 1) and len(args[1]) == 3
        return batch(*args, **kw)

    def counted_one(*args, **kw):
        calls["one"] += 1
        return one(*args, **kw)

    flt.filter_batch, flt.filter = counted_batch, counted_one
    env = VectorSafetyFilterWrapper(pendulum_vector(3, steps=4), flt, pendulum_obs)
    env.reset(seed=0)
    assert calls == {"batch": 0, "one": 0}
    for t in range(1, 11):  # autoreset steps (5, 10) included
        env.step(np.full((3, 1), 1.0))
        assert calls == {"batch": t, "one": 0}


def test_infos_layout_and_next_step_autoreset():
    env = VectorSafetyFilterWrapper(pendulum_vector(2, steps=2), pendulum_filter(), pendulum_obs, info_key="cbf")
    obs, _ = env.reset(seed=1)
    kept = env.barrier_observations
    assert len(kept) == 2 and all(isinstance(k, np.ndarray) for k in kept)
    np.testing.assert_array_equal(kept[1], obs[1].astype(np.float64))
    a = np.array([[0.5], [-2.5]])  # env 1's action lies outside the box: clipped
    obs, _, _, _, infos = env.step(a)
    s = infos["cbf"]
    assert "safety_filter" not in infos and infos["_cbf"].tolist() == [True, True]
    assert s["status"].dtype == object and s["status"].shape == (2,)
    np.testing.assert_array_equal(s["nominal"], a)
    assert s["command"].shape == (2, 1) and s["command"].dtype == np.float64
    np.testing.assert_array_equal(s["command"], env.last_result.u)
    assert s["clipped"].tolist() == [False, True] and s["_clipped"].tolist() == [True, True]
    assert set(s["margin"]) == {"w_max", "w_min", "_w_max", "_w_min"}
    np.testing.assert_allclose(s["min_margin"], np.minimum(s["margin"]["w_max"], s["margin"]["w_min"]))
    assert s["intervened"].tolist() == [x != "passed" for x in s["status"]]
    assert isinstance(s["message"][0], str) and s["message"][0] == env.last_result.message
    np.testing.assert_array_equal(env.barrier_observations[0], obs[0].astype(np.float64))

    ended_on = env.barrier_observations  # what the ending action is filtered against
    terminal, _, _, trunc, infos = env.step(a)  # the second step ends both episodes (max_episode_steps=2)
    assert trunc.tolist() == [True, True] and infos["_cbf"].tolist() == [True, True]
    for i in range(2):  # kept as it is (the terminal observation is not made a barrier observation)
        np.testing.assert_array_equal(env.barrier_observations[i], ended_on[i])
        assert not np.array_equal(terminal[i].astype(np.float64), ended_on[i])
    obs, rewards, term, trunc, infos = env.step(np.full((2, 1), 2.0))  # ignored: both envs reset
    s = infos["cbf"]
    assert infos["_cbf"].tolist() == [False, False] and s["_status"].tolist() == [False, False]
    assert s["status"].tolist() == [None, None] and (s["command"] == 0).all() and not s["intervened"].any()
    assert s["margin"]["_w_max"].tolist() == [False, False]
    assert rewards.tolist() == [0.0, 0.0] and not (term | trunc).any()
    assert env.last_result.u.shape == (2, 1)  # the ignored rows were still filtered, in the same one call
    for i in range(2):  # ... against the observation the ending action was filtered against
        assert env.last_result.h_now["w_max"][i] == pytest.approx(W_MAX - ended_on[i][2], abs=1e-12)
        assert not np.array_equal(ended_on[i], env.barrier_observations[i])
        np.testing.assert_array_equal(env.barrier_observations[i], obs[i].astype(np.float64))
    assert env.step(np.zeros((2, 1)))[4]["_cbf"].tolist() == [True, True]


def test_observers_start_their_episodes_per_environment():
    """Per-env observers are reset when their env starts an episode (reset, autoreset), a shared one
    at a full reset only."""
    log = []

    class Observer:
        def __init__(self, name):
            self.name = name

        def __call__(self, obs, info):
            return np.asarray(obs, dtype=np.float64)

        def reset(self):
            log.append(self.name)

    steps = [2, 3]  # env 0 ends after 2 steps, env 1 after 3
    venv = gym.vector.SyncVectorEnv([make_pendulum(k) for k in steps])
    env = VectorSafetyFilterWrapper(venv, pendulum_filter(), [Observer(0), Observer(1)])
    env.reset(seed=0)
    assert log == [0, 1]
    for _ in range(4):  # env 0 is reset in step 3, env 1 in step 4
        env.step(np.zeros((2, 1)))
    assert log == [0, 1, 0, 1]
    shared = Observer("shared")
    env = VectorSafetyFilterWrapper(
        gym.vector.SyncVectorEnv([make_pendulum(k) for k in steps]), pendulum_filter(), shared
    )
    log.clear()
    env.reset(seed=0)
    for _ in range(4):
        env.step(np.zeros((2, 1)))
    assert log == ["shared"]


def test_same_step_autoreset():
    venv = pendulum_vector(2, steps=2, autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
    env = VectorSafetyFilterWrapper(venv, pendulum_filter(), pendulum_obs)
    env.reset(seed=2)
    env.step(np.zeros((2, 1)))
    obs, _, _, trunc, infos = env.step(np.ones((2, 1)))
    assert trunc.tolist() == [True, True] and infos["_safety_filter"].tolist() == [True, True]
    assert "final_obs" in infos  # obs are already the new episodes'
    for i in range(2):
        np.testing.assert_array_equal(env.barrier_observations[i], obs[i].astype(np.float64))
        assert not np.array_equal(infos["final_obs"][i], obs[i])
    assert env.step(np.ones((2, 1)))[4]["_safety_filter"].tolist() == [True, True]


def test_disabled_autoreset_needs_a_masked_reset():
    venv = pendulum_vector(2, steps=1, autoreset_mode=gym.vector.AutoresetMode.DISABLED)
    seen = [[], []]

    class Observer:
        def __init__(self, i):
            self.i = i

        def __call__(self, obs, info):
            return np.asarray(obs, dtype=np.float64)

        def reset(self):
            seen[self.i].append("reset")

    env = VectorSafetyFilterWrapper(venv, pendulum_filter(), [Observer(0), Observer(1)])
    with pytest.raises(SimulationError, match="reset_mask"):
        env.reset(options={"reset_mask": np.array([True, False])})  # nothing started yet
    env.reset(seed=0)
    assert seen == [["reset"], ["reset"]]
    _, _, _, trunc, _ = env.step(np.zeros((2, 1)))
    assert trunc.all()
    with pytest.raises(SimulationError, match=r"\[0, 1\].*reset_mask"):
        env.step(np.zeros((2, 1)))
    before = env.barrier_observations
    obs, _ = env.reset(options={"reset_mask": np.array([True, False])})
    assert seen == [["reset", "reset"], ["reset"]]
    np.testing.assert_array_equal(env.barrier_observations[0], obs[0].astype(np.float64))
    np.testing.assert_array_equal(env.barrier_observations[1], before[1])
    with pytest.raises(SimulationError, match=r"\[1\]"):
        env.step(np.zeros((2, 1)))
    env.reset(options={"reset_mask": np.array([False, True])})
    assert env.step(np.zeros((2, 1)))[4]["_safety_filter"].all()


def test_bad_actions_and_step_before_reset():
    env = VectorSafetyFilterWrapper(pendulum_vector(2), pendulum_filter(), pendulum_obs)
    with pytest.raises(SimulationError, match="reset"):
        env.step(np.zeros((2, 1)))
    env.reset(seed=0)
    for bad in (np.zeros((2, 2)), np.zeros(2), np.zeros((3, 1)), [["a"], ["b"]]):
        with pytest.raises(InputError, match="actions"):
            env.step(bad)
    with pytest.raises(InputError, match=r"sub-environment\(s\) \[1\]"):
        env.step(np.array([[0.0], [math.nan]]))
    assert env.step(np.zeros((2, 1)))[4]["_safety_filter"].all()  # still usable


def test_bad_arguments():
    venv = pendulum_vector(2)
    with pytest.raises(ConfigError, match="VectorEnv"):
        VectorSafetyFilterWrapper(gym.make("Pendulum-v1"), pendulum_filter(), pendulum_obs)
    with pytest.raises(ConfigError, match="filter_batch"):
        VectorSafetyFilterWrapper(venv, FilterCascade([pendulum_filter()]), pendulum_obs)
    with pytest.raises(ConfigError, match="make_obs"):
        VectorSafetyFilterWrapper(venv, pendulum_filter(), [pendulum_obs])  # 1 for 2 envs
    with pytest.raises(ConfigError, match="make_obs"):
        VectorSafetyFilterWrapper(venv, pendulum_filter(), 42)


def test_async_vector_env_with_an_observer_of_obs_alone():
    N, T, seed = 2, 6, 4
    actions = np.random.default_rng(2).uniform(-2.0, 2.0, (T, N, 1))
    sync = run_vector(VectorSafetyFilterWrapper(pendulum_vector(N), pendulum_filter(), pendulum_obs), seed, actions)
    venv = gym.vector.AsyncVectorEnv([make_pendulum()] * N)
    try:
        with pytest.raises(ConfigError, match="SyncVectorEnv"):  # the default observer needs the sub-envs here
            VectorSafetyFilterWrapper(venv, pendulum_filter())
        asyn = run_vector(VectorSafetyFilterWrapper(venv, pendulum_filter(), pendulum_obs), seed, actions)
    finally:
        venv.close()
    for a, b in zip(sync, asyn):
        np.testing.assert_array_equal(a["command"], b["command"])
        assert a["status"].tolist() == b["status"].tolist()


# ---------------------------------------------------------------------------------------------
# the wrapper on a vector of TerrainEnvs
# ---------------------------------------------------------------------------------------------
def _plane(slope: float) -> HeightMap:
    y = np.arange(51) * 0.02
    return HeightMap(np.tile(slope * y, (101, 1)), 0.02, (0.0, 0.0))  # 2 m × 1 m


def make_terrain_env(slope: float):
    return lambda: TerrainEnv(heightmap=_plane(slope), local_map=LocalMapConfig(size=1.0, resolution=0.02), timeout=0.3)


def tilt_filter() -> SafetyFilter:
    return SafetyFilter([RollPitchBarrier(roll_max=0.2, pitch_max=0.3, gamma=0.5)], (-0.8, -1.5), (1.0, 1.5))


def test_terrain_envs_match_single_env_wrappers():
    """A flat testbed and a side slope (≈ 0.25 rad of roll) side by side: each env's barrier reads its own
    local map through its own EnvObserver, and the commands are the single-env wrapper's."""
    torch.set_num_threads(1)
    slopes, seed, T = (0.0, 0.25), 0, 5  # timeout 0.3 s: 3 steps, the autoreset, 1 more
    actions = np.tile(np.array([0.8, 1.2]), (T, 2, 1))  # driving and turning left: up the slope
    venv = gym.vector.SyncVectorEnv([make_terrain_env(s) for s in slopes])
    env = VectorSafetyFilterWrapper(venv, tilt_filter())
    assert all(isinstance(f, EnvObserver) and f.env is sub for f, sub in zip(env.make_obs, venv.envs))
    env.reset(seed=seed)
    kept = env.barrier_observations
    assert all(isinstance(k, TerrainObservation) for k in kept)
    assert abs(kept[0].state[3]) < 0.01 and kept[1].state[3] > 0.2  # each env's own pose
    prior = env.make_obs[1].prior
    assert prior is not None
    records = run_vector(env, seed, actions, reset=False)
    assert [r["applied"].tolist() for r in records] == [[True, True]] * 3 + [[False, False], [True, True]]
    assert {r["status"][0] for r in records if r["applied"][0]} == {"passed"}
    assert "projected" in [r["status"][1] for r in records]  # on the slope the filter changes the command
    # the autoreset started a new footprint prior (at the same start pose)
    assert env.make_obs[1].prior is not prior
    np.testing.assert_allclose(env.make_obs[1].prior.heights, prior.heights)
    assert_matches_single_env_wrappers(
        records, lambda i: make_terrain_env(slopes[i])(), tilt_filter, None, seed, actions
    )
