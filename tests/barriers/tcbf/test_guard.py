"""Sensor faults and the T-CBF input guard: faults do what they say, the guard flags spikes and
clipped readings but not clean terrain, a flagged patch is unsafe in the barrier, guard files."""

from __future__ import annotations

import json
import math
import shutil

import numpy as np
import pytest
import torch

from safefilter.barriers.observation import TerrainObservation
from safefilter.barriers.tcbf import TCBFBarrier, default_model_path, load_default
from safefilter.barriers.tcbf.barrier import guard_path
from safefilter.barriers.tcbf.guard import PatchGuard, clipped_share, impulse_share, patch_statistics, plateau_share
from safefilter.barriers.tcbf.onnx_geometry import guard_flags
from safefilter.barriers.tcbf.onnx_io import GuardLimits
from safefilter.dynamics import HeightField, KinodynamicModel
from safefilter.errors import ConfigError, FileFormatError, InputError
from safefilter.terrain import HeightMap, PatchSpec
from safefilter.terrain.faults import SENSOR_FAULTS, apply_fault, register_fault, shift_cells


def _terrain_patches(n: int, seed: int) -> np.ndarray:
    """Smooth bumps and steps at 8 mm on a level floor, relative to a robot riding 6 cm above it."""
    rng = np.random.default_rng(seed)
    r, c = np.mgrid[0:100, 0:40] * 0.008
    out = np.full((n, 100, 40), -0.06)
    for k in range(n):
        for _ in range(3):
            r0, c0, w, a = rng.uniform(0, 0.8), rng.uniform(0, 0.32), rng.uniform(0.03, 0.1), rng.uniform(0, 0.12)
            out[k] += a * np.exp(-((r - r0) ** 2 + (c - c0) ** 2) / (2 * w**2))
        if k % 4 == 0:  # a ledge across the patch
            out[k, 60:, :] += 0.1
        if k % 5 == 0:
            out[k, :, :6] = np.nan
    return out


# ------------------------------------------------------------------ faults
def test_every_fault_is_deterministic_changes_the_patch_and_keeps_its_shape():
    clean = _terrain_patches(1, 0)[0]
    for name in SENSOR_FAULTS:
        a = apply_fault(name, clean, np.random.default_rng(3), severity=3)
        b = apply_fault(name, clean, np.random.default_rng(3), severity=3)
        assert a.shape == clean.shape
        np.testing.assert_array_equal(a, b)
        assert not np.array_equal(a, clean, equal_nan=True), name
    np.testing.assert_array_equal(clean, _terrain_patches(1, 0)[0])  # the input is not modified


def test_faults_do_what_they_say():
    clean = _terrain_patches(1, 1)[0]
    rng = np.random.default_rng(0)
    known = ~np.isnan(clean)
    sp = apply_fault("speckle", clean, rng, severity=3) - clean
    assert np.nanmax(np.abs(sp)) <= 0.25 and np.nanmean(np.abs(sp)) > 0.1
    assert np.isnan(apply_fault("holes", clean, rng, severity=3)).sum() > np.isnan(clean).sum()
    dz = apply_fault("shift_z", clean, rng, severity=3) - clean
    np.testing.assert_allclose(np.abs(dz[known]), 0.1)
    sat = apply_fault("saturated", clean, rng, severity=3)
    med = np.median(clean[known])
    assert np.nanmax(sat) <= med + 0.03 + 1e-12 and np.nanmin(sat) >= med - 0.03 - 1e-12
    shifted = apply_fault("shift_xy", clean, rng, severity=1)
    assert np.isnan(shifted).sum() > np.isnan(clean).sum()
    # the shift is exactly shift_cells: every known cell is the clean cell that many rows/cols away
    ramp = np.add.outer(np.arange(100.0), 1000.0 * np.arange(40.0))
    for severity in (1, 2, 3):
        k_r, k_c = shift_cells(severity, ramp.shape)
        moved = apply_fault("shift_xy", ramp, np.random.default_rng(severity), severity=severity)
        r, c = np.argwhere(~np.isnan(moved))[0]
        src_c, src_r = divmod(int(round(moved[r, c])), 1000)  # the cell it came from
        dr, dc = r - src_r, c - src_c
        assert (abs(dr), abs(dc)) == (k_r, k_c)
        assert np.isnan(moved).sum() == 100 * 40 - (100 - k_r) * (40 - k_c)
    assert shift_cells(3, (100, 40)) == (15, 12)


def test_fault_errors_and_registry():
    with pytest.raises(ConfigError, match="unknown sensor fault"):
        apply_fault("rain", np.zeros((10, 10)), np.random.default_rng(0))
    with pytest.raises(ConfigError, match="severity"):
        apply_fault("speckle", np.zeros((10, 10)), np.random.default_rng(0), severity=4)
    with pytest.raises(InputError):
        apply_fault("speckle", np.zeros(10), np.random.default_rng(0))
    with pytest.raises(ConfigError, match="already registered"):
        register_fault("speckle")(lambda p, rng, s: p)


# ------------------------------------------------------------------ statistics and guard
def test_statistics_see_spikes_and_clipping_but_not_steps_or_flat_floors():
    clean = torch.as_tensor(_terrain_patches(8, 2))
    assert float(impulse_share(clean).max()) == 0.0  # bumps and a 10 cm ledge have no impulse cell
    flat = torch.full((1, 100, 40), -0.06)
    assert float(plateau_share(flat)[0]) == 0.0  # a level floor is its own median
    spiky = torch.as_tensor(apply_fault("spikes", clean[0].numpy(), np.random.default_rng(0), severity=3))[None]
    assert float(impulse_share(spiky)[0]) > 0.02
    rocks = clean[1:2] + 0.0
    rocks[0, 20:40, 10:30] += 0.2
    clipped = torch.as_tensor(apply_fault("saturated", rocks[0].numpy(), np.random.default_rng(0), severity=3))[None]
    assert float(plateau_share(clipped)[0]) > 10 * float(plateau_share(rocks)[0])


def test_tilt_and_height_compare_the_footprint_with_the_attitude():
    flat = torch.full((2, 100, 40), -0.06, dtype=torch.float64)
    st = patch_statistics(flat, torch.tensor([[0.0, 0.0], [0.0, 0.2]], dtype=torch.float64))
    assert float(st["tilt"][0]) == pytest.approx(0.0, abs=1e-9)
    assert float(st["tilt"][1]) == pytest.approx(0.2, abs=1e-9)
    np.testing.assert_allclose(st["height"].numpy(), -0.06)
    # a plane rising along the heading: the robot pitched nose up by atan(0.1) agrees with it (pitch = atan(−slope))
    s = torch.as_tensor(np.arange(100) * 0.008, dtype=torch.float64)
    ramp = (-0.06 + 0.1 * s)[None, :, None].expand(1, 100, 40)
    st = patch_statistics(ramp, torch.tensor([[0.0, -np.arctan(0.1)]], dtype=torch.float64))
    assert float(st["tilt"][0]) < 1e-9


def test_a_guard_fitted_on_clean_patches_flags_faults_not_clean_ones(tmp_path):
    train = _terrain_patches(60, 4)
    att = np.zeros((60, 2))
    # the synthetic bumps lie under the robot too, with a level attitude: tilt and height get loose floors
    guard = PatchGuard.fit(train, att, quantile=0.99, floors={"max_tilt": 0.5, "max_height": 0.1})
    test = _terrain_patches(20, 5)
    assert not guard.flags(torch.as_tensor(test), torch.zeros(20, 2)).any()
    rng = np.random.default_rng(1)
    for name in ("speckle", "spikes"):
        bad = np.stack([apply_fault(name, p, rng, severity=2) for p in test])
        assert guard.flags(torch.as_tensor(bad), torch.zeros(20, 2)).all(), name
    lifted = torch.as_tensor(test + 0.2)  # the map 20 cm too high under the robot
    assert guard.flags(lifted, torch.zeros(20, 2)).all()
    assert not guard.flags(lifted, torch.zeros(20, 2), at_pose=False).any()  # predicted poses: spikes, clipping
    back = PatchGuard.load(guard.save(tmp_path / "g.guard.json"))
    assert back == guard
    (tmp_path / "bad.json").write_text(json.dumps({"format": "other"}))
    with pytest.raises(FileFormatError):
        PatchGuard.load(tmp_path / "bad.json")
    with pytest.raises(ConfigError):
        PatchGuard(max_impulse=-1, max_plateau=0, max_tilt=0, height_center=0, max_height=0)


# ------------------------------------------------------------------ in the barrier
def _observation(noise: float, seed: int = 0) -> TerrainObservation:
    rng = np.random.default_rng(seed)
    h = np.zeros((240, 240)) + (rng.uniform(-noise, noise, (240, 240)) if noise else 0.0)
    hm = HeightMap(h, 0.008)
    kin = KinodynamicModel()
    t = lambda v: torch.tensor(v, dtype=torch.float64)  # noqa: E731
    state = kin.pose_on_terrain(t(0.96), t(0.96), t(0.0), HeightField(HeightMap(np.zeros((240, 240)), 0.008))).numpy()
    return TerrainObservation(state=state, heightmap=hm, dt=0.1)


def test_a_flagged_observation_is_unsafe_and_a_clean_one_unchanged():
    guard = PatchGuard(max_impulse=0.005, max_plateau=0.3, max_tilt=0.5, height_center=-0.06, max_height=0.1)
    net = load_default()
    plain, guarded = TCBFBarrier(net), TCBFBarrier(net, guard=guard)
    u = torch.tensor([[0.5, 0.0], [0.0, 0.0]], dtype=torch.float32)
    clean = _observation(0.0)
    assert guarded.h_now(clean) == plain.h_now(clean)
    torch.testing.assert_close(guarded.h_next(clean, u), plain.h_next(clean, u), rtol=0, atol=0)
    speckled = _observation(0.25)
    assert plain.h_now(speckled) > -guard.unsafe_value  # the network alone does not say "unsafe" that firmly
    assert guarded.h_now(speckled) <= -guard.unsafe_value
    assert (guarded.h_next(speckled, u) <= -guard.unsafe_value).all()
    with pytest.raises(ConfigError):
        TCBFBarrier(net, guard="strict")


def test_from_file_loads_the_guard_beside_the_model(tmp_path):
    src = default_model_path()
    for f in src.parent.glob(src.stem + ".*"):
        if not f.name.endswith(".guard.json"):
            shutil.copy(f, tmp_path / f.name)
    model = tmp_path / src.name
    assert TCBFBarrier.from_file(model).guard is None
    guard = PatchGuard(max_impulse=0.01, max_plateau=0.3, max_tilt=0.5, height_center=-0.06, max_height=0.1)
    guard.save(guard_path(model))
    assert guard_path(model).name == "tcbf_default.guard.json"
    assert TCBFBarrier.from_file(model).guard == guard
    assert TCBFBarrier.from_file(model, guard=None).guard is None


def test_a_stale_map_is_flagged_by_its_age():
    guard = PatchGuard(
        max_impulse=0.005, max_plateau=0.3, max_tilt=0.5, height_center=-0.06, max_height=0.1, max_map_age=0.25
    )
    assert not guard.stale(0.2) and guard.stale(0.3)
    assert not PatchGuard(max_impulse=0, max_plateau=0, max_tilt=0, height_center=0, max_height=0).stale(100.0)
    with pytest.raises(ConfigError, match="max_map_age"):
        PatchGuard(max_impulse=0, max_plateau=0, max_tilt=0, height_center=0, max_height=0, max_map_age=-1.0)
    clean = _observation(0.0)
    old = TerrainObservation(state=clean.state, heightmap=clean.heightmap, dt=0.1, map_age=0.5)
    net = load_default()
    plain, guarded = TCBFBarrier(net), TCBFBarrier(net, guard=guard)
    u = torch.tensor([[0.5, 0.0]], dtype=torch.float32)
    assert plain.h_now(old) == plain.h_now(clean) > 0  # the network cannot see the age
    assert guarded.h_now(old) <= -guard.unsafe_value and bool((guarded.h_next(old, u) <= -1.0).all())
    assert guarded.h_now(clean) == plain.h_now(clean)
    with pytest.raises(InputError, match="map_age"):
        TerrainObservation(state=clean.state, heightmap=clean.heightmap, map_age=-0.1)


def test_a_jumping_pose_is_flagged_by_its_jump():
    guard = PatchGuard(
        max_impulse=0.005, max_plateau=0.3, max_tilt=0.5, height_center=-0.06, max_height=0.1, max_pose_jump=0.05
    )
    assert not guard.jumped(0.05) and guard.jumped(0.051)
    assert not PatchGuard(max_impulse=0, max_plateau=0, max_tilt=0, height_center=0, max_height=0).jumped(10.0)
    for bad in (-0.01, math.nan, True, "far"):
        with pytest.raises(ConfigError, match="max_pose_jump"):
            PatchGuard(max_impulse=0, max_plateau=0, max_tilt=0, height_center=0, max_height=0, max_pose_jump=bad)
    clean = _observation(0.0)
    moved = TerrainObservation(state=clean.state, heightmap=clean.heightmap, dt=0.1, pose_jump=0.12)
    small = TerrainObservation(state=clean.state, heightmap=clean.heightmap, dt=0.1, pose_jump=0.02)
    assert guard.rejects(moved) and not guard.rejects(small) and not guard.rejects(clean)
    assert not guard.rejects(object())  # an observation without the record passes
    net = load_default()
    plain, guarded = TCBFBarrier(net), TCBFBarrier(net, guard=guard)
    u = torch.tensor([[0.5, 0.0], [0.2, 0.3]], dtype=torch.float32)
    assert plain.h_now(moved) == plain.h_now(clean) > 0  # the network cannot see the jump
    assert guarded.h_now(moved) <= -guard.unsafe_value and bool((guarded.h_next(moved, u) <= -1.0).all())
    assert guarded.h_now(small) == plain.h_now(clean)
    for bad in (-0.1, math.inf, math.nan, "x"):
        with pytest.raises(InputError, match="pose_jump"):
            TerrainObservation(state=clean.state, heightmap=clean.heightmap, pose_jump=bad)


def test_a_guard_file_without_the_newer_limits_loads(tmp_path):
    guard = PatchGuard(max_impulse=0.005, max_plateau=0.3, max_tilt=0.5, height_center=-0.06, max_height=0.1)
    doc = guard.to_dict()
    del doc["max_pose_jump"]
    (tmp_path / "old.guard.json").write_text(json.dumps(doc))
    back = PatchGuard.load(tmp_path / "old.guard.json")
    assert back == guard and back.max_pose_jump is None


# ------------------------------------------------------------------ the clipped-top check
def _rock(height: float = 0.2, width: float = 0.05) -> np.ndarray:
    """Level floor 6 cm below the robot with one round rock centred on a cell."""
    r, c = np.mgrid[0:100, 0:40] * 0.008
    return -0.06 + height * np.exp(-((r - 0.4) ** 2 + (c - 0.16) ** 2) / (2 * width**2))


def _raised_pad(height: float = 0.015, blend: float = 0.12) -> np.ndarray:
    """Level floor, its front fifth raised by ``height`` over a smoothstep ``blend`` [m] long: a large
    flat top, just above the median, that falls away gently (like the flattened lanes and pads)."""
    s = np.arange(100) * 0.008
    t = np.clip((s - (0.8 - 0.16 - blend)) / blend, 0.0, 1.0)
    return np.repeat((-0.06 + height * t * t * (3 - 2 * t))[:, None], 40, axis=1)


def _clip_guard(**kw) -> PatchGuard:
    return PatchGuard(
        max_impulse=0.005, max_plateau=0.22, max_tilt=0.5, height_center=-0.06, max_height=0.1, max_clipped=0.01, **kw
    )


def test_a_saturated_rock_is_flagged_by_its_clipped_top_not_a_round_rock_level_ground_or_a_pad():
    rock = _rock()
    sat = apply_fault("saturated", rock, np.random.default_rng(0), severity=3)
    P = torch.as_tensor(np.stack([rock, sat, np.full((100, 40), -0.06), _raised_pad()]))
    clipped, plateau = clipped_share(P).numpy(), plateau_share(P).numpy()
    # the sawn-off rock: a flat top of about 11 % of the cells whose edge drops at once
    assert 0.05 < plateau[1] < 0.22  # below the plateau limit: the plateau check alone misses it
    assert clipped[1] > 0.05
    assert clipped[0] < 1e-3  # the round rock's top is one cell
    assert clipped[2] == 0.0  # level ground is its own median
    assert plateau[3] > 0.15 and clipped[3] == 0.0  # a large flat top that falls away gently
    guard = _clip_guard()
    v = guard.violations(P, torch.zeros(4, 2, dtype=P.dtype))
    assert v["clipped"].tolist() == [False, True, False, False]
    assert not v["plateau"].any()
    assert guard.flags(P, at_pose=False).tolist() == [False, True, False, False]
    # a steeper threshold than the flank's drop per cell turns it off; the default (3 mm) is stored
    assert not bool(_clip_guard(clip_edge_tol=0.05).flags(P[1:2], at_pose=False)[0])
    assert guard.clip_edge_tol == 0.003
    for bad in ({"max_clipped": -0.01}, {"clip_edge_tol": math.nan}):
        with pytest.raises(ConfigError):
            PatchGuard(max_impulse=0, max_plateau=0, max_tilt=0, height_center=0, max_height=0, **bad)


def test_a_fitted_guard_checks_the_clipped_top_with_its_floor_and_says_which_quantile():
    train = np.stack([_rock(height=a, width=w) for a in (0.05, 0.1, 0.2) for w in (0.03, 0.05, 0.08)])
    guard = PatchGuard.fit(train, np.zeros((len(train), 2)), quantile=0.99, floors={"max_tilt": 0.5})
    assert guard.max_clipped == 0.01  # round rocks: their statistic lies below the floor
    assert guard.provenance["statistic_quantiles"]["clipped"] < 0.01
    assert guard.provenance["floors"]["max_clipped"] == 0.01
    sat = np.stack([apply_fault("saturated", p, np.random.default_rng(0), severity=3) for p in train[-3:]])
    assert guard.flags(torch.as_tensor(sat), at_pose=False).all()
    assert not guard.flags(torch.as_tensor(train), at_pose=False).any()


def _random_patches(n: int, seed: int) -> np.ndarray:
    """Terrain, faulted terrain, clipped rocks of random size and raw noise, with unknown cells."""
    rng = np.random.default_rng(seed)
    out = list(_terrain_patches(n, seed))
    for k in range(n):
        rock = _rock(height=rng.uniform(0.02, 0.3), width=rng.uniform(0.02, 0.1)) + rng.normal(0, 0.001, (100, 40))
        out.append(apply_fault("saturated", rock, rng, severity=int(rng.integers(1, 4))))
        name = list(SENSOR_FAULTS)[k % len(SENSOR_FAULTS)]
        out.append(apply_fault(name, out[k], rng, severity=int(rng.integers(1, 4))))
        noise = rng.uniform(-0.1, 0.1, (100, 40))
        noise[rng.random((100, 40)) < 0.1] = np.nan
        out.append(noise)
    return np.asarray(out, dtype=np.float32)


def test_the_numpy_twin_of_the_guard_agrees_with_the_torch_guard(tmp_path):
    P = _random_patches(24, 7)
    att = np.random.default_rng(1).normal(0, 0.05, (len(P), 2)).astype(np.float32)
    guard = _clip_guard(impulse_tol=0.03)
    limits = GuardLimits.load(guard.save(tmp_path / "g.guard.json")).as_dict()
    assert limits["max_clipped"] == 0.01 and limits["clip_edge_tol"] == 0.003
    for at_pose in (True, False):
        ref = guard.flags(torch.from_numpy(P), torch.from_numpy(att), PatchSpec(), at_pose=at_pose).numpy()
        got = guard_flags(limits, P, att, PatchSpec(), at_pose=at_pose)
        np.testing.assert_array_equal(got, ref)
    # the clipped check is what decides some of them, in both twins
    off = {**limits, "max_clipped": None}
    only_clipped = guard_flags(limits, P, None, PatchSpec(), at_pose=False) & ~guard_flags(
        off, P, None, PatchSpec(), at_pose=False
    )
    clipped = guard.violations(torch.from_numpy(P), at_pose=False)["clipped"].numpy()
    assert only_clipped.sum() >= 5 and clipped[only_clipped].all()
    assert (~clipped).sum() >= 5


def test_a_guard_file_without_the_clipped_check_loads_with_the_check_off(tmp_path):
    new = _clip_guard()
    doc = new.to_dict()
    del doc["max_clipped"], doc["clip_edge_tol"]  # a guard file written before the check existed
    path = tmp_path / "old.guard.json"
    path.write_text(json.dumps(doc))
    old = PatchGuard.load(path)
    assert old.max_clipped is None and old.clip_edge_tol == 0.003
    limits = GuardLimits.load(path)
    assert limits.max_clipped is None and limits.clip_edge_tol == 0.003
    sat = apply_fault("saturated", _rock(), np.random.default_rng(0), severity=3)[None]
    assert bool(new.flags(torch.as_tensor(sat), at_pose=False)[0])
    assert "clipped" not in old.violations(torch.as_tensor(sat), at_pose=False)
    assert not bool(old.flags(torch.as_tensor(sat), at_pose=False)[0])
    assert not guard_flags(limits.as_dict(), sat.astype(np.float32), None, PatchSpec(), at_pose=False)[0]
    assert PatchGuard.load(new.save(tmp_path / "new.guard.json")) == new
