"""RollPitchBarrier, TerrainObservation and HeightFieldCache: closed forms, gradcheck, closed loop."""

from __future__ import annotations

import gc
import math
import weakref

import numpy as np
import pytest
import torch

from safefilter import FilterStatus, SafetyFilter
from safefilter.barriers import check_barrier
from safefilter.barriers.observation import HeightFieldCache, TerrainObservation
from safefilter.barriers.terrain import RollPitchBarrier, tilt_margin
from safefilter.dynamics import HeightField, KinodynamicModel
from safefilter.errors import ConfigError, InputError
from safefilter.terrain import HeightMap

RES = 0.02


def plane(a: float, b: float, n: int = 150) -> HeightMap:
    """z = a·x + b·y on [0, 3] m², cells of 0.02 m (bilinear interpolation is exact on it)."""
    x = np.arange(n) * RES
    return HeightMap(a * x[:, None] + b * x[None, :], RES)


def pose(hm, x, y, yaw, model=KinodynamicModel()):
    t = (torch.tensor(v, dtype=torch.float64) for v in (x, y, yaw))
    return model.pose_on_terrain(*t, hm).numpy()


def plane_tilt(a: float, b: float, yaw: float) -> tuple[float, float]:
    """(roll, pitch) of a robot with heading yaw on z = a x + b y (frames: pitch > 0 nose down)."""
    gx = a * math.cos(yaw) + b * math.sin(yaw)  # slope along the heading
    gy = -a * math.sin(yaw) + b * math.cos(yaw)  # slope to the left
    pitch = math.atan(-gx)
    return math.atan(gy * math.cos(pitch)), pitch


# ------------------------------------------------------------------------ the margin
def test_tilt_margin_closed_form_and_soft_minimum_bounds():
    r, p, rm, pm = 0.1, 0.2, 0.35, 0.4
    a_r, a_p = 1 - (r / rm) ** 2, 1 - (p / pm) ** 2
    assert tilt_margin(r, p, rm, pm, None) == pytest.approx(min(a_r, a_p), abs=1e-15)
    k = 20.0
    soft = tilt_margin(r, p, rm, pm, k)
    assert soft == pytest.approx(-math.log(math.exp(-k * a_r) + math.exp(-k * a_p)) / k, abs=1e-14)
    rng = np.random.default_rng(0)
    R, P = rng.uniform(-0.6, 0.6, 200), rng.uniform(-0.6, 0.6, 200)
    hard = tilt_margin(R, P, rm, pm, None)
    soft = tilt_margin(R, P, rm, pm, k)
    assert (soft <= hard + 1e-15).all() and (soft >= hard - math.log(2) / k - 1e-15).all()
    # h ≥ 0 ⇒ both limits hold (the smoothing is conservative)
    ok = soft >= 0
    assert (np.abs(R[ok]) <= rm).all() and (np.abs(P[ok]) <= pm).all()
    t = tilt_margin(torch.tensor(R), torch.tensor(P), rm, pm, k)
    np.testing.assert_allclose(t.numpy(), soft, rtol=0, atol=1e-14)


# ------------------------------------------------------------------------ closed forms on planes
@pytest.mark.parametrize("a, b", [(0.2, 0.0), (0.0, -0.25), (0.15, 0.1)])
def test_h_now_and_h_next_on_a_plane_match_the_closed_form(a, b):
    hm = plane(a, b)
    yaw, dt = 0.4, 0.25
    state = pose(hm, 1.4, 1.5, yaw)
    r0, p0 = plane_tilt(a, b, yaw)
    assert state[3] == pytest.approx(r0, abs=1e-12) and state[4] == pytest.approx(p0, abs=1e-12)
    bar = RollPitchBarrier(roll_max=0.35, pitch_max=0.3, sharpness=None)
    obs = TerrainObservation(state, hm, dt=dt)
    assert bar.h_now(obs) == pytest.approx(min(1 - (r0 / 0.35) ** 2, 1 - (p0 / 0.3) ** 2), abs=1e-12)
    for v, w in [(0.8, 0.5), (0.5, -0.6), (-0.4, 0.3), (0.0, 0.0)]:
        # within the steering limits, so ω is applied as given (at v = 0 the robot cannot turn)
        r1, p1 = plane_tilt(a, b, yaw + w * dt)
        expected = min(1 - (r1 / 0.35) ** 2, 1 - (p1 / 0.3) ** 2)
        assert bar.evaluate_next(obs, np.array([v, w])) == pytest.approx(expected, abs=1e-10)


def test_gradcheck_of_h_next_in_float64():
    x = np.arange(150) * RES
    X, Y = np.meshgrid(x, x, indexing="ij")
    hm = HeightMap(0.08 * np.sin(2.1 * X) * np.cos(1.7 * Y) + 0.05 * X, RES)
    bar = RollPitchBarrier(roll_max=0.35, pitch_max=0.35, dt=0.2)
    for yaw, u in [(0.3, (0.7, 0.4)), (-1.1, (0.45, -0.3)), (2.0, (-0.5, 0.2))]:
        obs = TerrainObservation(pose(hm, 1.5, 1.4, yaw), hm)
        u0 = torch.tensor(u, dtype=torch.float64, requires_grad=True)
        assert torch.autograd.gradcheck(lambda uu: bar.h_next(obs, uu), (u0,), eps=1e-7, atol=1e-6)
        check_barrier(bar, obs, np.array(u), eps=1e-7, rtol=1e-4, atol=1e-6)


def test_batches_equal_single_calls_and_a_bare_state_works_with_fixed_terrain():
    hm = plane(0.1, 0.2)
    state = pose(hm, 1.5, 1.5, 0.7)
    U = np.array([[0.8, 0.5], [0.5, -0.6], [-0.4, 0.3], [1.0, 0.0]])
    bar = RollPitchBarrier(roll_max=0.35, pitch_max=0.35)
    obs = TerrainObservation(state, hm, dt=0.3)
    batch = bar.evaluate_next(obs, U)
    values, grads = bar.linearize_batch(obs, U)
    for i, u in enumerate(U):
        lin = bar.linearize(obs, u)
        assert batch[i] == pytest.approx(lin.value, abs=1e-14) and values[i] == pytest.approx(lin.value, abs=1e-14)
        np.testing.assert_allclose(grads[i], lin.grad, atol=1e-12)
    fixed = RollPitchBarrier(hm, roll_max=0.35, pitch_max=0.35, dt=0.3)
    np.testing.assert_allclose(fixed.evaluate_next(state, U), batch, atol=1e-14)
    assert fixed.h_now(state) == pytest.approx(bar.h_now(obs))
    called = []
    dynamic = RollPitchBarrier(lambda o: called.append(1) or hm, roll_max=0.35, pitch_max=0.35, dt=0.3)
    np.testing.assert_allclose(dynamic.evaluate_next(obs, U), batch, atol=1e-14)
    assert called


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(roll_max=0.0), "roll_max"),
        (dict(roll_max=2.0), "roll_max"),
        (dict(pitch_max=math.nan), "pitch_max"),
        (dict(pitch_max="0.3"), "pitch_max"),
        (dict(dt=0.0), "dt"),
        (dict(sharpness=-1.0), "sharpness"),
        (dict(gamma=0.0), "gamma"),
        (dict(model="kinematic"), "KinodynamicModel"),
        (dict(terrain=np.zeros((5, 5))), "terrain"),
    ],
)
def test_bad_configuration(kwargs, match):
    args = dict(roll_max=0.35, pitch_max=0.35)
    args.update(kwargs)
    terrain = args.pop("terrain", None)
    with pytest.raises(ConfigError, match=match):
        RollPitchBarrier(terrain, **args)


def test_bare_state_needs_terrain_and_dt():
    with pytest.raises(InputError, match="TerrainObservation"):
        RollPitchBarrier(roll_max=0.3, pitch_max=0.3).h_now(np.zeros(6))
    with pytest.raises(InputError, match="6 finite numbers"):
        RollPitchBarrier(plane(0, 0), roll_max=0.3, pitch_max=0.3, dt=0.1).h_now(np.zeros(5))


# ------------------------------------------------------------------------ in the filter
def test_filter_stops_the_robot_before_the_pitch_limit_on_a_steepening_slope():
    """z = ½x² gets steeper ahead (slope x); the limit 0.3 rad is reached at x = tan 0.3 ≈ 0.309 m."""
    x = np.arange(120) * RES - 0.8
    hm = HeightMap(np.repeat(0.5 * np.maximum(x, 0.0)[:, None] ** 2, 60, axis=1), RES, origin=(-0.8, 0.0))
    model = KinodynamicModel()
    bar = RollPitchBarrier(model=model, roll_max=0.3, pitch_max=0.3, gamma=0.5)
    flt = SafetyFilter([bar], (-0.8, -1.0), (1.0, 1.0))
    state = torch.tensor(pose(hm, -0.3, 0.6, 0.0))
    statuses = set()
    for _ in range(80):
        res = flt.filter(np.array([1.0, 0.0]), TerrainObservation(state.numpy(), hm, dt=0.1))
        statuses.add(res.status)
        assert res.margin["roll_pitch"] >= -flt.tol
        state = model.step(state, torch.from_numpy(res.u), hm, 0.1)
        assert abs(float(state[4])) <= 0.3 + 1e-9  # never beyond the limit (in the model)
    assert FilterStatus.PROJECTED in statuses
    # pitch = −atan(x) exactly on this parabola: the robot creeps up to the limit and stops there
    assert float(state[0]) == pytest.approx(math.tan(0.3), abs=0.005)
    assert float(state[4]) == pytest.approx(-0.3, abs=0.005)
    free = torch.tensor(pose(hm, -0.3, 0.6, 0.0))
    for _ in range(20):
        free = model.step(free, torch.tensor([1.0, 0.0], dtype=torch.float64), hm, 0.1)
    assert abs(float(free[4])) > 0.5  # unfiltered, it would have gone far beyond


# ------------------------------------------------------------------------ observation and cache
@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(state=np.zeros(5)), "state"),
        (dict(state=[0, 0, 0, 0, np.nan, 0]), "state"),
        (dict(state=[True] * 6), "real numbers"),
        (dict(state=["a"] * 6), "state"),
        (dict(heightmap=np.zeros((5, 5))), "HeightMap"),
        (dict(last_command=[0.0]), "last_command"),
        (dict(last_command=[np.inf, 0.0]), "last_command"),
        (dict(dt=0.0), "dt"),
        (dict(dt=True), "dt"),
        (dict(dt="fast"), "dt"),
    ],
)
def test_observation_validation(kwargs, match):
    args = dict(state=np.zeros(6), heightmap=plane(0, 0, 10))
    args.update(kwargs)
    with pytest.raises(InputError, match=match):
        TerrainObservation(**args)


def test_observation_is_read_only_and_converts_an_env_observation():
    obs = TerrainObservation([1, 2, 3, 0, 0, 0], plane(0, 0, 10), last_command=(0.5, 0.1), dt=0.05)
    assert obs.state.dtype == np.float64 and obs.last_command.tolist() == [0.5, 0.1]
    with pytest.raises(ValueError):
        obs.state[0] = 5.0
    env_obs = {
        "state": np.arange(12, dtype=np.float32),
        "elevation": np.ones((4, 4), dtype=np.float32),
        "known": np.eye(4, dtype=np.uint8),
        "map_origin": np.array([1.0, 2.0], dtype=np.float32),
    }
    o = TerrainObservation.from_env(env_obs, 0.1, dt=0.2)
    assert o.state.tolist() == list(range(6)) and o.dt == 0.2
    assert o.heightmap.origin == (1.0, 2.0) and np.isnan(o.heightmap.heights).sum() == 12


def test_heightfield_cache_reuses_evicts_and_makes_no_reference_cycle():
    cache = HeightFieldCache(torch.float64, size=2)
    a, b, c = plane(0.1, 0, 20), plane(0.2, 0, 20), plane(0.3, 0, 20)
    fa = cache(a)
    assert cache(a) is fa and fa.dtype == torch.float64
    cache(b)
    assert cache(a) is fa  # a is the most recent again
    cache(c)  # evicts b
    assert cache(a) is fa and cache(b) is not None
    hf = HeightField(a)
    assert cache(hf) is hf
    with pytest.raises(InputError):
        cache(np.zeros((3, 3)))
    with pytest.raises(InputError):
        HeightFieldCache(size=0)
    # a map dropped from the cache is freed by reference counting alone (no cycle through the map)
    bar = RollPitchBarrier(roll_max=0.3, pitch_max=0.3)
    gc.disable()
    try:
        m = plane(0.1, 0.1, 30)
        ref = weakref.ref(m)
        bar.evaluate_next(TerrainObservation(pose(m, 0.3, 0.3, 0.0), m), np.array([0.2, 0.0]))
        for other in (plane(0, 0, 30), plane(0, 0.1, 30)):
            bar.evaluate_next(TerrainObservation(pose(other, 0.3, 0.3, 0.0), other), np.array([0.2, 0.0]))
        del m
        assert ref() is None
    finally:
        gc.enable()
