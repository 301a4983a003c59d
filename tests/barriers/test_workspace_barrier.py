"""The geofence barrier: exact values, gradients, the speed cap it implies, composition in a filter."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from safefilter import SafetyFilter
from safefilter.barriers import TerrainObservation, WorkspaceBarrier
from safefilter.errors import ConfigError, InputError
from safefilter.terrain import HeightMap

BOUNDS = (0.0, 5.0, 0.0, 3.0)


def _obs(x, y, yaw, dt=0.1):
    state = np.array([x, y, 0.06, 0.0, 0.0, yaw])
    return TerrainObservation(state, HeightMap(np.zeros((20, 20)), 0.25), dt=dt)


def test_values_are_the_distance_to_the_nearest_edge():
    bar = WorkspaceBarrier(BOUNDS)
    assert bar.h_now(_obs(0.4, 1.5, 0.0)) == pytest.approx(0.4)
    assert bar.h_now(_obs(2.5, 2.9, 0.0)) == pytest.approx(0.1)
    assert bar.h_now(_obs(-0.2, 1.5, 0.0)) == pytest.approx(-0.2)  # outside: negative
    # one Euler step of 0.1 s backwards at 1 m/s facing +x: 0.1 m closer to the rear edge
    h = bar.h_next(_obs(0.4, 1.5, 0.0), torch.tensor([-1.0, 0.7], dtype=torch.float64))
    assert float(h) == pytest.approx(0.3)
    # unicycle states work with an explicit dt
    fence = WorkspaceBarrier(BOUNDS, dt=0.5)
    assert float(fence.h_next(np.array([4.0, 1.5, 0.0]), torch.tensor([1.0, 0.0]))) == pytest.approx(0.5)  # x → 4.5


def test_gradcheck_and_omega_free():
    bar = WorkspaceBarrier(BOUNDS)
    obs = _obs(0.4, 1.2, 0.3)
    u = torch.tensor([-0.5, 0.4], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda u: bar.h_next(obs, u), (u,))
    (g,) = torch.autograd.grad(bar.h_next(obs, u), u)
    assert g[1] == 0.0 and g[0] == pytest.approx(0.1 * math.cos(0.3))


def test_filter_caps_reversing_towards_the_edge_and_keeps_the_robot_inside():
    bar = WorkspaceBarrier(BOUNDS, gamma=0.5)
    flt = SafetyFilter([bar], (-0.8, -1.5), (1.0, 1.5))
    x = 0.3
    for _ in range(30):  # a controller that insists on full reverse
        res = flt.filter(np.array([-0.8, 0.0]), _obs(x, 1.5, 0.0))
        # the condition caps the reverse speed at γ·h/dt
        assert -res.u[0] <= 0.5 * x / 0.1 + 1e-9
        x += 0.1 * res.u[0]
        assert x > -1e-9  # never past the edge (up to the QP tolerance)
    assert x < 0.01  # it approached the edge, ever more slowly
    # forward commands pass untouched
    assert flt.filter(np.array([0.6, 0.3]), _obs(0.3, 1.5, 0.0)).u.tolist() == pytest.approx([0.6, 0.3])


@pytest.mark.parametrize("bounds", [(0, 1, 0), (1, 0, 0, 1), (0, 1, 0, float("nan"))])
def test_bad_config_and_input(bounds):
    with pytest.raises(ConfigError, match="bounds"):
        WorkspaceBarrier(bounds)
    with pytest.raises(ConfigError, match="dt"):
        WorkspaceBarrier(BOUNDS, dt=0.0)
    with pytest.raises(InputError, match="dt is needed"):
        WorkspaceBarrier(BOUNDS).h_now(np.array([1.0, 1.0, 0.0]))
    with pytest.raises(InputError, match="shape"):
        WorkspaceBarrier(BOUNDS, dt=0.1).h_now(np.zeros(4))


@pytest.mark.parametrize("relaxable", [False, True])
def test_slack_policy_never_relaxes_a_hard_geofence(relaxable):
    """A learned-barrier stand-in that wants full reverse, against the geofence 0.05 m ahead of the rear edge."""
    from safefilter.barriers import FunctionBarrier
    from safefilter.filter import FilterStatus

    wants_reverse = FunctionBarrier(lambda obs: -0.1, lambda obs, u: -u[..., 0] - 0.5, gamma=0.1, name="reverse")
    fence = WorkspaceBarrier(BOUNDS, gamma=0.5, relaxable=relaxable)
    flt = SafetyFilter([wants_reverse, fence], (-0.8, -1.5), (1.0, 1.5), on_infeasible="slack")
    res = flt.filter(np.array([0.5, 0.0]), _obs(0.05, 1.5, 0.0))
    assert res.status is FilterStatus.RELAXED
    # the fence's condition caps reversing at γ·h/dt = 0.25 m/s; "reverse" asks for v ≤ −0.41
    if not relaxable:
        assert res.margin["workspace"] >= -1e-6 and res.u[0] >= -0.25 - 1e-6
        assert res.margin["reverse"] < 0  # the soft row took all the violation
    else:
        assert res.margin["workspace"] < -1e-3  # one shared slack: both rows give way


def _corner_soft_barrier():
    """The issue's soft barrier: already unsafe (h_now = −0.1) and asks for v ≥ 1.2 (above the box).

    At the map centre (x = 2.5, where the tests warm the filter up) it is satisfied by any command.
    """
    from safefilter.barriers import FunctionBarrier

    def centre(obs):
        return obs.state[0] == 2.5

    return FunctionBarrier(
        h_now=lambda obs: 1.0 if centre(obs) else -0.1,
        h_next=lambda obs, u: u[..., 0] * 0.0 + 1.0 if centre(obs) else u[..., 0] - 1.2,
        gamma=0.1, name="speed",
    )


def _flat_obs(x, y, yaw):
    state = np.array([x, y, 0.06, 0.0, 0.0, yaw])
    return TerrainObservation(state, HeightMap(np.zeros((12, 20)), 0.25), dt=0.1)  # a flat 5 × 3 m map


def test_slack_never_breaks_the_hard_fence_near_a_corner():
    """Issue repro: near the (0, 0) corner, facing out of it, a soft barrier that demands speed.

    Before the fix the slack policy returned RELAXED with u = (1.0, 0.5), 5 cm outside the fence
    (only the last linearization's rows were hard and nobody checked the fence at the answer).
    """
    from safefilter.filter import FilterStatus

    fence = WorkspaceBarrier(BOUNDS, gamma=0.5)
    flt = SafetyFilter([fence, _corner_soft_barrier()], (-0.8, -1.5), (1.0, 1.5), on_infeasible="slack")
    obs = _flat_obs(0.04, 0.045, math.atan2(-0.98, -0.2))
    res = flt.filter(np.array([0.0, 0.5]), obs)
    assert res.margin["workspace"] >= -1e-6, res.message
    # the predicted position stays inside the fence
    x, y, yaw = 0.04, 0.045, math.atan2(-0.98, -0.2)
    px, py = x + 0.1 * res.u[0] * math.cos(yaw), y + 0.1 * res.u[0] * math.sin(yaw)
    assert px >= -1e-6 and py >= -1e-6
    if res.status is FilterStatus.FALLBACK_BRAKE:
        assert "hard barrier 'workspace'" in res.message or "braking" in res.message


@pytest.mark.parametrize("policy", ["brake", "slack", "hold", "raise"])
@pytest.mark.parametrize("soft", [False, True], ids=["fence", "fence+speed"])
@pytest.mark.parametrize("batch", [False, True])
def test_no_policy_leaves_the_fence_when_standing_still_would_not(policy, soft, batch):
    """Hundreds of random poses within ~10 cm of the fence's corners and edges, any heading,
    nominal commands anywhere in the box, every infeasibility policy; the fence alone, and with a
    soft barrier that demands more speed than the box allows (so every QP is infeasible and the
    policy decides). The returned command never takes the robot out of the fence — the predicted
    position per the barrier's own model (one Euler step of dt along the heading) — where standing
    still (the backup command) keeps it in; "raise" may raise InfeasibleError instead of answering."""
    from safefilter.errors import InfeasibleError

    rng = np.random.default_rng(100 + 10 * soft + batch)
    fence = WorkspaceBarrier(BOUNDS, gamma=0.5)
    lo, hi = np.array([-0.8, -1.5]), np.array([1.0, 1.5])
    corners = np.array([[0.0, 0.0], [5.0, 0.0], [0.0, 3.0], [5.0, 3.0]])
    n = 300
    near = np.where(
        rng.random(n)[:, None] < 0.5,
        corners[rng.integers(0, 4, n)] + rng.uniform(-0.12, 0.12, (n, 2)),  # corners
        np.column_stack([rng.uniform(0, 5, n), rng.choice([0.0, 3.0], n)]) + rng.uniform(-0.1, 0.1, (n, 2)),
    )
    near[: n // 6] = np.column_stack([rng.choice([0.0, 5.0], n // 6), rng.uniform(0, 3, n // 6)])  # the x edges
    near[: n // 6, 0] += rng.uniform(-0.1, 0.1, n // 6)
    pts = np.clip(near, [0.001, 0.001], [4.999, 2.999])  # inside: standing still keeps the robot in
    yaws = rng.uniform(-math.pi, math.pi, n)
    u_noms = rng.uniform(lo, hi, (n, 2))
    barriers = [fence, _corner_soft_barrier()] if soft else [fence]
    flt = SafetyFilter(barriers, lo, hi, on_infeasible=policy)
    assert np.all(flt.backup == 0.0)  # the backup command is standing still
    answered = raised = 0
    for i in range(n):
        obs = _flat_obs(pts[i, 0], pts[i, 1], yaws[i])
        assert float(fence.h_next(obs, torch.zeros(2, dtype=torch.float64))) > 0  # standing still stays in
        try:
            if batch:
                res = flt.filter_batch(u_noms[i : i + 1], obs)
                u, margin = res.u[0], float(res.margin["workspace"][0])
            else:
                # "hold" gets a last command from the map centre (one the fence may not allow here)
                warm = flt.filter(rng.uniform(lo, hi), _flat_obs(2.5, 1.5, 0.0))
                assert warm.status.value == "passed"
                res = flt.filter(u_noms[i], obs)
                u, margin = res.u, res.margin["workspace"]
        except InfeasibleError:
            assert policy == "raise"
            raised += 1
            continue
        answered += 1
        assert np.all(u >= lo - 1e-9) and np.all(u <= hi + 1e-9)
        # the barrier's own prediction of the next position, and the same by hand
        h_next = float(fence.h_next(obs, torch.as_tensor(u, dtype=torch.float64)))
        px = pts[i, 0] + 0.1 * u[0] * math.cos(yaws[i])
        py = pts[i, 1] + 0.1 * u[0] * math.sin(yaws[i])
        assert margin >= -1e-6 and h_next >= -1e-6, (i, pts[i], yaws[i], u, getattr(res, "message", ""))
        assert 0 <= px + 1e-6 and px <= 5 + 1e-6 and 0 <= py + 1e-6 and py <= 3 + 1e-6
    assert answered + raised == n
    if policy != "raise":
        assert raised == 0
    elif soft:
        assert raised == n  # the speed row can never be met in the box: every call raises
    else:
        assert answered == n  # the fence alone: standing still is always feasible
