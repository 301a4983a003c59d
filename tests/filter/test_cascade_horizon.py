"""The T-CBF horizon condition (the command held for N periods) and the filter cascade behind it."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from safefilter import FilterStatus, FunctionBarrier, SafetyFilter
from safefilter.barriers.observation import TerrainObservation
from safefilter.barriers.tcbf import TCBFBarrier, load_default
from safefilter.dynamics import HeightField, KinodynamicModel
from safefilter.errors import ConfigError
from safefilter.filter import FilterCascade
from safefilter.terrain import HeightMap


def _rocky_observation() -> TerrainObservation:
    rng = np.random.default_rng(1)
    x = np.arange(300) * 0.008
    X, Y = np.meshgrid(x, x, indexing="ij")
    h = 0.05 * np.sin(7 * X) * np.cos(5 * Y) + np.where(X > 1.6, 0.15, 0.0) + 0.002 * rng.standard_normal(X.shape)
    hm = HeightMap(h, 0.008)
    t = lambda v: torch.tensor(v, dtype=torch.float64)  # noqa: E731
    state = KinodynamicModel().pose_on_terrain(t(1.1), t(1.2), t(0.0), HeightField(hm, dtype=torch.float64)).numpy()
    return TerrainObservation(state=state, heightmap=hm, dt=0.1)


def test_horizon_one_is_the_one_step_barrier_and_more_steps_are_never_above_it():
    net = load_default()
    obs = _rocky_observation()
    U = torch.tensor([[0.0, 0.0], [0.5, 0.0], [1.0, 0.3], [-0.5, -0.5]], dtype=torch.float32)
    one, plain = TCBFBarrier(net, horizon=1).h_next(obs, U), TCBFBarrier(net).h_next(obs, U)
    torch.testing.assert_close(one, plain, rtol=0, atol=0)
    h3 = TCBFBarrier(net, horizon=3).h_next(obs, U)
    assert (h3 <= plain + 1e-6).all()
    # the 3-step value is the least of the values at the poses after 1, 2 and 3 periods
    bar = TCBFBarrier(net, horizon=3)
    prep = bar._prepare(obs)
    with torch.no_grad():
        s, vals = prep.state.expand(4, 6), []
        for _ in range(3):
            s = bar.dynamics.next_pose(s, U, prep.heightfield, obs.dt).reshape(4, 6)
            from safefilter.terrain.patches import extract_patches_torch

            p = extract_patches_torch(
                prep.map_tensor, s[:, [0, 1, 5]], bar.patch_spec, z_ref=prep.z + (s[:, 2] - prep.z_stay), nan_unknown=True
            ).heights
            vals.append(net(p, U, s[:, 3:5]))
    torch.testing.assert_close(h3, torch.stack(vals).amin(0), rtol=0, atol=1e-6)
    # its gradient exists (the filter linearizes it)
    u = torch.tensor([0.5, 0.0], requires_grad=True)
    (g,) = torch.autograd.grad(bar.h_next(obs, u), u)
    assert torch.isfinite(g).all()
    with pytest.raises(ConfigError):
        TCBFBarrier(net, horizon=0)


def _speed(limit: float):
    return FunctionBarrier(h_now=lambda o: 1.0, h_next=lambda o, u: limit - u[..., 0], gamma=1.0, name="v")


def test_the_cascade_answers_with_the_first_verified_filter():
    box = ([-1.0, -1.0], [1.0, 1.0])
    strict = SafetyFilter([_speed(0.2)], *box)
    loose = SafetyFilter([_speed(0.6)], *box)
    cascade = FilterCascade([strict, loose])
    res = cascade.filter([0.5, 0.0], None)
    assert res.status is FilterStatus.PROJECTED and res.u[0] == pytest.approx(0.2)  # the first filter's answer
    impossible = SafetyFilter([_speed(-2.0)], *box)  # no command of the box meets it
    res = FilterCascade([impossible, loose]).filter([0.9, 0.0], None)
    assert res.status is FilterStatus.PROJECTED and res.u[0] == pytest.approx(0.6) and "filter 1" in res.message
    res = FilterCascade([impossible, SafetyFilter([_speed(-3.0)], *box)]).filter([0.9, 0.0], None)
    assert res.status is FilterStatus.FALLBACK_BRAKE and "no filter of the cascade" in res.message
    assert cascade.barriers == strict.barriers and cascade.n == 2
    with pytest.raises(ConfigError):
        FilterCascade([])
    with pytest.raises(ConfigError):
        FilterCascade([strict, SafetyFilter([_speed(0.2)], [-1.0], [1.0])])
