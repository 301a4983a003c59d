"""TCBFBarrier: gradients (float64 gradcheck, both paths), conventions, caching, the filter on a cliff,
a short training on patches cut from generated maps, and the shipped default model."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from safefilter import FilterStatus, SafetyFilter, check_barrier
from safefilter.barriers.observation import TerrainObservation
from safefilter.barriers.tcbf import (
    TCBF,
    TCBFBarrier,
    TCBFConfig,
    TrainConfig,
    default_model_path,
    load_default,
    read_model_info,
    train_tcbf,
)
from safefilter.data.dataset import REASON_FLAGS, DatasetMetadata, TransitionDataset, balance, split_by_testbed
from safefilter.dynamics import HeightField, KinodynamicModel
from safefilter.dynamics.learned import ForwardDynamicsNet, LearnedDynamicsConfig, LearnedKinodynamicModel
from safefilter.errors import BarrierError, ConfigError, InputError
from safefilter.terrain import HeightMap, MapTensor, PatchSpec, extract_patches, extract_patches_torch, generate

F64 = torch.float64


def smooth_map(n: int = 240, res: float = 0.008, unknown_strip: bool = True) -> HeightMap:
    x = np.arange(n) * res
    X, Y = np.meshgrid(x, x, indexing="ij")
    h = 0.06 * np.sin(2.2 * X) * np.cos(1.7 * Y) + 0.03 * X
    if unknown_strip:
        h[:, :60] = np.nan  # unknown to the robot's right, reached by the patch's edge
    return HeightMap(h, res)


def observation(hm: HeightMap, pose=(0.8, 0.62, 0.4), last=(0.5, 0.1)) -> TerrainObservation:
    kin = KinodynamicModel()
    t = lambda v: torch.tensor(v, dtype=F64)  # noqa: E731
    state = kin.pose_on_terrain(t(pose[0]), t(pose[1]), t(pose[2]), HeightField(hm, dtype=F64)).numpy()
    return TerrainObservation(state=state, heightmap=hm, last_command=np.array(last), dt=0.1)


def random_model(seed: int = 0, dtype=torch.float32) -> TCBF:
    torch.manual_seed(seed)
    return TCBF(TCBFConfig()).to(dtype)


# ------------------------------------------------------------------ gradients
def test_gradcheck_float64():
    barrier = TCBFBarrier(random_model(dtype=F64))
    assert barrier.dtype == F64
    obs = observation(smooth_map())
    u = torch.tensor([0.6, 0.15], dtype=F64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda u: barrier.h_next(obs, u), (u,), eps=1e-6, atol=1e-7, rtol=1e-4)
    U = torch.tensor([[0.6, 0.15], [1.2, -0.3], [-0.4, 0.1]], dtype=F64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda U: barrier.h_next(obs, U), (U,), eps=1e-6, atol=1e-7, rtol=1e-4)
    check_barrier(barrier, obs, np.array([0.6, 0.15]))  # the library's plug-in checker


def test_gradient_flows_through_the_pose_and_the_command():
    """∇_u h_next = (path through the predicted pose's patch) + (path through the command input)."""
    model = random_model(dtype=F64)
    barrier = TCBFBarrier(model)
    hm = smooth_map()
    obs = observation(hm)
    kin = KinodynamicModel()
    hf = HeightField(hm, dtype=F64)
    mt = MapTensor(hm, dtype=F64)
    st = torch.tensor(obs.state, dtype=F64)
    z_stay = kin.next_pose(st[None], torch.zeros(1, 2, dtype=F64), hf, 0.1)[0, 2]
    u0 = torch.tensor([0.7, 0.2], dtype=F64)

    def patch_of(u):
        nxt = kin.next_pose(st[None], u[None], hf, 0.1)[0]
        return extract_patches_torch(mt, nxt[[0, 1, 5]][None], z_ref=(st[2] + nxt[2] - z_stay)[None],
                                     nan_unknown=True).heights

    u = u0.clone().requires_grad_(True)
    (g_total,) = torch.autograd.grad(barrier.h_next(obs, u), u)
    u = u0.clone().requires_grad_(True)
    (g_pose,) = torch.autograd.grad(model(patch_of(u), u0[None])[0], u)
    u = u0.clone().requires_grad_(True)
    (g_cmd,) = torch.autograd.grad(model(patch_of(u0).detach(), u[None])[0], u)
    assert float(barrier.h_next(obs, u0)) == pytest.approx(float(model(patch_of(u0), u0[None])[0]), abs=1e-12)
    torch.testing.assert_close(g_total, g_pose + g_cmd, rtol=1e-9, atol=1e-12)
    assert float(g_pose.abs().max()) > 1e-6 and float(g_cmd.abs().max()) > 1e-6  # both paths contribute


# ------------------------------------------------------------------ conventions
def test_h_now_uses_the_training_patch_convention_and_standing_still_keeps_it():
    model = random_model()
    barrier = TCBFBarrier(model)
    hm = smooth_map()
    obs = observation(hm)
    s = obs.state
    # the collection's patch: numpy extraction at the pose, relative to the robot's z, NaN unknown
    patch = extract_patches(hm, s[[0, 1, 5]], PatchSpec(), z_ref=s[2], nan_unknown=True).heights
    assert np.isnan(patch).any()
    with torch.no_grad():
        expected = float(model(torch.tensor(patch[None], dtype=torch.float32),
                               torch.tensor(obs.last_command[None], dtype=torch.float32))[0])
        assert barrier.h_now(obs) == pytest.approx(expected, abs=1e-5)
        # v = 0: the robot stays where it is, so h_next(0) reads the current patch
        still = float(model(torch.tensor(patch[None], dtype=torch.float32), torch.zeros(1, 2))[0])
        assert float(barrier.h_next(obs, torch.zeros(2))) == pytest.approx(still, abs=1e-5)


def test_batched_h_next_matches_single_calls_and_caches_the_map():
    barrier = TCBFBarrier(random_model())
    obs = observation(smooth_map())
    U = torch.tensor([[0.3, 0.0], [1.0, 0.5], [-0.5, -0.2], [2.0, 1.0]])
    with torch.no_grad():
        batch = barrier.h_next(obs, U)
        rows = torch.stack([barrier.h_next(obs, U[i]) for i in range(4)])
    assert batch.shape == (4,) and barrier.h_next(obs, U.reshape(2, 2, 2)).shape == (2, 2)
    torch.testing.assert_close(batch, rows, atol=1e-5, rtol=1e-5)
    cached = [v for k, v in obs.cache.items() if k[0] == "safefilter.map"]
    assert len(cached) == 1 and isinstance(cached[0][0], MapTensor)
    barrier.h_next(obs, U)
    assert [v for k, v in obs.cache.items() if k[0] == "safefilter.map"][0][0] is cached[0][0]


def test_the_map_crop_changes_no_value():
    model = random_model()
    full, cropped = TCBFBarrier(model, crop=False), TCBFBarrier(model)
    rng = np.random.default_rng(0)
    h = np.cumsum(rng.normal(0, 0.004, (360, 360)), axis=0)  # a large rough map, 2.9 m a side
    h[rng.random(h.shape) < 0.2] = np.nan
    h[:, 200:] = np.nan
    h[100, 100] = -0.5  # the lowest known cell lies outside the crop: the fill must still use it
    hm = HeightMap(h, 0.008)
    U = torch.tensor([[2.1, 0.0], [1.5, 2.0], [-0.8, -0.5], [0.0, 0.0]])
    for pose in ((1.4, 1.5, 0.5), (0.3, 0.3, 2.5)):
        obs = TerrainObservation(state=np.array([*pose[:2], 0.05, 0.0, 0.0, pose[2]]), heightmap=hm, dt=0.1)
        with torch.no_grad():
            torch.testing.assert_close(cropped.h_next(obs, U), full.h_next(obs, U), atol=1e-5, rtol=1e-5)
        assert cropped.h_now(obs) == pytest.approx(full.h_now(obs), abs=1e-5)
    crop_map = [v for k, v in obs.cache.items() if k[0] == "safefilter.map" and k[2] is not None][0][0]
    assert crop_map.shape[0] < hm.shape[0]


def test_construction_errors_and_observation_type():
    with pytest.raises(ConfigError, match="TCBF"):
        TCBFBarrier("model")
    with pytest.raises(ConfigError, match="patch_spec"):
        TCBFBarrier(random_model(), patch_spec=PatchSpec(rows=50))
    with pytest.raises(ConfigError, match="next_pose"):
        TCBFBarrier(random_model(), model_dynamics=object())
    flt = SafetyFilter([TCBFBarrier(random_model())], [-0.8, -2.7], [2.1, 2.7])
    with pytest.raises(BarrierError, match="TerrainObservation"):
        flt.filter(np.array([0.5, 0.0]), np.zeros(6))


def test_learned_dynamics_plugs_in():
    torch.manual_seed(1)
    dyn = LearnedKinodynamicModel(ForwardDynamicsNet(LearnedDynamicsConfig()))
    barrier = TCBFBarrier(random_model(), model_dynamics=dyn)
    obs = observation(smooth_map())
    lin = barrier.linearize(obs, np.array([0.8, 0.1]))
    assert np.isfinite(lin.value) and np.all(np.isfinite(lin.grad)) and np.any(lin.grad != 0)
    assert barrier.evaluate_next(obs, np.array([[0.8, 0.1], [0.2, 0.0]])).shape == (2,)


# ------------------------------------------------------------------ a cliff: training and the filter
CLIFF_DROP = 0.3


def cliff_testbed(seed: int, x_edge: float) -> HeightMap:
    """A generated low-difficulty bed that drops by 0.3 m beyond x = x_edge."""
    hm = generate("low", seed=seed).heightmap
    x = hm.origin[0] + np.arange(hm.shape[0]) * hm.resolution
    return hm.with_heights(hm.heights - CLIFF_DROP * (x[:, None] >= x_edge))


def cliff_dataset(n_testbeds: int = 8, per: int = 40, seed: int = 0) -> TransitionDataset:
    """Patches cut from generated maps: far from the edge (safe) or 0.15–0.4 m before it, facing it (unsafe)."""
    rng = np.random.default_rng(seed)
    rows = {k: [] for k in ("p0", "p1", "u", "s0", "s1", "unsafe", "tb")}
    for tb in range(n_testbeds):
        x_edge = rng.uniform(2.5, 3.2)
        hm = cliff_testbed(tb, x_edge)
        for i in range(per):
            unsafe = i % 2 == 1
            if unsafe:
                x, yaw = x_edge - rng.uniform(0.15, 0.4), rng.uniform(-0.5, 0.5)
            else:
                x, yaw = rng.uniform(0.6, x_edge - 1.0), rng.uniform(-np.pi, np.pi)
            y = rng.uniform(0.8, 2.3)
            u = np.array([rng.uniform(0.3, 1.0), rng.uniform(-0.3, 0.3)])
            pose1 = np.array([x + 0.1 * u[0] * np.cos(yaw), y + 0.1 * u[0] * np.sin(yaw), yaw])
            for pose, key, skey in ((np.array([x, y, yaw]), "p0", "s0"), (pose1, "p1", "s1")):
                z = float(hm.height_at(pose[0], pose[1])) + 0.06
                rows[key].append(extract_patches(hm, pose, z_ref=z, nan_unknown=True).heights)
                rows[skey].append([pose[0], pose[1], z, 0.0, 0.0, pose[2]])
            rows["u"].append(u)
            rows["unsafe"].append(unsafe)
            rows["tb"].append(tb)
    n = len(rows["tb"])
    unsafe = np.array(rows["unsafe"])
    tb = np.array(rows["tb"])
    u = np.array(rows["u"], dtype=np.float32)
    return TransitionDataset(
        patch_t=np.array(rows["p0"], dtype=np.float32), u_t=u, patch_next=np.array(rows["p1"], dtype=np.float32),
        u_next=u, state_t=np.array(rows["s0"]), state_next=np.array(rows["s1"]), label_unsafe=unsafe,
        next_unsafe=unsafe, unsafe_reason=np.where(unsafe, REASON_FLAGS["pitch"], 0).astype(np.uint8),
        testbed_id=tb, drive_id=tb, step=np.zeros(n, np.int64), difficulty=np.zeros(n, np.int8),
        metadata=DatasetMetadata(control_dt=0.1),
    )


@pytest.fixture(scope="module")
def cliff_model():
    train, val = split_by_testbed(balance(cliff_dataset(), seed=0), 0.25, seed=0, stratify=False)
    result = train_tcbf(train, val, TrainConfig(epochs=10, lr=3e-3, batch_size=32, seed=0, num_threads=1),
                        progress=False)
    return result


def test_short_training_on_generated_maps_separates_flat_from_cliff(cliff_model):
    m = cliff_model.metrics
    assert m is not None and m.n_safe > 0 and m.n_unsafe > 0
    assert m.accuracy >= 0.9 and m.false_safe_rate <= 0.1


def test_filter_keeps_the_robot_off_the_cliff(cliff_model):
    """Closed loop on a cliff map (the analytic model as the plant): straight at the edge at 1 m/s."""
    x_edge = 2.6
    hm = cliff_testbed(100, x_edge)
    barrier = TCBFBarrier(cliff_model.model, gamma=0.1)
    flt = SafetyFilter([barrier], [-0.8, -2.7], [2.1, 2.7])
    kin = KinodynamicModel()
    hf = HeightField(hm, dtype=F64)

    def drive(filtered: bool):
        t = lambda v: torch.tensor(v, dtype=F64)  # noqa: E731
        state = kin.pose_on_terrain(t(1.3), t(1.5), t(0.0), hf)
        last, xs, statuses = np.zeros(2), [], []
        for _ in range(25):
            u = np.array([1.0, 0.0])
            if filtered:
                obs = TerrainObservation(state=state.numpy(), heightmap=hm, last_command=last, dt=0.1)
                res = flt.filter(u, obs)
                assert res.margin["tcbf"] >= -1e-6 or res.status is not FilterStatus.PROJECTED
                u, _ = res.u, statuses.append(res.status)
            state = kin.step(state, torch.tensor(u, dtype=F64), hf, 0.1)
            last = u
            xs.append(float(state[0]))
        return max(xs), statuses

    x_free, _ = drive(False)
    x_safe, statuses = drive(True)
    assert x_free > x_edge + 0.5  # unfiltered, it drives over the edge
    assert x_safe + 0.156 < x_edge  # filtered, its front wheels stop before it
    assert any(s is not FilterStatus.PASSED for s in statuses)


# ------------------------------------------------------------------ the shipped model
def test_load_default_returns_the_shipped_model_and_its_metrics_match_the_files():
    model = load_default()
    assert isinstance(model, TCBF) and model.num_parameters < 200_000
    info = read_model_info(default_model_path())
    mdoc = json.loads(info.files.metrics.read_text())
    assert mdoc["weights_sha256"] == info.weights_sha256
    assert info.metrics == mdoc["metrics"]
    held = info.metrics["held_out"]
    assert held["n"] >= 800 and held["n_unsafe"] > 0 and held["n_safe"] > 0
    assert held["false_safe_rate"] == pytest.approx(1.0 - held["accuracy_unsafe"])
    assert info.provenance["train_config"]["loss"]["gamma"] == pytest.approx(TCBFBarrier.from_file().gamma)
    size = info.files.weights.stat().st_size
    assert size < 1_000_000
    obs = observation(smooth_map(unknown_strip=False))
    assert np.isfinite(TCBFBarrier.from_file().h_now(obs))


def test_attitude_inputs_reach_the_network_measured_now_and_predicted_next():
    torch.manual_seed(3)
    model = TCBF(TCBFConfig(attitude_inputs=True))
    barrier = TCBFBarrier(model)
    hm = smooth_map()
    obs = observation(hm)
    s = obs.state
    assert abs(s[3]) + abs(s[4]) > 1e-3  # the smooth map tilts the robot
    patch = torch.tensor(extract_patches(hm, s[[0, 1, 5]], PatchSpec(), z_ref=s[2], nan_unknown=True).heights[None])
    last = torch.tensor(obs.last_command[None], dtype=torch.float32)
    with torch.no_grad():
        att = torch.tensor(s[3:5][None], dtype=torch.float32)
        assert barrier.h_now(obs) == pytest.approx(float(model(patch, last, att)[0]), abs=1e-5)
        level = float(model(patch, last, torch.zeros(1, 2))[0])
        assert abs(level - barrier.h_now(obs)) > 1e-6  # the attitude changes h
        # h_next reads the attitude the dynamics model predicts for u
        u = torch.tensor([0.6, 0.2])
        nxt = torch.tensor(barrier.predicted_poses(obs, u.numpy()[None]), dtype=torch.float32)
        z_ref = s[2] + (float(nxt[0, 2]) - float(barrier.predicted_poses(obs, np.zeros((1, 2)))[0, 2]))
        p_next = extract_patches(hm, nxt[0, [0, 1, 5]].numpy(), PatchSpec(), z_ref=z_ref, nan_unknown=True).heights
        expect = float(model(torch.tensor(p_next[None]), u[None], nxt[:, 3:5])[0])
        assert float(barrier.h_next(obs, u)) == pytest.approx(expect, abs=2e-4)
    with pytest.raises(InputError, match="attitude"):
        model(patch, last)
