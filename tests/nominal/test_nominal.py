"""Nominal controllers: GoalStabilityMPC (MPPI, with and without a barrier) and GoToGoalController.

The plant in the closed loops is the kinodynamic model itself (KinodynamicModel.step at dt = 0.1 s).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from safefilter.barriers import FunctionBarrier
from safefilter.dynamics import HeightField, KinodynamicModel
from safefilter.errors import BarrierError, ConfigError, InputError, TerrainError
from safefilter.nominal import (
    COST_TERMS,
    Controller,
    CostContext,
    CostWeights,
    GoalStabilityMPC,
    GoToGoalController,
    PlanInfo,
    total_cost,
)
from safefilter.nominal.base import terrain_fields
from safefilter.terrain import HeightMap

DT = 0.1
MODEL = KinodynamicModel()


# ----------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def flat() -> HeightMap:
    return HeightMap(np.zeros((121, 121)), 0.05, origin=(-1.5, -3.0))


def _side_slope(deg: float = 25.0) -> HeightMap:
    """Flat floor with a side slope across the straight line y = 0 for x ∈ [0.9, 2.7].

    Heights rise towards −y at tan(deg) for y < 0.3 (plateau below y = −0.3), so the
    straight line drives with a roll of ≈ deg; y > 0.42 (half the track above 0.3) is flat.
    """
    res = 0.02
    xs, ys = np.arange(-0.6, 4.0 + 1e-9, res), np.arange(-1.5, 1.5 + 1e-9, res)
    X, Y = np.meshgrid(xs, ys, indexing="ij")

    def ramp(t):
        t = np.clip(t, 0.0, 1.0)
        return t * t * (3 - 2 * t)

    wx = ramp((X - 0.9) / 0.3) * ramp((2.7 - X) / 0.3)
    return HeightMap(math.tan(math.radians(deg)) * np.clip(0.3 - Y, 0.0, 0.6) * wx, res, origin=(xs[0], ys[0]))


def _start(hf: HeightField, x=0.0, y=0.0, yaw=0.0) -> torch.Tensor:
    t = lambda v: torch.tensor(float(v), dtype=torch.float64)  # noqa: E731
    return MODEL.pose_on_terrain(t(x), t(y), t(yaw), hf)


def _drive(ctrl, hm: HeightMap, goal, *, start=(0.0, 0.0, 0.0), steps=80):
    """Closed loop; returns (commands (N, 2), states (N + 1, 6), infos, steps to done or None)."""
    hf = HeightField(hm, dtype=torch.float64)
    s = _start(hf, *start)
    states, cmds, infos = [s.numpy()], [], []
    for k in range(steps):
        u = ctrl.act(s.numpy(), hm, goal)
        cmds.append(u)
        infos.append(ctrl.last_info)
        if ctrl.last_info.done:
            return np.array(cmds), np.array(states), infos, k
        s = MODEL.step(s, torch.tensor(u, dtype=torch.float64), hf, DT)
        states.append(s.numpy())
    return np.array(cmds), np.array(states), infos, None


class SpeedLimit:
    """Duck-typed barrier (not a Barrier subclass): h = v_lim − v, γ = 1, so the condition is v ≤ v_lim."""

    name = "speed"
    gamma = 1.0

    def __init__(self, v_lim: float) -> None:
        self.v_lim = v_lim
        self.calls = 0

    def h_now(self, obs):
        return self.v_lim

    def h_next(self, obs, u):
        self.calls += 1
        return self.v_lim - u[..., 0]


# ----------------------------------------------------------------------------- costs
def test_cost_terms_exact_values():
    states = torch.zeros(1, 3, 6, dtype=torch.float64)
    states[0, 1, :2] = torch.tensor([1.0, 2.0])
    states[0, 2, :2] = torch.tensor([3.0, -1.0])
    states[0, 1, 3:5] = torch.tensor([0.1, -0.2])
    states[0, 2, 3:5] = torch.tensor([-0.3, 0.05])
    U = torch.tensor([[[1.0, 0.0], [0.5, -1.5]]], dtype=torch.float64)
    w = CostWeights(control=2.0, goal=3.0, stability=0.5, w_x=1.0, w_y=2.0, w_roll=1.0, w_pitch=4.0,
                    stability_scale=0.2, goal_norm="l1")
    ctx = CostContext(goal=torch.tensor([0.0, 0.0], dtype=torch.float64), weights=w,
                      control_scale=torch.tensor([1.0, 1.5], dtype=torch.float64), goal_scale=2.0,
                      extent=(-10.0, 10.0, -10.0, 10.0))
    ctrl = COST_TERMS["control"](states, U, ctx)[0]
    assert ctrl.tolist() == pytest.approx([2.0 * 1.0, 2.0 * math.hypot(0.5, 1.0)])
    goal = COST_TERMS["goal"](states, U, ctx)[0]
    assert goal.tolist() == pytest.approx([3.0 / 2.0 * (1 + 2 * 2), 3.0 / 2.0 * (3 + 2 * 1)])
    stab = COST_TERMS["stability"](states, U, ctx)[0]
    assert stab.tolist() == pytest.approx([0.5 / 0.2 * (0.1 + 4 * 0.2), 0.5 / 0.2 * (0.3 + 4 * 0.05)])
    assert COST_TERMS["off_map"](states, U, ctx)[0].tolist() == [0.0, 0.0]
    total, parts = total_cost(states, U, ctx)
    assert float(total[0]) == pytest.approx(float(ctrl.sum() + goal.sum() + stab.sum()))
    assert set(parts) == set(COST_TERMS)

    l2 = CostWeights(goal=3.0, w_x=1.0, w_y=2.0, goal_norm="l2", terminal=1.0)
    ctx2 = CostContext(goal=ctx.goal, weights=l2, control_scale=ctx.control_scale, goal_scale=2.0, extent=ctx.extent)
    g2 = COST_TERMS["goal"](states, U, ctx2)[0]
    assert g2.tolist() == pytest.approx([1.5 * math.hypot(1, 4), 2 * 1.5 * math.hypot(3, 2)])  # terminal doubles


def test_off_map_cost_counts_states_near_the_edge():
    states = torch.zeros(1, 3, 6)
    states[0, 1, 0] = 0.95  # within 0.3 m of x_max = 1
    states[0, 2, 0] = 0.5
    ctx = CostContext(goal=torch.zeros(2), weights=CostWeights(), control_scale=torch.ones(2), goal_scale=1.0,
                      extent=(-1.0, 1.0, -1.0, 1.0))
    assert COST_TERMS["off_map"](states, torch.zeros(1, 2, 2), ctx)[0].tolist() == [100.0, 0.0]


@pytest.mark.parametrize("kwargs", [dict(goal=-1.0), dict(w_x=float("nan")), dict(control_scale=(1.0, 0.0)),
                                    dict(stability_scale=0.0), dict(goal_norm="l3")])
def test_cost_weights_reject_bad_values(kwargs):
    with pytest.raises(ConfigError):
        CostWeights(**kwargs)


# ----------------------------------------------------------------------------- MPPI: goal reaching
def test_mppi_reaches_goal_on_flat_ground_and_stops(flat):
    ctrl = GoalStabilityMPC(seed=0)
    assert isinstance(ctrl, Controller)
    goal = (2.0, 0.0)
    cmds, states, infos, k = _drive(ctrl, flat, goal, steps=60)
    assert k is not None and k <= 40, "did not reach a goal 2 m ahead within 40 steps (4 s)"
    final = states[-1]
    assert math.hypot(final[0] - goal[0], final[1] - goal[1]) <= 0.1
    assert cmds[-1].tolist() == [0.0, 0.0] and infos[-1].done
    assert cmds[:-1, 0].max() > 0.9  # it cruised near the 1 m/s bound, not crept
    # staying there keeps returning zero
    again = ctrl.plan(final, flat, goal)
    assert again.done and again.command.tolist() == [0.0, 0.0]


def test_mppi_reaches_goal_off_the_heading(flat):
    cmds, states, infos, k = _drive(GoalStabilityMPC(seed=1), flat, (1.5, 1.2), steps=60)
    assert k is not None
    assert math.hypot(states[-1][0] - 1.5, states[-1][1] - 1.2) <= 0.1


def test_plan_info_contents(flat):
    ctrl = GoalStabilityMPC(seed=0, samples=64, horizon=7)
    info = ctrl.plan([0, 0, 0.06, 0, 0, 0], flat, [2.0, 0.0])
    assert isinstance(info, PlanInfo) and ctrl.last_info is info
    assert info.plan.shape == (7, 2) and info.nominal.shape == (7, 2)
    assert info.best_states.shape == (8, 6) and info.mean_states.shape == (8, 6)
    assert info.command.tolist() == info.plan[0].tolist()
    assert info.n_samples == 64 and info.n_rejected == 0 and info.fallback is None and info.barrier_margin is None
    assert info.best_cost == pytest.approx(sum(info.cost_terms.values()), rel=1e-5)
    assert info.mean_cost >= info.best_cost
    assert 0 < info.rollout_time_s <= info.time_s
    assert info.distance == pytest.approx(2.0)
    # the mean rollout is the model's prediction of the plan
    hf = HeightField(flat)
    pred = torch.tensor([0, 0, 0.06, 0, 0, 0], dtype=torch.float32)
    for u in info.plan:
        pred = MODEL.step(pred, torch.tensor(u, dtype=torch.float32), hf, DT)
    np.testing.assert_allclose(info.mean_states[-1], pred.numpy(), atol=1e-5)


# ----------------------------------------------------------------------------- MPPI: determinism, warm start, bounds
def test_same_seed_same_commands(flat):
    runs = []
    for seed in (5, 5, 6):
        cmds, *_ = _drive(GoalStabilityMPC(seed=seed), flat, (2.0, 0.5), steps=6)
        runs.append(cmds)
    np.testing.assert_array_equal(runs[0], runs[1])
    assert not np.array_equal(runs[0], runs[2])
    # reset(seed=...) reproduces the stream on the same instance
    ctrl = GoalStabilityMPC(seed=11)
    a = [ctrl.act([0, 0, 0, 0, 0, 0], flat, (2, 0)) for _ in range(3)]
    ctrl.reset(seed=11)
    b = [ctrl.act([0, 0, 0, 0, 0, 0], flat, (2, 0)) for _ in range(3)]
    np.testing.assert_array_equal(np.array(a), np.array(b))


def test_planner_leaves_global_rng_alone(flat):
    torch.manual_seed(123)
    np.random.seed(123)
    expected_t, expected_n = torch.rand(3), np.random.rand(3)
    torch.manual_seed(123)
    np.random.seed(123)
    GoalStabilityMPC(seed=0, samples=32).act([0, 0, 0, 0, 0, 0], flat, (1, 0))
    GoalStabilityMPC(samples=32).act([0, 0, 0, 0, 0, 0], flat, (1, 0))  # unseeded: OS entropy
    assert torch.equal(torch.rand(3), expected_t) and np.array_equal(np.random.rand(3), expected_n)


def test_warm_start_shifts_the_plan(flat):
    ctrl = GoalStabilityMPC(seed=2)
    first = ctrl.plan([0, 0, 0, 0, 0, 0], flat, (2.0, 0.0))
    assert np.all(first.nominal == 0.0)  # an episode starts from zeros
    shifted = np.concatenate([first.plan[1:], first.plan[-1:]])
    np.testing.assert_array_equal(ctrl.next_nominal, shifted)
    second = ctrl.plan(first.mean_states[1], flat, (2.0, 0.0))
    np.testing.assert_allclose(second.nominal, shifted, atol=1e-7)
    assert np.abs(first.plan).max() > 0.1  # the shift is not trivially zero
    ctrl.reset()
    assert np.all(ctrl.next_nominal == 0.0)


def test_commands_stay_in_the_box(flat):
    rng = np.random.default_rng(0)
    u_min, u_max = (-0.3, -0.7), (0.6, 0.9)
    ctrl = GoalStabilityMPC(seed=3, samples=200, u_min=u_min, u_max=u_max, noise_sigma=(1.0, 2.0))
    for _ in range(25):
        state = [rng.uniform(-1, 2), rng.uniform(-2, 2), 0.0, 0.0, 0.0, rng.uniform(-math.pi, math.pi)]
        info = ctrl.plan(state, flat, rng.uniform(-1.4, 4.4, size=2))
        assert np.all(info.plan >= np.array(u_min) - 1e-7) and np.all(info.plan <= np.array(u_max) + 1e-7)
    default = GoalStabilityMPC(seed=4, samples=200)
    for _ in range(10):
        u = default.act([0, 0, 0, 0, 0, rng.uniform(-3, 3)], flat, rng.uniform(-1.4, 4.4, size=2))
        assert -0.8 <= u[0] <= 1.0 and -1.5 <= u[1] <= 1.5


# ----------------------------------------------------------------------------- MPPI: stability
def test_stability_cost_prefers_the_flat_path():
    hm = _side_slope(25.0)
    goal = (3.4, 0.0)
    out = {}
    for lam3 in (0.0, 1.0):
        ctrl = GoalStabilityMPC(seed=0, weights=CostWeights(stability=lam3))
        _, states, _, k = _drive(ctrl, hm, goal, steps=70)
        assert k is not None, f"lambda3={lam3}: goal not reached"
        out[lam3] = (np.abs(states[:, 3]).mean(), np.abs(states[:, 3]).max(), states[:, 1].max())
    (roll0, max0, y0), (roll1, max1, y1) = out[0.0], out[1.0]
    assert max0 > math.radians(20)  # without the stability cost it drives across the slope
    assert roll1 < 0.3 * roll0 and max1 < 0.5 * max0
    assert y1 > 0.3 > y0  # ... with it, it detours to the flat side


# ----------------------------------------------------------------------------- MPPI: barrier-constrained mode
def test_reject_mode_never_returns_a_violating_command(flat):
    free = GoalStabilityMPC(seed=0)
    free_cmds, *_ = _drive(free, flat, (2.5, 0.0), steps=12)
    assert free_cmds[:, 0].max() > 0.8  # unconstrained, it exceeds the limit

    barrier = SpeedLimit(0.5)
    safe = GoalStabilityMPC(seed=0, barrier=barrier)
    cmds, _, infos, _ = _drive(safe, flat, (2.5, 0.0), steps=12)
    assert barrier.calls > 0
    assert cmds[:, 0].max() <= 0.5
    assert cmds[:, 0].max() > 0.4  # it still drives, at the limit
    for info in infos:
        assert info.barrier_margin >= 0.0 and info.barrier_margin == pytest.approx(0.5 - info.command[0])
    assert max(info.n_rejected for info in infos) > 0


def test_reject_mode_on_the_best_samples_only(flat):
    class Sizes(SpeedLimit):
        def __init__(self, v_max):
            super().__init__(v_max)
            self.sizes = []

        def h_next(self, obs, u):
            self.sizes.append(u.shape[0])
            return super().h_next(obs, u)

    barrier = Sizes(0.5)
    ctrl = GoalStabilityMPC(seed=0, barrier=barrier, barrier_samples=16)
    cmds, _, infos, _ = _drive(ctrl, flat, (2.5, 0.0), steps=12)
    # 16 best + warm start + brake per plan, then one single command for the returned plan
    assert barrier.sizes and max(barrier.sizes) <= 18 and min(barrier.sizes) == 1
    assert cmds[:, 0].max() <= 0.5 and cmds[:, 0].max() > 0.3
    # only the checked samples count: 16 best + rows 0 and 1 (fewer where they coincide) ...
    plans = [info for info in infos if not info.done]
    assert all(3 <= info.n_checked <= 18 and info.n_samples == 800 for info in plans)
    assert all(0 <= info.n_rejected <= info.n_checked for info in plans)
    # ... and the other 782 are not rejected: the planner accepted checked samples on every step
    assert not any(info.all_rejected for info in plans) and all(info.fallback is None for info in plans)
    # the limit bites: some checked samples exceed 0.5 m/s and are rejected on some step
    assert max(info.n_rejected for info in plans) > 0


def test_all_rejected_counts_only_checked_samples(flat):
    """Every checked sample violates (v ≤ −1 is outside the box): all rejected, 782 unchecked not counted."""
    never = FunctionBarrier(h_now=lambda obs: 0.0, h_next=lambda obs, u: -1.0 - u[..., 0], gamma=1.0, name="never")
    info = GoalStabilityMPC(seed=0, barrier=never, barrier_samples=16).plan([0, 0, 0, 0, 0, 0], flat, (2.0, 0.0))
    assert 3 <= info.n_checked <= 18 and info.n_rejected == info.n_checked and info.all_rejected
    # the safest checked sample: the lowest v among them, the zero rows (warm start and brake at rest)
    assert info.fallback == "safest" and info.command[0] == 0.0 and info.barrier_margin == pytest.approx(-1.0)
    # one acceptable checked sample (the brake row, v = 0 ≤ 0) and the step is not all-rejected
    stop_ok = FunctionBarrier(h_now=lambda obs: 0.0, h_next=lambda obs, u: -u[..., 0].abs(), gamma=1.0, name="stop")
    info = GoalStabilityMPC(seed=0, barrier=stop_ok, barrier_samples=16).plan([0, 0, 0, 0, 0, 0], flat, (2.0, 0.0))
    assert not info.all_rejected and info.n_rejected < info.n_checked and info.fallback is None
    assert info.command.tolist() == [0.0, 0.0]
    # without a barrier nothing is checked
    info = GoalStabilityMPC(seed=0, samples=16).plan([0, 0, 0, 0, 0, 0], flat, (2.0, 0.0))
    assert (info.n_checked, info.n_rejected, info.all_rejected) == (0, 0, False)


def test_all_rejected_fallbacks_are_the_policies():
    from safefilter.nominal import ALL_REJECTED_FALLBACKS, ALL_REJECTED_POLICIES

    assert set(ALL_REJECTED_POLICIES) == ALL_REJECTED_FALLBACKS


def test_reject_mode_with_library_function_barrier(flat):
    b = FunctionBarrier(h_now=lambda obs: 1.0, h_next=lambda obs, u: 0.7 - u[..., 0] - 0.2 * u[..., 1].abs(),
                        gamma=0.5, name="fb")
    # condition: 0.7 − v − 0.2|ω| ≥ 0.5
    ctrl = GoalStabilityMPC(seed=1, barrier=b)
    cmds, *_ = _drive(ctrl, flat, (2.0, 0.8), steps=10)
    assert np.all(0.7 - cmds[:, 0] - 0.2 * np.abs(cmds[:, 1]) >= 0.5 - 1e-12)
    assert cmds[:, 0].max() > 0.1


def test_non_convex_barrier_falls_back_to_an_accepted_sample(flat):
    # safe only while turning: |ω| ≥ 0.3 — the weighted mean of accepted samples (turning left or
    # right) lands in the gap when the weights are flat (high temperature); the planner must then
    # return an accepted sample instead
    b = FunctionBarrier(h_now=lambda obs: 1.0, h_next=lambda obs, u: u[..., 1].abs() - 0.3, gamma=1.0, name="turn")
    ctrl = GoalStabilityMPC(seed=0, barrier=b, temperature=1e3)
    cmds, _, infos, _ = _drive(ctrl, flat, (2.5, 0.0), steps=12)
    assert np.all(np.abs(cmds[:, 1]) >= 0.3)
    assert any(info.fallback == "best_sample" for info in infos)


def test_all_rejected_policies(flat):
    # never satisfiable; the margin is largest for v closest to 0.3
    impossible = FunctionBarrier(h_now=lambda obs: 0.0, h_next=lambda obs, u: -1.0 - (u[..., 0] - 0.3).abs(),
                                 gamma=1.0, name="never")
    safest = GoalStabilityMPC(seed=0, samples=300, barrier=impossible, on_all_rejected="safest")
    info = safest.plan([0, 0, 0, 0, 0, 0], flat, (2.0, 0.0))
    assert info.fallback == "safest" and info.n_rejected == info.n_checked == 300 and info.all_rejected
    assert info.barrier_margin == pytest.approx(-1.0 - abs(info.command[0] - 0.3))
    assert abs(info.command[0] - 0.3) < 0.05  # the best of 300 samples around 0 with σ_v = 0.2
    brake = GoalStabilityMPC(seed=0, barrier=impossible, on_all_rejected="brake")
    info = brake.plan([0, 0, 0, 0, 0, 0], flat, (2.0, 0.0))
    assert info.fallback == "brake" and info.command.tolist() == [0.0, 0.0]
    assert info.barrier_margin == pytest.approx(-1.3)


def test_penalty_mode_is_soft(flat):
    ctrl = GoalStabilityMPC(seed=0, barrier=SpeedLimit(0.5), barrier_mode="penalty")
    cmds, _, infos, _ = _drive(ctrl, flat, (2.5, 0.0), steps=12)
    assert cmds[:, 0].max() <= 0.55  # steered by the penalty ...
    assert all(info.n_rejected == 0 for info in infos)  # ... without rejecting anything
    assert all(info.n_checked == 800 for info in infos if not info.done)


def test_barrier_observation_sources(flat):
    seen = []

    class Recorder(SpeedLimit):
        def h_now(self, obs):
            seen.append(obs)
            return self.v_lim

    ctrl = GoalStabilityMPC(seed=0, samples=16, barrier=Recorder(1.0))
    ctrl.plan([0.1, 0.2, 0, 0, 0, 0], flat, (2, 0))
    np.testing.assert_array_equal(seen[-1], [0.1, 0.2, 0, 0, 0, 0])
    ctrl.plan([0, 0, 0, 0, 0, 0], flat, (2, 0), obs={"patch": 1})
    assert seen[-1] == {"patch": 1}
    ctrl = GoalStabilityMPC(seed=0, samples=16, barrier=Recorder(1.0),
                            barrier_obs=lambda s, hf: ("built", float(s[0]), type(hf).__name__))
    ctrl.plan([0.5, 0, 0, 0, 0, 0], flat, (2, 0))
    assert seen[-1] == ("built", 0.5, "HeightField")


def test_barrier_errors_are_wrapped(flat):
    class Raising(SpeedLimit):
        def h_next(self, obs, u):
            raise RuntimeError("boom")

    class WrongShape(SpeedLimit):
        def h_next(self, obs, u):
            return torch.zeros(3)

    class NaNNow(SpeedLimit):
        def h_now(self, obs):
            return float("nan")

    for bad, msg in ((Raising(1.0), "boom"), (WrongShape(1.0), "shape"), (NaNNow(1.0), "non-finite")):
        with pytest.raises(BarrierError, match=msg):
            GoalStabilityMPC(seed=0, samples=16, barrier=bad).plan([0, 0, 0, 0, 0, 0], flat, (2, 0))


def test_nan_barrier_values_count_as_violations(flat):
    b = FunctionBarrier(h_now=lambda obs: 1.0, h_next=lambda obs, u: torch.where(u[..., 0] > 0.2, float("nan"), 1.0),
                        gamma=1.0, name="nan")
    info = GoalStabilityMPC(seed=0, barrier=b).plan([0, 0, 0, 0, 0, 0], flat, (2.0, 0.0))
    assert info.n_rejected > 0 and info.command[0] <= 0.2


# ----------------------------------------------------------------------------- MPPI: input checks
def test_bad_inputs_raise_library_errors(flat):
    ctrl = GoalStabilityMPC(seed=0, samples=16)
    with pytest.raises(InputError, match="state"):
        ctrl.act([0, 0, 0], flat, (1, 0))
    with pytest.raises(InputError, match="finite"):
        ctrl.act([0, 0, 0, float("nan"), 0, 0], flat, (1, 0))
    with pytest.raises(InputError, match="goal"):
        ctrl.act([0, 0, 0, 0, 0, 0], flat, (1, float("inf")))
    with pytest.raises(TerrainError):
        ctrl.act([0, 0, 0, 0, 0, 0], np.zeros((5, 5)), (1, 0))


@pytest.mark.parametrize(
    "kwargs",
    [dict(horizon=0), dict(samples=2), dict(dt=0.0), dict(temperature=-1.0), dict(noise_sigma=(0.2, -0.1)),
     dict(u_min=(0.1, -1.0)), dict(u_min=(1.0, 0.0), u_max=(0.5, 1.0)), dict(barrier_mode="clip"),
     dict(on_all_rejected="panic"), dict(barrier=object()), dict(noise_correlation=1.0),
     dict(barrier=SpeedLimit(1.0), barrier_obs=3), dict(seed=1.5), dict(weights={"goal": 1})],
)
def test_bad_config_raises(kwargs):
    with pytest.raises(ConfigError):
        GoalStabilityMPC(**kwargs)


def test_bad_gamma_raises():
    b = SpeedLimit(1.0)
    b.gamma = 0.0
    with pytest.raises(ConfigError, match="gamma"):
        GoalStabilityMPC(barrier=b)


def test_height_field_cache_reuses_per_map(flat):
    cache = terrain_fields(torch.float32)
    a = cache(flat)
    assert cache(flat) is a
    other = HeightMap(np.zeros((4, 4)), 0.1)
    assert cache(other) is not a
    hf = HeightField(flat)
    assert cache(hf) is hf


# ----------------------------------------------------------------------------- GoToGoalController
def test_go_to_goal_exact_commands():
    c = GoToGoalController()
    kappa_left = math.tan(c.robot.steer_max) / c.robot.wheelbase
    # straight ahead: v proportional to the distance, capped, at least v_creep
    assert c.act([0, 0, 0, 0, 0, 0], None, (0.5, 0.0)).tolist() == pytest.approx([0.5, 0.0])
    assert c.act([0, 0, 0, 0, 0, 0], None, (3.0, 0.0)).tolist() == pytest.approx([1.0, 0.0])
    assert c.act([0, 0, 0, 0, 0, 0], None, (0.12, 0.0)).tolist() == pytest.approx([0.15, 0.0])
    # pure pursuit: κ = 2 sin α / d = 2 · 0.5 / 1.25 through (1, 0.5)
    assert c.act([0, 0, 0, 0, 0, 0], None, (1.0, 0.5)).tolist() == pytest.approx([1.0, 0.8])
    # goal far behind: full-lock left turn at turn speed
    assert c.act([0, 0, 0, 0, 0, 0], None, (-2.0, 0.1)).tolist() == pytest.approx([0.4, 0.4 * kappa_left])
    # inside the turning circle: reverse straight
    assert c.act([0, 0, 0, 0, 0, 0], None, (0.1, 0.4)).tolist() == pytest.approx([-0.3, 0.0])
    # done within the tolerance
    u = c.act([1.0, 1.0, 0, 0, 0, 2.0], None, (1.05, 1.05))
    assert u.tolist() == [0.0, 0.0] and c.last_info.done


@pytest.mark.parametrize("goal", [(2.0, 0.0), (1.5, 1.0), (-1.0, 0.3), (0.3, 0.5), (0.0, 1.6)])
def test_go_to_goal_closed_loop(flat, goal):
    _, states, _, k = _drive(GoToGoalController(), flat, goal, steps=200)
    assert k is not None
    assert math.hypot(states[-1][0] - goal[0], states[-1][1] - goal[1]) <= 0.1


def test_go_to_goal_bad_config():
    with pytest.raises(ConfigError):
        GoToGoalController(k_v=0.0)
    with pytest.raises(ConfigError):
        GoToGoalController(v_creep=2.0, v_max=1.0)
    with pytest.raises(ConfigError):
        GoToGoalController(u_min=(1.0, 0.0), u_max=(0.0, 1.0))
