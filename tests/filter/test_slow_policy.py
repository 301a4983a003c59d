"""The "slow" infeasibility policy: no safe command → the minimum-violation command within a quarter of
the box around standing still, never the near-nominal command a flat linearization gives."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from safefilter import FilterStatus, FunctionBarrier, SafetyFilter
from safefilter.barriers.observation import TerrainObservation
from safefilter.barriers.terrain import RollPitchBarrier
from safefilter.dynamics import HeightField, KinodynamicModel
from safefilter.errors import ConfigError
from safefilter.filter.policies import slow_policy
from safefilter.terrain import HeightMap

BOX = ((-0.8, -1.5), (1.0, 1.5))


def _flat_unsafe():
    """Violated everywhere, and nearly flat in u: the slack answer stays near u_nom."""
    return FunctionBarrier(h_now=lambda o: -0.3, h_next=lambda o, u: -0.3 + 1e-4 * (1.0 - u[..., 0]), gamma=0.5,
                           name="flat")


def test_slow_stays_within_a_quarter_of_the_box_where_slack_keeps_full_speed():
    slack = SafetyFilter([_flat_unsafe()], *BOX, on_infeasible="slack").filter([1.0, 0.8], None)
    slow = SafetyFilter([_flat_unsafe()], *BOX, on_infeasible="slow").filter([1.0, 0.8], None)
    assert slack.status is FilterStatus.RELAXED and slack.u[0] > 0.9  # the failure the issue describes
    assert slow.status is FilterStatus.RELAXED and "slowed" in slow.message
    np.testing.assert_allclose(slow.u, [0.25, 0.375], atol=1e-9)  # the corner of the shrunk box nearest u_nom
    assert np.isfinite(slow.margin["flat"])


def test_slow_around_a_backup_that_is_not_at_rest_and_its_errors():
    flt = SafetyFilter([_flat_unsafe()], *BOX, on_infeasible="slow", backup=[0.2, 0.0])
    u = flt.filter([1.0, -1.5], None).u
    # the box shrunk towards (0.2, 0): v ∈ [0.2 − 0.25, 0.2 + 0.2], ω ∈ [−0.375, 0.375]
    assert -0.05 - 1e-9 <= u[0] <= 0.4 + 1e-9 and -0.375 - 1e-9 <= u[1] <= 0.0
    with pytest.raises(ConfigError):
        slow_policy(0.0)
    with pytest.raises(ConfigError):
        slow_policy(1.5)


def test_slow_on_a_steep_smooth_slope_and_on_rocks():
    kin = KinodynamicModel()
    rng = np.random.default_rng(0)
    x = np.arange(240) * 0.008
    X, Y = np.meshgrid(x, x, indexing="ij")
    slope = HeightMap(np.tan(np.radians(38.0)) * Y, 0.008)  # a smooth 38° side slope
    rocks = HeightMap(0.12 * np.abs(np.sin(9 * X) * np.cos(11 * Y)) + 0.01 * rng.standard_normal(X.shape), 0.008)
    for hm in (slope, rocks):
        t = lambda v: torch.tensor(v, dtype=torch.float64)  # noqa: E731
        state = kin.pose_on_terrain(t(0.96), t(0.96), t(0.0), HeightField(hm, dtype=torch.float64)).numpy()
        obs = TerrainObservation(state=state, heightmap=hm, dt=0.1)
        # limits below what this ground allows and γ = 1 (h_next ≥ 0): no command is safe
        bar = RollPitchBarrier(roll_max=0.02, pitch_max=0.02, gamma=1.0)
        res = SafetyFilter([bar], *BOX, on_infeasible="slow").filter([1.0, 0.5], obs)
        assert res.status not in (FilterStatus.PASSED, FilterStatus.PROJECTED)
        assert -0.2 - 1e-9 <= res.u[0] <= 0.25 + 1e-9 and abs(res.u[1]) <= 0.375 + 1e-9
