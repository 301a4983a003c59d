"""WMVCTPlanner: the WM-VCT-style tree search baseline."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from safefilter.dynamics import HeightField, KinodynamicModel
from safefilter.errors import ConfigError
from safefilter.nominal import WMVCTPlanner
from safefilter.robot import V4W
from safefilter.terrain import HeightMap

RES = 0.02


@pytest.fixture(autouse=True)
def _one_thread():
    """The tree is one big batch: on a shared 2-core machine two torch threads are ~10× slower than one."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)
SLOPE = math.radians(25.0)


def _side_slope_map(sign: float) -> HeightMap:
    """4 m × 3 m, y ∈ [−1.5, 1.5]: flat for sign·y ≤ 0, a 25° side slope rising with sign·y > 0."""
    x = np.arange(0, 201) * RES
    y = -1.5 + np.arange(0, 151) * RES
    h = np.tan(SLOPE) * np.maximum(sign * y, 0.0)
    return HeightMap(np.broadcast_to(h[None, :], (x.size, y.size)).copy(), RES, (0.0, -1.5))


def _flat_map() -> HeightMap:
    return HeightMap(np.zeros((201, 151)), RES, (0.0, -1.5))


def test_tree_shape_and_commands():
    p = WMVCTPlanner()
    assert p.n_leaves == 11**5
    assert len(p.steering) == 11 and p.steering[5] == 0.0
    assert p.steering[-1] == pytest.approx(min(-V4W.steer_min, V4W.steer_max))
    np.testing.assert_allclose(p.yaw_rates, 0.4 * np.tan(p.steering) / V4W.wheelbase)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_picks_the_flat_branch_over_the_tilted_one(sign):
    """Straight ahead, the left (sign=+1) or right wheels ride up a 25° slope: the tree steers to the flat side."""
    hm = _side_slope_map(sign)
    p = WMVCTPlanner()
    state = np.array([0.5, 0.0, 0.06, 0.0, 0.0, 0.0])
    goal = (3.5, 0.0)
    info = p.plan(state, hm, goal)
    assert info.command[0] == pytest.approx(0.4)
    assert np.sign(info.command[1]) == -sign  # away from the slope
    assert info.cost_terms["tilt"] == 0.0  # the chosen branch stays below 10°

    # the all-straight branch: roll atan(tan25° · 0.12 / 0.24) at each of its 5 scored poses (exact bilinear:
    # the contacts sit on grid lines at y = ±0.12 m), charged above 10°
    cost, leaves = p.branch_costs(state, hm, goal)
    straight = cost[(5,) * 5]
    roll = math.atan(0.5 * math.tan(SLOPE))  # left contacts tan25°·0.12 m up, over the 0.24 m track
    expected_tilt = 10.0 * 5 * (roll - math.radians(10.0))
    expected_goal = 3.0 - 5 * 0.5 * 0.4  # closest approach: the last pose, 1 m ahead
    assert straight == pytest.approx(expected_goal + expected_tilt, rel=1e-5)
    assert cost.min() < straight
    assert leaves.shape == (11**5, 6)


def test_without_tilt_cost_it_drives_straight():
    p = WMVCTPlanner(tilt_weight=0.0)
    info = p.plan(np.array([0.5, 0.0, 0.06, 0.0, 0.0, 0.0]), _side_slope_map(1.0), (3.5, 0.0))
    assert info.command[1] == 0.0


def test_drives_to_a_goal_on_flat_ground_with_the_model_as_plant():
    hm = _flat_map()
    hf = HeightField(hm, dtype=torch.float64)
    model = KinodynamicModel()
    p = WMVCTPlanner()
    goal = np.array([1.6, 0.35])
    s = model.pose_on_terrain(torch.tensor(0.4), torch.tensor(0.0), torch.tensor(0.0), hf)
    reached = None
    for k in range(80):
        u = p.act(s.numpy(), hm, goal)
        if p.last_info.done:
            reached = k
            break
        assert u[0] == pytest.approx(0.4)
        s = model.step(s, torch.as_tensor(u), hf, 0.1)
    assert reached is not None, f"not at the goal after 80 steps: {s.numpy()[:2]}"
    assert math.hypot(*(s.numpy()[:2] - goal)) <= 0.1
    # 1.25 m straight-line distance, less the 0.1 m tolerance, at 0.04 m per step is 29 steps; the arc adds a few
    assert 29 <= reached <= 45


def test_done_within_tolerance_and_config_errors():
    p = WMVCTPlanner(depth=2)
    info = p.plan(np.array([1.0, 0.0, 0.06, 0, 0, 0]), _flat_map(), (1.05, 0.0))
    assert info.done and np.array_equal(info.command, np.zeros(2))
    for kwargs in ({"n_steering": 1}, {"depth": 0}, {"speed": 0.0}, {"tilt_weight": -1.0},
                   {"n_steering": 101, "depth": 5}, {"substeps": 0}):
        with pytest.raises(ConfigError):
            WMVCTPlanner(**kwargs)
