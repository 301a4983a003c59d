"""GoalStabilityMPC on a learned forward model (the benchmark's ``tal``): batched rollout, dt check, one plan."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from safefilter.dynamics import HeightField, KinodynamicModel, LearnedDynamicsConfig, LearnedKinodynamicModel, rollout
from safefilter.dynamics.learned import ForwardDynamicsNet
from safefilter.errors import ConfigError, InputError
from safefilter.nominal import GoalStabilityMPC
from safefilter.terrain import HeightMap
from safefilter.terrain.generate import TRAIN_SEEDS, generate


def _bumps(n: int = 200, res: float = 0.02) -> HeightMap:
    x = np.arange(n) * res
    X, Y = np.meshgrid(x, x, indexing="ij")
    return HeightMap(0.03 * np.sin(2.0 * X) * np.cos(1.5 * Y), res)


def _untrained(seed: int = 0) -> LearnedKinodynamicModel:
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return LearnedKinodynamicModel(ForwardDynamicsNet(LearnedDynamicsConfig()))


class _Counting:
    """Delegates ``step`` to a model and records each call's (state shape, u shape)."""

    def __init__(self, model):
        self.model = model
        self.config = model.config
        self.calls: list[tuple[tuple, tuple]] = []

    def step(self, state, u, terrain, dt):
        self.calls.append((tuple(state.shape), tuple(u.shape)))
        return self.model.step(state, u, terrain, dt)


def test_rollout_calls_the_learned_model_once_per_step_for_all_samples():
    hm = _bumps()
    model = _Counting(_untrained())
    K, T = 7, 4
    g = torch.Generator().manual_seed(0)
    U = torch.stack([0.5 + 0.2 * torch.randn(K, T, generator=g), 0.4 * torch.randn(K, T, generator=g)], -1)
    s0 = torch.tensor([1.5, 2.0, 0.0, 0.0, 0.0, 0.3])
    states = rollout(model, s0, U, hm, 0.1, grad=False)
    assert states.shape == (K, T + 1, 6) and states.dtype == U.dtype
    assert len(model.calls) == T  # one batched call per horizon step
    assert model.calls[0] == ((6,), (K, 2))  # the one start state: one terrain patch
    assert all(c == ((K, 6), (K, 2)) for c in model.calls[1:])
    torch.testing.assert_close(states[:, 0], s0.expand(K, 6))
    # the batch is the per-sample answer: sample 3 alone gives the same states
    one = rollout(model.model, s0, U[3:4], hm, 0.1, grad=False)
    torch.testing.assert_close(states[3], one[0], atol=1e-5, rtol=1e-5)
    assert torch.isfinite(states).all()


def test_rollout_of_a_duck_typed_step_model_matches_the_analytic_path():
    hm = _bumps()
    kin = KinodynamicModel()

    class Wrapped:  # the analytic model seen through its public step only
        def step(self, state, u, terrain, dt):
            return kin.step(state, u, terrain, dt)

    U = torch.tensor(
        [[[0.6, 0.2], [0.6, 0.3], [0.5, -0.1]], [[0.2, -0.4], [0.3, 0.0], [0.0, 0.0]]], dtype=torch.float64
    )
    hf = HeightField(hm, dtype=torch.float64)
    s0 = kin.pose_on_terrain(*(torch.tensor(v, dtype=torch.float64) for v in (1.5, 2.0, 0.3)), hf)
    torch.testing.assert_close(rollout(Wrapped(), s0, U, hf, 0.1), rollout(kin, s0, U, hf, 0.1))
    with pytest.raises(InputError, match="step"):
        rollout(object(), s0, U, hf, 0.1)


def test_learned_model_dt_mismatch_is_a_config_error_naming_both():
    model = _untrained()
    with pytest.raises(ConfigError, match=r"0\.1 s.*0\.05"):
        GoalStabilityMPC(model, dt=0.05, samples=8, horizon=3, seed=0)
    with pytest.raises(ConfigError, match=r"0\.1 s.*0\.2"):
        rollout(model, torch.zeros(6), torch.zeros(2, 3, 2), _bumps(), 0.2)
    with pytest.raises(ConfigError, match="KinodynamicModel or have a batched step"):
        GoalStabilityMPC(model=object())
    GoalStabilityMPC(model, dt=0.1, samples=8, horizon=3, seed=0)  # the model's own period is fine


def test_planner_with_a_learned_model_plans_and_counts_its_calls():
    hm = _bumps()
    model = _Counting(_untrained())
    ctrl = GoalStabilityMPC(model, samples=9, horizon=3, seed=1, predict_plan=False)
    info = ctrl.plan([1.0, 2.0, 0.0, 0.0, 0.0, 0.0], hm, (3.0, 2.0))
    assert len(model.calls) == 3 and model.calls[0][1] == (9, 2)  # no extra rollout of the plan
    assert info.n_samples == 9 and info.mean_states is None and info.best_states.shape == (4, 6)
    assert np.isfinite(info.command).all()
    assert (np.array(ctrl.u_min) <= info.command).all() and (info.command <= np.array(ctrl.u_max)).all()
    ctrl_p = GoalStabilityMPC(model, samples=9, horizon=3, seed=1)  # default: the plan is rolled out too
    info_p = ctrl_p.plan([1.0, 2.0, 0.0, 0.0, 0.0, 0.0], hm, (3.0, 2.0))
    assert len(model.calls) == 3 + 3 + 3 and info_p.mean_states.shape == (4, 6)
    np.testing.assert_array_equal(info_p.command, info.command)  # same seed, same samples, same answer
    with pytest.raises(ConfigError, match="predict_plan"):
        GoalStabilityMPC(predict_plan=1)


def test_tal_builds_and_plans_a_step_on_a_generated_training_testbed():
    from safefilter.eval.planners import TAL_HORIZON, TAL_SAMPLES, PlannerContext, build_planner, planner_available

    why = planner_available("tal")
    if why is not None:
        pytest.skip(f"no shipped learned dynamics here: {why}")
    seed = 3
    assert seed in TRAIN_SEEDS
    tb = generate("low", seed=seed)
    ctrl, filt = build_planner("tal", PlannerContext(seed=5))
    assert filt is None and isinstance(ctrl, GoalStabilityMPC)
    assert isinstance(ctrl.model, LearnedKinodynamicModel) and ctrl.model.config.dt == ctrl.dt == 0.1
    assert (ctrl.samples, ctrl.horizon, ctrl.barrier) == (TAL_SAMPLES, TAL_HORIZON, None)
    hf = HeightField(tb.heightmap)
    x, y, yaw = tb.start
    s = KinodynamicModel().pose_on_terrain(torch.tensor(x), torch.tensor(y), torch.tensor(yaw), hf)
    info = ctrl.plan(s.numpy(), tb.heightmap, tb.goal)
    assert not info.done and info.n_samples == TAL_SAMPLES and np.isfinite(info.command).all()
    assert info.best_states.shape == (TAL_HORIZON + 1, 6) and np.isfinite(info.best_states).all()
    assert info.command[0] > 0.0  # the testbeds start the robot facing the goal
    with pytest.raises(ConfigError, match="0.05"):
        build_planner("tal", PlannerContext(seed=5, dt=0.05))
