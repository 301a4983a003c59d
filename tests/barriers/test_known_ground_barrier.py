"""KnownGroundBarrier: exact clearances on hand-built maps, its gradient, and the filter it makes stop.

Maps: 0.1-m cells, x ∈ [0, 3] m (31 cells), y ∈ [0, 1] m (11 cells). The V4W footprint is
0.523 × 0.249 m, so a robot at x facing +x has its rear edge at x − 0.2615 and its swath
covers y ± 0.1245. With margin 0.1 m and lookbehind 0.5 m the swath's rows lie exactly one
cell apart, at 0, 0.1, …, 0.6 m behind the rear edge.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from safefilter import SafetyFilter
from safefilter.barriers import FunctionBarrier, KnownGroundBarrier, TerrainObservation, check_barrier
from safefilter.errors import ConfigError, InputError
from safefilter.filter import FilterStatus
from safefilter.robot import RobotSpec
from safefilter.terrain import HeightMap

BOX = ((-0.8, -1.5), (1.0, 1.5))


def _map(unknown=None) -> HeightMap:
    h = np.zeros((31, 11))
    if unknown is not None:
        h[unknown] = np.nan
    return HeightMap(h, 0.1)


def _obs(hm, x, y=0.5, yaw=0.0, dt=0.1):
    return TerrainObservation(np.array([x, y, 0.06, 0.0, 0.0, yaw]), hm, dt=dt)


def _bar(**kw):
    kw.setdefault("margin", 0.1)
    kw.setdefault("lookbehind", 0.5)
    return KnownGroundBarrier(**kw)


# ----------------------------------------------------------------------------- exact values
def test_all_known_behind_saturates_at_lookbehind():
    obs = _obs(_map(), 1.5)
    bar = _bar()
    assert bar.clearance(obs) == pytest.approx(0.5)
    assert bar.h_now(obs) == pytest.approx(0.5)
    # h_next = h_now + dt·v, whatever ω
    assert bar.evaluate_next(obs, np.array([-0.8, 1.2])) == pytest.approx(0.42)
    assert bar.evaluate_next(obs, np.array([0.6, 0.0])) == pytest.approx(0.56)


def test_known_ground_behind_allows_reversing():
    # unknown for x ≤ 0.4: rear edge 1.2385, rows at 1.2385 − s; the row at s = 0.8 (x 0.4385) is the
    # first on an unknown cell, so d = 0.7 and c = 0.6 (lookbehind 2 m)
    obs = _obs(_map(np.s_[:5]), 1.5)
    bar = _bar(lookbehind=2.0)
    assert bar.clearance(obs) == pytest.approx(0.6)
    flt = SafetyFilter([bar], *BOX)
    res = flt.filter(np.array([-0.8, 0.3]), obs)
    assert res.status is FilterStatus.PASSED and res.u.tolist() == pytest.approx([-0.8, 0.3])
    assert res.h_next["known_ground"] == pytest.approx(0.52)


def test_unknown_right_behind_refuses_reversing_and_allows_stopping():
    # unknown for x ≤ 1.2: the rear edge's own row (x 1.2385 → cell 12) is unknown
    obs = _obs(_map(np.s_[:13]), 1.5)
    bar = _bar()
    assert bar.clearance(obs) == pytest.approx(-0.2)  # d = −one row, minus the margin
    assert bar.h_now(obs) == 0.0
    assert bar.evaluate_next(obs, np.array([0.0, 0.7])) == 0.0  # stopping: h_next = h_now = 0
    assert bar.evaluate_next(obs, np.array([-0.05, 0.0])) == pytest.approx(-0.005)  # any reversing: < 0
    flt = SafetyFilter([bar], *BOX)
    res = flt.filter(np.array([-0.5, 0.3]), obs)
    assert res.status is FilterStatus.PROJECTED
    assert res.u[0] == pytest.approx(0.0, abs=1e-9) and res.u[1] == pytest.approx(0.3)
    # forward passes untouched
    assert flt.filter(np.array([0.7, -0.2]), obs).u.tolist() == pytest.approx([0.7, -0.2])


def test_unknown_within_the_margin_refuses_reversing():
    # unknown for x ≤ 1.1: rows at s = 0 (1.2385) and 0.1 (1.1385 → cell 11) known, s = 0.2 (1.0385) not:
    # d = 0.1 = margin, so c = 0: no reversing, though the footprint's rear edge is on known ground
    obs = _obs(_map(np.s_[:11]), 1.5)
    assert _bar().clearance(obs) == pytest.approx(0.0)
    assert _bar().evaluate_next(obs, np.array([-0.1, 0.0])) == pytest.approx(-0.01)
    assert _bar(margin=0.0).clearance(obs) == pytest.approx(0.1)


def test_the_map_edge_counts_as_unknown():
    # fully known map, robot 0.8 m from its rear edge: the row at s = 0.6 lies at x = −0.0615, off the map
    obs = _obs(_map(), 0.8)
    assert _bar().clearance(obs) == pytest.approx(0.4)


def test_heading_rotates_the_swath():
    # facing −x at x = 2.2: the rear edge is at x 2.4615; unknown for x ≥ 2.8 (cells 28–30);
    # row s = 0.3 (x 2.7615 → cell 28) is the first unknown one: d = 0.2, c = 0.1
    hm = _map(np.s_[28:])
    assert _bar().clearance(_obs(hm, 2.2, yaw=math.pi)) == pytest.approx(0.1)
    # facing +x the same map is known behind (saturated)
    assert _bar().clearance(_obs(hm, 2.2, yaw=0.0)) == pytest.approx(0.5)
    # facing +y at y = 0.55 on a map with unknown y ≤ 0.1 (cells j ≤ 1): rear edge y 0.2885,
    # rows 0.2885 (cell 3), 0.1885 (2), 0.0885 (1: unknown) → d = 0.1, c = 0
    hm_y = _map(np.s_[:, :2])
    assert _bar().clearance(_obs(hm_y, 1.5, y=0.55, yaw=math.pi / 2)) == pytest.approx(0.0)


def test_an_unknown_strip_beside_the_swath_does_not_count_inside_does():
    # the swath covers y 0.3755 … 0.6245 (cells j 4–6)
    beside = _map(np.s_[:, 7])  # y = 0.7: outside
    assert _bar().clearance(_obs(beside, 1.5)) == pytest.approx(0.5)
    inside = _map(np.s_[:11, 6])  # y = 0.6 for x ≤ 1.0: inside, from the row at s = 0.2 on
    assert _bar().clearance(_obs(inside, 1.5)) == pytest.approx(0.0)
    # a side margin widens the swath onto the strip beside it
    assert _bar(side_margin=0.1).clearance(_obs(_map(np.s_[:11, 7]), 1.5)) == pytest.approx(0.0)


def test_unknown_ahead_and_under_the_robot_do_not_matter():
    # unknown in front of the footprint and under its front half: the swath behind is known
    hm = _map(np.s_[15:])
    assert _bar().clearance(_obs(hm, 1.5)) == pytest.approx(0.5)


def test_robot_size_sets_the_footprint():
    small = RobotSpec(length=0.2, width=0.1)
    # rear edge at 1.4; unknown x ≤ 1.2: rows 1.4 (14), 1.3 (13), 1.2 (12: unknown) → d = 0.1, c = 0
    assert _bar(robot=small).clearance(_obs(_map(np.s_[:13]), 1.5)) == pytest.approx(0.0)


def test_clearance_is_memoized_per_observation():
    obs = _obs(_map(), 1.5)
    bar = _bar()
    bar.clearance(obs)
    (key,) = obs.cache
    obs.cache[key] = 0.25  # what a second call reads
    assert bar.h_now(obs) == 0.25
    assert _bar().h_now(obs) == 0.25  # the same footprint, margin and lookbehind share it
    for other in (_bar(margin=0.0), _bar(lookbehind=0.4), _bar(side_margin=0.05)):
        assert other.h_now(obs) == pytest.approx(other.lookbehind)  # any other configuration computes its own
    assert _bar(robot=RobotSpec(length=0.2, width=0.1)).h_now(obs) == pytest.approx(0.5)
    assert _bar().h_now(_obs(_map(), 1.5)) == pytest.approx(0.5)  # a new observation starts afresh


# ----------------------------------------------------------------------------- gradient
@pytest.mark.parametrize("x", [1.5, 0.8])
@pytest.mark.parametrize("dt", [None, 0.05])
def test_gradient_matches_finite_differences(x, dt):
    obs = _obs(_map(np.s_[:5]), x, yaw=0.4)
    bar = _bar(dt=dt)
    step = 0.1 if dt is None else dt
    for u in (np.array([-0.3, 0.2]), np.array([0.5, -1.0]), np.array([0.0, 0.0])):
        lin = bar.linearize(obs, u)
        eps = 1e-6
        fd = [(bar.evaluate_next(obs, u + e) - bar.evaluate_next(obs, u - e)) / (2 * eps) for e in np.eye(2) * eps]
        np.testing.assert_allclose(lin.grad, fd, atol=1e-8)
        np.testing.assert_allclose(lin.grad, [step, 0.0])
        assert lin.value == pytest.approx(bar.evaluate_next(obs, u))
    U = np.array([[-0.3, 0.2], [0.5, -1.0], [0.0, 0.4]])
    values, grads = bar.linearize_batch(obs, U)
    np.testing.assert_allclose(values, [bar.evaluate_next(obs, u) for u in U])
    np.testing.assert_allclose(grads, [[step, 0.0]] * 3)
    # the torch reference agrees, and its autograd gradient too
    ut = torch.tensor([-0.3, 0.2], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda u: bar.h_next(obs, u), (ut,))
    assert float(bar.h_next(obs, ut).detach()) == pytest.approx(bar.evaluate_next(obs, np.array([-0.3, 0.2])))
    check_barrier(bar, obs, np.array([-0.3, 0.2]))


# ----------------------------------------------------------------------------- in a filter
def _wants_reverse():
    """A T-CBF stand-in already unsafe in front, whose value rises when reversing: it asks for v ≤ −0.1."""
    return FunctionBarrier(lambda obs: -0.5, lambda obs, u: -0.5 - 0.5 * u[..., 0], gamma=0.1, name="tcbf")


@pytest.mark.parametrize("policy", ["slack", "brake", "slow"])
def test_filter_stops_instead_of_reversing_onto_unknown_ground(policy):
    obs = _obs(_map(np.s_[:13]), 1.5)  # unknown right behind the footprint
    alone = SafetyFilter([_wants_reverse()], *BOX, on_infeasible=policy)
    assert alone.filter(np.array([0.5, 0.2]), obs).u[0] <= -0.1 + 1e-6  # alone it reverses
    flt = SafetyFilter([_wants_reverse(), _bar()], *BOX, on_infeasible=policy)
    res = flt.filter(np.array([0.5, 0.2]), obs)
    assert res.status in (FilterStatus.RELAXED, FilterStatus.FALLBACK_BRAKE), res.message
    assert res.u[0] >= -1e-6  # never backwards ...
    assert res.margin["known_ground"] >= -1e-6
    if policy == "slack":  # ... and the minimum violation of the reversing row is standing still
        assert res.u[0] == pytest.approx(0.0, abs=1e-3)
        assert res.margin["tcbf"] < 0  # the soft row took the violation


def test_filter_reverses_onto_known_ground_no_further_than_it_is_known():
    # known where the nearest cell is x ≥ 0.5 (points x ≥ 0.45); a controller insisting on full reverse
    hm = _map(np.s_[:5])
    bar = _bar(lookbehind=2.0)
    flt = SafetyFilter([_wants_reverse(), bar], *BOX, on_infeasible="slack")
    x = 1.5
    moved = []
    for _ in range(40):
        obs = _obs(hm, x)
        c = bar.clearance(obs)
        res = flt.filter(np.array([-0.8, 0.0]), obs)
        assert res.u[0] >= -0.5 * max(c, 0.0) / 0.1 - 1e-6  # the cap γ·h/dt
        moved.append(res.u[0])
        x += 0.1 * res.u[0]
        # the rear edge stays at least the margin before unknown ground
        assert x - 0.2615 - 0.1 >= 0.45 - 1e-6
    assert min(moved) == pytest.approx(-0.8)  # full reverse while the known ground behind was far
    assert max(moved[-5:]) > -0.01 and x < 0.9  # then ever slower, most of the way to the unknown


def test_hard_by_default_and_configuration_errors():
    assert KnownGroundBarrier().relaxable is False
    assert KnownGroundBarrier(relaxable=True).relaxable is True
    for kw, msg in (
        ({"margin": -0.1}, "margin"),
        ({"lookbehind": 0.0}, "lookbehind"),
        ({"side_margin": float("nan")}, "side_margin"),
        ({"margin": "0.1"}, "margin"),
        ({"dt": 0.0}, "dt"),
        ({"robot": "V4W"}, "RobotSpec"),
        ({"relaxable": 1}, "relaxable"),
        ({"gamma": 1.5}, "gamma"),
    ):
        with pytest.raises(ConfigError, match=msg):
            KnownGroundBarrier(**kw)
    with pytest.raises(InputError, match="TerrainObservation"):
        KnownGroundBarrier().h_now(np.zeros(6))


def test_a_map_without_any_known_cell_refuses_reversing_only():
    hm = HeightMap(np.full((31, 11), np.nan), 0.1)
    obs = _obs(hm, 1.5)
    bar = _bar()
    assert bar.h_now(obs) == 0.0 and bar.clearance(obs) < 0
    res = SafetyFilter([bar], *BOX).filter(np.array([-0.4, 0.0]), obs)
    assert res.u[0] == pytest.approx(0.0, abs=1e-9)
