"""TCBFEnsemble: the members' mean exactly, its file, the barrier over it, calibration, and what it refuses."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from safefilter.barriers.observation import TerrainObservation
from safefilter.barriers.tcbf import (
    TCBF,
    TCBFBarrier,
    TCBFConfig,
    TCBFEnsemble,
    calibrate_offset,
    load_model,
    read_model_info,
    save_ensemble,
    save_model,
    with_offset,
)
from safefilter.dynamics import HeightField, KinodynamicModel
from safefilter.errors import ConfigError, FileFormatError
from safefilter.terrain import HeightMap
from synthetic_data import synthetic

F64 = torch.float64


def _model(seed: int, **cfg) -> TCBF:
    torch.manual_seed(seed)
    return TCBF(TCBFConfig(**cfg)).eval()


def _inputs(batch: int, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    patch = 0.05 * torch.randn(batch, 100, 40, generator=g) - 0.06
    patch[0, 60:, :] = float("nan")  # partly unknown: each member's conservative pass
    u = torch.rand(batch, 2, generator=g) * torch.tensor([1.6, 3.0]) - torch.tensor([0.6, 1.5])
    return patch, u


@pytest.mark.parametrize("batch", [1, 3])
def test_the_ensemble_is_the_members_mean_minus_its_offset(batch):
    a, b = _model(0), _model(1, output_offset=0.02)
    patch, u = _inputs(batch)
    with torch.no_grad():
        expected = (a(patch, u) + b(patch, u)) / 2 - 0.05
        got = TCBFEnsemble([a, b], output_offset=0.05)(patch, u)
        single = TCBFEnsemble([b])(patch, u)
    assert torch.equal(got, expected)  # the same float32 operations
    assert torch.equal(single, b(patch, u))


def test_with_offset_of_an_ensemble_moves_its_own_zero_level():
    ens = TCBFEnsemble([_model(0), _model(1)], output_offset=0.01)
    moved = with_offset(ens, 0.04)
    assert isinstance(moved, TCBFEnsemble) and moved.config.output_offset == pytest.approx(0.05)
    patch, u = _inputs(2)
    with torch.no_grad():
        np.testing.assert_allclose(moved(patch, u).numpy(), (ens(patch, u) - 0.04).numpy(), atol=1e-7)
    assert ens.num_parameters == _model(0).num_parameters * 2


def test_members_must_take_the_same_inputs():
    with pytest.raises(ConfigError):
        TCBFEnsemble([])
    with pytest.raises(ConfigError):
        TCBFEnsemble([_model(0), _model(1, attitude_inputs=True)])
    with pytest.raises(ConfigError):
        TCBFEnsemble([_model(0), _model(1, rows=60)])
    with pytest.raises(ConfigError):
        TCBFEnsemble([_model(0), _model(1).double()])
    with pytest.raises(ConfigError):
        TCBFEnsemble([TCBFEnsemble([_model(0)])])
    with pytest.raises(ConfigError):
        TCBFEnsemble([_model(0)], output_offset=float("nan"))


def _saved(tmp_path, offset=0.03):
    train_config = {"loss": {"gamma": 0.1}}
    for i in range(2):
        save_model(_model(i), tmp_path / f"m{i}", provenance={"train_config": train_config})
    return save_ensemble([tmp_path / "m0.json", tmp_path / "m1.json"], tmp_path / "ens", output_offset=offset,
                         metrics={"note": "x"})


def test_an_ensemble_file_loads_as_the_ensemble_it_describes(tmp_path):
    path = _saved(tmp_path)
    model = load_model(path)
    assert isinstance(model, TCBFEnsemble) and len(model.members) == 2
    patch, u = _inputs(2)
    with torch.no_grad():
        expected = TCBFEnsemble([load_model(tmp_path / "m0.json"), load_model(tmp_path / "m1.json")], output_offset=0.03)
        assert torch.equal(model(patch, u), expected(patch, u))
    info = read_model_info(path)
    assert info.tensors == {} and info.config.output_offset == 0.03 and info.metrics == {"note": "x"}
    assert info.provenance["train_config"]["loss"]["gamma"] == 0.1
    assert TCBFBarrier.from_file(path).gamma == 0.1


def test_an_ensemble_file_whose_member_changed_is_refused(tmp_path):
    path = _saved(tmp_path)
    save_model(_model(7), tmp_path / "m1")  # other weights under the recorded name
    with pytest.raises(FileFormatError, match="other weights"):
        load_model(path)
    doc = json.loads(path.read_text())
    doc["output_offset"] = 0.5  # the metrics were written for another offset
    path.write_text(json.dumps(doc))
    with pytest.raises(FileFormatError, match="another ensemble"):
        read_model_info(path)


def test_the_barrier_over_an_ensemble_gives_the_members_mean_and_its_gradient():
    n = 240
    x = np.arange(n) * 0.008
    X, Y = np.meshgrid(x, x, indexing="ij")
    h = 0.06 * np.sin(2.2 * X) * np.cos(1.7 * Y) + 0.03 * X
    h[:, :60] = np.nan
    hm = HeightMap(h, 0.008)
    t = lambda v: torch.tensor(v, dtype=F64)  # noqa: E731
    state = KinodynamicModel().pose_on_terrain(t(0.8), t(0.62), t(0.4), HeightField(hm, dtype=F64)).numpy()

    def obs():
        return TerrainObservation(state=state, heightmap=hm, last_command=np.array([0.5, 0.1]), dt=0.1)

    a, b = _model(0), _model(1)
    ens = TCBFBarrier(TCBFEnsemble([a, b]))
    ba, bb = TCBFBarrier(_model(0)), TCBFBarrier(_model(1))
    o, oa, ob = obs(), obs(), obs()
    assert ens.h_now(o) == pytest.approx((ba.h_now(oa) + bb.h_now(ob)) / 2, abs=1e-6)
    grads = []
    for bar, ob_ in ((ens, o), (ba, oa), (bb, ob)):
        u = torch.tensor([0.6, 0.15], requires_grad=True)
        v = bar.h_next(ob_, u)
        v.backward()
        grads.append((float(v.detach()), u.grad.numpy().copy()))
    assert grads[0][0] == pytest.approx((grads[1][0] + grads[2][0]) / 2, abs=1e-6)
    np.testing.assert_allclose(grads[0][1], (grads[1][1] + grads[2][1]) / 2, atol=1e-5)


def test_calibration_of_an_ensemble_reaches_the_false_safe_rate():
    ds = synthetic(n_testbeds=4, per_testbed=16, seed=2)
    ens = TCBFEnsemble([_model(0), _model(1)])
    delta = calibrate_offset(ens, ds, max_false_safe=0.0)
    cal = with_offset(ens, delta)
    with torch.no_grad():
        h = cal(torch.as_tensor(ds.patch_t, dtype=torch.float32), torch.as_tensor(ds.u_t, dtype=torch.float32)).numpy()
    assert ds.label_unsafe.any() and not (h[ds.label_unsafe] >= 0).any()


def test_the_onnx_export_refuses_an_ensemble(tmp_path):
    pytest.importorskip("onnx")
    from safefilter.barriers.tcbf import export_onnx

    with pytest.raises(ConfigError, match="ensemble"):
        export_onnx(tmp_path / "onnx", _saved(tmp_path), dynamics=None)
