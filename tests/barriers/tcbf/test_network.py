"""The T-CBF network (shapes, normalization, NaN handling, gradcheck) and its model files."""

from __future__ import annotations

import dataclasses

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
import safetensors.torch
import torch

from safefilter.barriers.tcbf import io as tcbf_io
from safefilter.barriers.tcbf.io import (
    load_default,
    load_model,
    read_model_info,
    save_model,
)
from safefilter.barriers.tcbf.network import HEADS, TCBF, TCBFConfig
from safefilter.errors import ConfigError, FileFormatError, InputError

TINY = dict(
    rows=12,
    cols=8,
    conv_channels=(3, 4),
    conv_kernels=(2, 3),
    conv_strides=(2, 2),
    feature_dim=6,
    encoder_hidden=(5,),
    encoder_dim=4,
    head_hidden=(5,),
)


def _model(seed: int = 0, **overrides) -> TCBF:
    torch.manual_seed(seed)
    return TCBF(TCBFConfig(**overrides))


def _inputs(cfg: TCBFConfig, b: int = 3, *, seed: int = 1, dtype=torch.float32, nan_frac: float = 0.0):
    g = torch.Generator().manual_seed(seed)
    patch = (torch.rand(b, cfg.rows, cfg.cols, generator=g, dtype=dtype) - 0.5) * 0.6  # |h| < 0.3 m < clip
    if nan_frac:
        patch[torch.rand(patch.shape, generator=g) < nan_frac] = float("nan")
    u = torch.stack([torch.rand(b, generator=g, dtype=dtype) * 1.5, torch.randn(b, generator=g, dtype=dtype)], 1)
    return patch, u


# ---------------------------------------------------------------- network
def test_default_size_and_output_shape():
    m = _model()
    assert 50_000 <= m.num_parameters <= 100_000
    patch, u = _inputs(m.config, 5)
    h = m(patch, u)
    assert h.shape == (5,) and h.dtype == torch.float32 and torch.isfinite(h).all()
    # batch elements are independent
    assert torch.allclose(m(patch[2:3], u[2:3]), h[2:3], atol=1e-6)


def test_normalize_clips_scales_fills_and_masks():
    m = TCBF(TCBFConfig(**TINY, height_clip=0.5, unknown_fill=-1.0))
    patch = torch.zeros(1, 12, 8)
    patch[0, 0, 0] = 0.25
    patch[0, 0, 1] = 0.9  # clipped to +0.5 m → +1
    patch[0, 0, 2] = -2.0  # clipped → −1
    patch[0, 0, 3] = float("nan")
    x = m.normalize(patch)
    assert x.shape == (1, 2, 12, 8)
    assert x[0, 0, 0, :5].tolist() == [0.5, 1.0, -1.0, -1.0, 0.0]
    assert x[0, 1, 0, :5].tolist() == [1.0, 1.0, 1.0, 0.0, 1.0]
    assert torch.isfinite(x).all()


@pytest.mark.parametrize("head", sorted(HEADS))
def test_gradcheck_wrt_u_and_patch_float64(head):
    m = _model(3, **TINY, head=head).double()
    patch, u = _inputs(m.config, 2, dtype=torch.float64)
    patch.requires_grad_(True)
    u.requires_grad_(True)
    assert torch.autograd.gradcheck(lambda p, v: m(p, v), (patch, u), eps=1e-6, atol=1e-6)


def test_gradcheck_with_unknown_cells():
    m = _model(4, **TINY).double()
    patch, u = _inputs(m.config, 2, dtype=torch.float64, nan_frac=0.3)
    assert torch.isnan(patch).any()
    patch.requires_grad_(True)
    u.requires_grad_(True)
    assert torch.autograd.gradcheck(lambda p, v: m(p, v), (patch, u), eps=1e-6, atol=1e-6)


@pytest.mark.parametrize("nan_frac", [0.2, 1.0])
def test_nan_patches_give_finite_h_and_gradients(nan_frac):
    m = _model()
    patch, u = _inputs(m.config, 4, nan_frac=nan_frac)
    patch.requires_grad_(True)
    u.requires_grad_(True)
    h = m(patch, u)
    assert torch.isfinite(h).all()
    g_patch, g_u = torch.autograd.grad(h.sum(), (patch, u))
    assert torch.isfinite(g_u).all() and torch.isfinite(g_patch).all()
    assert g_u.abs().sum() > 0  # h depends on the command
    assert (g_patch[torch.isnan(patch)] == 0).all()
    # parameter gradients are finite too (training on maps with holes)
    m.zero_grad()
    m(patch.detach(), u.detach()).sum().backward()
    assert all(torch.isfinite(p.grad).all() for p in m.parameters())


def test_mask_channel_distinguishes_unknown_from_fill_value():
    m = _model(5, unknown_fill=0.0)
    patch, u = _inputs(m.config, 1)
    known = patch.clone()
    known[0, 40:60, 10:30] = 0.0  # the value unknown cells are filled with
    unknown = known.clone()
    unknown[0, 40:60, 10:30] = float("nan")
    assert torch.equal(m.normalize(known)[:, 0], m.normalize(unknown)[:, 0])
    assert not torch.allclose(m._h(known, u), m._h(unknown, u))  # the raw network sees the mask


@pytest.mark.parametrize("seed", range(6))
def test_unknown_cells_are_never_judged_safer_than_known_flat_for_any_weights(seed):
    m = _model(seed)
    patch, u = _inputs(m.config, 4)
    patch[:, 50:, :] = float("nan")  # everything ahead of the centre unknown
    flat = torch.nan_to_num(patch, nan=m.config.ground_fill)  # known level ground there
    h_unknown, h_flat = m(patch, u), m(flat, u)
    assert (h_unknown <= h_flat).all()
    assert torch.equal(h_unknown, torch.minimum(m._h(patch, u), m._h(flat, u)))
    # switched off, the raw network decides alone (and is not conservative for every seed)
    raw = TCBF(dataclasses.replace(m.config, conservative_unknown=False))
    raw.load_state_dict(m.state_dict())
    assert torch.equal(raw(patch, u), m._h(patch, u))



@pytest.mark.parametrize("seed", range(4))
def test_one_partly_unknown_patch_takes_the_smaller_branch_with_its_value_and_gradient(seed):
    # batch 1 (the filter's case) keeps only the chosen branch's graph; value and gradient must be
    # torch.minimum's exactly (ties, where torch.minimum splits the gradient, have measure zero)
    m = _model(seed)
    patch, u = _inputs(m.config, 1, seed=seed + 10)
    patch[:, 60:, :] = float("nan")
    flat = torch.nan_to_num(patch, nan=m.config.ground_fill)
    p1, u1 = patch.clone().requires_grad_(True), u.clone().requires_grad_(True)
    g1 = torch.autograd.grad(m(p1, u1).sum(), (p1, u1))
    p2, u2 = patch.clone().requires_grad_(True), u.clone().requires_grad_(True)
    f2 = torch.nan_to_num(p2, nan=m.config.ground_fill)
    ref = torch.minimum(m._h(p2, u2), m._h(f2, u2))
    g2 = torch.autograd.grad(ref.sum(), (p2, u2))
    assert torch.equal(m(patch, u), ref.detach())
    assert torch.equal(m(patch, u), torch.minimum(m._h(patch, u), m._h(flat, u)))
    assert torch.equal(g1[0], g2[0]) and torch.equal(g1[1], g2[1])

@pytest.mark.parametrize("head", sorted(HEADS))
def test_command_changes_h(head):
    m = _model(6, head=head)
    patch, _ = _inputs(m.config, 1)
    h = m(patch.repeat(3, 1, 1), torch.tensor([[0.0, 0.0], [1.5, 0.0], [0.5, -2.0]]))
    assert len(set(h.tolist())) == 3


def test_float64_model_accepts_float32_inputs():
    m = _model(**TINY).double()
    patch, u = _inputs(m.config, 2)
    assert m(patch, u).dtype == torch.float64


@pytest.mark.parametrize(
    "patch_shape,u_shape",
    [((2, 100, 41), (2, 2)), ((100, 40), (1, 2)), ((2, 100, 40), (2, 3)), ((2, 100, 40), (3, 2))],
)
def test_bad_input_shapes_raise(patch_shape, u_shape):
    m = _model()
    with pytest.raises(InputError):
        m(torch.zeros(patch_shape), torch.zeros(u_shape))


def test_config_json_round_trip_and_validation():
    cfg = TCBFConfig(**TINY, head="concat", activation="tanh", unknown_fill=-0.5)
    back = TCBFConfig.from_json(cfg.to_json())
    assert back == cfg and isinstance(back.conv_channels, tuple)
    assert json.loads(cfg.to_json())["conv_channels"] == [3, 4]
    with pytest.raises(ConfigError, match="unknown"):
        TCBFConfig.from_dict({**cfg.to_dict(), "dropout": 0.1})
    for bad in (
        dict(head="bilinear"),
        dict(activation="gelu2"),
        dict(conv_channels=(8, 16), conv_kernels=(3,), conv_strides=(2, 2)),
        dict(rows=0),
        dict(height_clip=-0.5),
        dict(unknown_fill=2.0),
        dict(ground_fill=0.6),
        dict(ground_fill=float("nan")),
        dict(v_scale=float("inf")),
        dict(conv_channels=(8, "16")),
        dict(rows=1),  # the 2 × 2 stem shrinks one row to nothing
    ):
        with pytest.raises(ConfigError):
            TCBFConfig(**bad)


# ---------------------------------------------------------------- model files
def _saved(tmp_path: Path, **kw):
    m = _model(7, **TINY)
    files = save_model(m, tmp_path / "net", metrics={"accuracy": 0.93}, provenance={"data": "synthetic"}, **kw)
    return m, files


def _same(a: TCBF, b: TCBF) -> bool:
    patch, u = _inputs(a.config, 3, nan_frac=0.1)
    return torch.equal(a(patch, u), b(patch, u))


def test_save_load_round_trip(tmp_path):
    m, files = _saved(tmp_path)
    assert files.weights.name == "net.safetensors" and files.config.name == "net.json"
    assert files.metrics is not None and files.metrics.name == "net.metrics.json"
    doc = json.loads(files.config.read_text())
    assert doc["weights_sha256"] == hashlib.sha256(files.weights.read_bytes()).hexdigest()
    assert doc["tensors"]["features.weight"]["shape"] == list(m.features.weight.shape)
    for path in (files.config, files.weights, tmp_path / "net"):
        loaded = load_model(path)
        assert loaded.config == m.config and not loaded.training
        assert _same(m, loaded)
    info = read_model_info(files.config)
    assert info.metrics == {"accuracy": 0.93} and info.provenance == {"data": "synthetic"}


def test_save_into_directory_and_float64(tmp_path):
    m = _model(8, **TINY).double()
    files = save_model(m, tmp_path)
    assert files.config == tmp_path / "tcbf.json" and files.metrics is None
    loaded = load_model(tmp_path)
    assert loaded.features.weight.dtype == torch.float64 and _same(m, loaded)


def test_wrong_schema_version_or_format(tmp_path):
    _, files = _saved(tmp_path)
    doc = json.loads(files.config.read_text())
    for key, value, match in (("schema_version", 2, "schema version"), ("format", "other", "not a T-CBF")):
        files.config.write_text(json.dumps({**doc, key: value}))
        with pytest.raises(FileFormatError, match=match):
            load_model(files.config)


def test_sha_mismatch_truncation_and_missing_files(tmp_path):
    _, files = _saved(tmp_path)
    blob = files.weights.read_bytes()
    flipped = bytearray(blob)
    flipped[len(blob) // 2] ^= 0x01
    files.weights.write_bytes(bytes(flipped))
    with pytest.raises(FileFormatError, match="sha256"):
        load_model(files.config)
    files.weights.write_bytes(blob[: len(blob) - 10])
    with pytest.raises(FileFormatError, match="sha256"):
        load_model(files.config)
    files.weights.unlink()
    with pytest.raises(FileFormatError, match="cannot read weights"):
        load_model(files.config)
    text = files.config.read_text()
    files.config.write_text(text[: len(text) // 2])
    with pytest.raises(FileFormatError, match="JSON"):
        load_model(files.config)
    with pytest.raises(FileFormatError, match="does not exist"):
        load_model(tmp_path / "nothing.json")


def _rewrite(files, state, config_json=None):
    """Replace the weights by ``state`` and update the JSON's sha and tensors to match (a consistent forgery)."""
    doc = json.loads(files.config.read_text())
    meta = {
        "format": "safefilter.tcbf",
        "schema_version": "1",
        "config": config_json or TCBFConfig.from_dict(doc["config"]).to_json(),
    }
    blob = safetensors.torch.save(state, metadata=meta)
    files.weights.write_bytes(blob)
    doc["weights_sha256"] = hashlib.sha256(blob).hexdigest()
    doc["tensors"] = {k: {"shape": list(v.shape), "dtype": str(v.dtype)[6:]} for k, v in state.items()}
    doc["metrics_file"] = None
    files.config.write_text(json.dumps(doc))


def test_missing_extra_and_misshapen_tensors(tmp_path):
    m, files = _saved(tmp_path)
    state = {k: v.clone() for k, v in m.state_dict().items()}
    cases = [
        ({k: v for k, v in state.items() if k != "features.bias"}, "lacks tensors"),
        ({**state, "extra.weight": torch.zeros(3)}, "unknown tensors"),
        ({**state, "features.bias": torch.zeros(7)}, "shape"),
        ({**state, "features.bias": torch.full_like(state["features.bias"], float("nan"))}, "non-finite"),
    ]
    for forged, match in cases:
        _rewrite(files, forged)
        with pytest.raises(FileFormatError, match=match):
            load_model(files.config)


def test_config_mismatch_between_json_and_weights(tmp_path):
    _, files = _saved(tmp_path)
    doc = json.loads(files.config.read_text())
    doc["config"]["height_clip"] = 0.7  # same shapes, different behaviour
    files.config.write_text(json.dumps(doc))
    with pytest.raises(FileFormatError, match="differs"):
        load_model(files.config)
    doc["config"]["feature_dim"] = 7
    files.config.write_text(json.dumps(doc))
    with pytest.raises(FileFormatError):
        load_model(files.config)


def test_path_traversal_in_weights_file_is_refused(tmp_path):
    _, files = _saved(tmp_path)
    doc = json.loads(files.config.read_text())
    doc["weights_file"] = "../net.safetensors"
    files.config.write_text(json.dumps(doc))
    with pytest.raises(FileFormatError, match="plain file name"):
        load_model(files.config)


def test_fuzzed_model_files_raise_file_format_error_or_load_identically(tmp_path):
    m, files = _saved(tmp_path)
    originals = {p: p.read_bytes() for p in (files.config, files.weights, files.metrics)}
    rng = np.random.default_rng(0)
    outcomes = {"error": 0, "ok": 0}
    for trial in range(120):
        target = [files.config, files.weights, files.metrics][trial % 3]
        data = bytearray(originals[target])
        if trial % 4 == 3:
            data = data[: int(rng.integers(0, len(data)))]
        else:
            for pos in rng.integers(0, len(data), size=int(rng.integers(1, 4))):
                data[pos] ^= int(rng.integers(1, 256))
        target.write_bytes(bytes(data))
        try:
            loaded = load_model(files.config)
        except FileFormatError:
            outcomes["error"] += 1
        else:  # the corruption hit something harmless (e.g. provenance text): the model must be intact
            outcomes["ok"] += 1
            assert loaded.config == m.config and _same(m, loaded)
        target.write_bytes(originals[target])
    assert outcomes["error"] > 60


def test_load_default_without_shipped_model_raises(tmp_path, monkeypatch):
    monkeypatch.setattr(tcbf_io, "default_model_path", lambda: tmp_path / "models" / "tcbf_default.json")
    with pytest.raises(FileFormatError, match="no default T-CBF model"):
        load_default()
    # once a model is put there, it loads
    m = _model(9, **TINY)
    save_model(m, tmp_path / "models" / "tcbf_default")
    assert _same(m, load_default())


def test_save_refuses_non_json_metadata(tmp_path):
    with pytest.raises(InputError):
        save_model(_model(**TINY), tmp_path / "x", provenance={"when": object()})
    with pytest.raises(InputError):
        save_model(_model(**TINY), tmp_path / "x", metrics={"acc": float("nan")})
