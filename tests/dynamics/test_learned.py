"""The learned forward dynamics: geometry baseline, interface, gradients, training, files."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from safefilter.data.dataset import DatasetMetadata, TransitionDataset, split_by_testbed
from safefilter.dynamics import HeightField, KinodynamicModel
from safefilter.dynamics.learned import (
    DynamicsTrainConfig,
    ForwardDynamicsNet,
    LearnedDynamicsConfig,
    LearnedKinodynamicModel,
    analytic_on_patch,
    default_dynamics_path,
    dynamics_targets,
    load_default_dynamics,
    load_learned_dynamics,
    save_learned_dynamics,
    train_learned_dynamics,
)
from safefilter.errors import FileFormatError, InputError
from safefilter.terrain import HeightMap, PatchSpec, extract_patches

F64 = torch.float64


def hills(n: int = 300, res: float = 0.008, seed: int = 0) -> HeightMap:
    rng = np.random.default_rng(seed)
    a, b, c = rng.uniform(1.5, 3.0, 3)
    x = np.arange(n) * res
    X, Y = np.meshgrid(x, x, indexing="ij")
    return HeightMap(0.08 * np.sin(a * X) * np.cos(b * Y) + 0.04 * c * X, res)


def standing(hm: HeightMap, x: float, y: float, yaw: float) -> torch.Tensor:
    kin = KinodynamicModel()
    t = lambda v: torch.tensor(v, dtype=F64)  # noqa: E731
    return kin.pose_on_terrain(t(x), t(y), t(yaw), HeightField(hm, dtype=F64))


def untrained(seed: int = 0) -> LearnedKinodynamicModel:
    torch.manual_seed(seed)
    return LearnedKinodynamicModel(ForwardDynamicsNet(LearnedDynamicsConfig()).double())


U3 = torch.tensor([[0.8, 0.3], [-0.5, 0.2], [1.5, -0.9]], dtype=F64)


def test_analytic_model_on_the_patch_equals_the_analytic_model_on_the_map():
    hm = hills()
    st = standing(hm, 1.2, 1.1, 0.7)
    kin = KinodynamicModel()
    nxt = kin.step(st.expand(3, 6), U3, HeightField(hm, dtype=F64), 0.1)
    patch = extract_patches(hm, st[[0, 1, 5]].numpy(), PatchSpec(), z_ref=float(st[2])).heights
    pred = analytic_on_patch(kin, torch.tensor(patch).expand(3, 100, 40), st[4].expand(3), U3, 0.1, PatchSpec())
    # the patch resamples the map (bilinear twice): agreement to a fraction of a millimetre / milliradian
    np.testing.assert_allclose(pred.numpy(), dynamics_targets(st.expand(3, 6).numpy(), nxt.numpy()), atol=2e-4)


def test_step_has_the_analytic_interface_and_batches():
    hm = hills()
    model = untrained()
    st = standing(hm, 1.2, 1.1, 0.7)
    out = model.step(st, U3, hm, 0.1)
    assert out.shape == (3, 6)
    rows = torch.stack([model.step(st, U3[i], HeightField(hm), 0.1) for i in range(3)])
    torch.testing.assert_close(out, rows)
    np.testing.assert_allclose(model.next_pose(st.numpy(), U3.numpy(), hm, 0.1).numpy(), out.numpy())
    # an untrained residual network starts close to the geometry
    analytic = KinodynamicModel().step(st.expand(3, 6), U3, HeightField(hm, dtype=F64), 0.1)
    assert torch.allclose(out[:, :2], analytic[:, :2], atol=0.02)
    with pytest.raises(InputError, match="0.1 s"):
        model.step(st, U3, hm, 0.05)
    with pytest.raises(InputError, match="HeightMap"):
        model.step(st, U3, "map", 0.1)


def test_gradcheck_in_float64():
    hm = hills()
    model = untrained()
    st = standing(hm, 1.2, 1.1, 0.7)
    u = torch.tensor([[0.6, 0.15], [0.9, -0.2]], dtype=F64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda u: model.step(st, u, hm, 0.1), (u,), eps=1e-6, atol=1e-6, rtol=1e-4)


def _slip_dataset(n_testbeds: int = 8, per: int = 60, slip: float = 0.7, seed: int = 0) -> TransitionDataset:
    """Transitions whose true displacement is ``slip`` × the analytic one, on hilly maps."""
    rng = np.random.default_rng(seed)
    kin = KinodynamicModel()
    cols = {k: [] for k in ("patch_t", "state_t", "state_next", "u")}
    for tb in range(n_testbeds):
        hm = hills(seed=tb)
        hf = HeightField(hm, dtype=F64)
        for _ in range(per):
            st = standing(hm, *rng.uniform(0.8, 1.6, 2), rng.uniform(-np.pi, np.pi))
            u = torch.tensor([rng.uniform(0.2, 1.5), rng.uniform(-0.5, 0.5)], dtype=F64)
            full = kin.step(st, u, hf, 0.1)
            xy = st[:2] + slip * (full[:2] - st[:2])
            nxt = kin.pose_on_terrain(xy[0], xy[1], full[5], hf)
            cols["patch_t"].append(extract_patches(hm, st[[0, 1, 5]].numpy(), z_ref=float(st[2])).heights)
            cols["state_t"].append(st.numpy())
            cols["state_next"].append(nxt.numpy())
            cols["u"].append(u.numpy())
    n = n_testbeds * per
    p = np.array(cols["patch_t"], dtype=np.float32)
    u = np.array(cols["u"], dtype=np.float32)
    tb = np.repeat(np.arange(n_testbeds), per)
    return TransitionDataset(
        patch_t=p, u_t=u, patch_next=p, u_next=u, state_t=np.array(cols["state_t"]),
        state_next=np.array(cols["state_next"]), label_unsafe=np.zeros(n, bool), next_unsafe=np.zeros(n, bool),
        unsafe_reason=np.zeros(n, np.uint8), testbed_id=tb, drive_id=tb, step=np.tile(np.arange(per), n_testbeds),
        difficulty=np.zeros(n, np.int8), metadata=DatasetMetadata(control_dt=0.1),
    )


def test_training_learns_what_the_geometry_misses(tmp_path):
    train, val = split_by_testbed(_slip_dataset(), 0.25, seed=0, stratify=False)
    res = train_learned_dynamics(train, val, DynamicsTrainConfig(epochs=12, seed=0, num_threads=1), progress=False)
    m = res.metrics
    assert m is not None and m.n == len(val)
    # the analytic model overshoots by 30 %; the learned one corrects most of it on unseen maps
    assert m.position_rmse < 0.5 * m.analytic_position_rmse
    assert res.history[-1]["train_loss"] < res.history[0]["train_loss"]
    # files: a round trip gives the same predictions; corruption is a FileFormatError
    w, j = save_learned_dynamics(res.model, tmp_path / "dyn", metrics=m, provenance={"test": True})
    loaded = load_learned_dynamics(j)
    hm = hills(seed=99)
    st = standing(hm, 1.2, 1.1, 0.3).float()
    torch.testing.assert_close(loaded.step(st, U3.float(), hm, 0.1), res.model.step(st, U3.float(), hm, 0.1))
    assert json.loads(j.read_text())["metrics"]["position_rmse"] == pytest.approx(m.position_rmse)
    blob = bytearray(w.read_bytes())
    blob[-5] ^= 0xFF
    w.write_bytes(bytes(blob))
    with pytest.raises(FileFormatError, match="sha256"):
        load_learned_dynamics(j)
    doc = json.loads(j.read_text())
    doc["config"]["hidden"] = [32]
    j.write_text(json.dumps(doc))
    with pytest.raises(FileFormatError):
        load_learned_dynamics(j)
    with pytest.raises(FileFormatError, match="does not exist"):
        load_learned_dynamics(tmp_path / "missing.json")


@pytest.mark.slow
def test_the_shipped_model_beats_the_geometry_on_regenerated_test_drives():
    """Recompute the shipped model's one-step errors on a few freshly simulated drives.

    The drives are the first 6 of the model's test collection (MODEL_CARD.md: ``safefilter collect
    --drives 300 --seed 2 --testbeds 12 --testbed-offset 36 --difficulties low,medium,high``, on
    training-split testbeds no training run saw; drive i is a pure function of the seed, i and the
    config), re-driven in the MuJoCo world now: ≈ 360 transitions, ≈ 5 s. On them the learned
    model must beat the analytic one it corrects by a clear margin (on the full test set: position
    11.8 vs 27.8 mm, roll 0.047 vs 0.116 rad, pitch 0.033 vs 0.091 rad, z 4.8 vs 22.4 mm), and its
    errors must be of the size its metrics file claims for that set (within a factor 2: a small
    sample, and MuJoCo and torch differ a little between machines).
    """
    pytest.importorskip("mujoco")
    pytest.importorskip("gymnasium")
    from safefilter.data.collect import CollectConfig, collect
    from safefilter.dynamics.learned.train import evaluate_dynamics

    model = load_default_dynamics()
    stored = json.loads(default_dynamics_path().read_text())["metrics"]["test"]
    config = CollectConfig(testbeds_per_difficulty=12, testbed_offset=36, difficulties=("low", "medium", "high"))
    data = collect(6, seed=2, config=config, workers=1, progress=False).dataset
    m = evaluate_dynamics(model, data)
    assert m.n > 200
    for name in ("position", "roll", "pitch", "z"):
        learned, analytic = getattr(m, f"{name}_rmse"), getattr(m, f"analytic_{name}_rmse")
        assert learned < 0.75 * analytic, (name, learned, analytic)
        assert stored[f"{name}_rmse"] / 2 < learned < 2 * stored[f"{name}_rmse"], (name, learned, stored)
    assert m.yaw_rmse < m.analytic_yaw_rmse
    # the closed loop's entry point gives the same one-step prediction as the batch one
    hm = hills()
    st = standing(hm, 1.2, 1.1, 0.7)
    out = model.next_pose(st.numpy(), U3.numpy(), hm, 0.1)
    assert out.shape == (3, 6) and bool(torch.isfinite(out).all())
    assert float((out[:, :2] - st[:2].to(out.dtype)).norm(dim=1).max()) < 0.2  # 0.1 s at ≤ 1.5 m/s
