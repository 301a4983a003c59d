"""Export the T-CBF network and the learned dynamics to ONNX, with a JSON sidecar per file.

:func:`export_onnx` writes, into one folder (``safefilter export --onnx DIR`` is its command line):

=================================  =============================================================
``<model>.onnx``                   the T-CBF, ``h(patch, u[, attitude])`` (:func:`export_tcbf`)
``<model>.jvp.onnx``               the same and ∂h/∂u along given patch tangents (the gradient)
``<dynamics>.onnx``                the learned forward model's step and its Jacobian in u
                                   (:func:`export_dynamics`)
``<file>.onnx.json``               one sidecar per graph: inputs, conventions, γ, provenance
``<model>.guard.json``             a copy of the model's input guard, when it has one
=================================  =============================================================

:class:`~safefilter.barriers.tcbf.onnx_barrier.OnnxTCBFBarrier` reads them back without torch.

What is exported, and why
-------------------------
The two **networks**, each as the function its torch module computes
(:mod:`~safefilter.barriers.tcbf.onnx_graphs`): the T-CBF exactly as :meth:`TCBF.forward`
(mask, normalization, network, the conservative pass over unknown cells, output offset) and
the dynamics as :meth:`LearnedKinodynamicModel.predict` (the analytic step on the patch plus
the network's correction), with the exact forward-mode derivative in u: a second graph for the
T-CBF (its tangents cost two more passes of the convolutions, which a value alone does not
need), a second output for the dynamics (a few small matrix products). The map crop, the
patches at poses (``grid_sample`` in torch) and their derivative, the analytic step on the map,
and the world pose of a body-frame step stay in NumPy
(:mod:`~safefilter.barriers.tcbf.onnx_geometry`, :mod:`~safefilter.barriers.tcbf.onnx_kinematics`),
in float32 and in the torch code's order of operations. Exporting the whole ``h_next(state, map, u)`` instead would put a map of
variable size, its crop and the validity bookkeeping of unknown cells (data-dependent
indexing) into the graph, while onnxruntime's ``GridSample`` and trigonometry differ from
torch's in the last bits as NumPy's do; the split keeps each graph a fixed, checkable function
of fixed-size inputs, extracts the dynamics patch at the current pose once per observation
rather than once per command, and keeps the deploy path free of torch. The agreement with the
torch barrier is measured on recorded episodes (``docs/deploy.md``).

Export
------
``torch.onnx.export(..., dynamo=True)`` (onnxscript) at opset :data:`ONNX_OPSET` with a dynamic
batch dimension, written with IR version :data:`IR_VERSION`; the exporter's metadata (source
paths, stack traces, the trace's symbol names) is dropped and the protobuf serialized
deterministically, so the same model exported twice gives the same bytes, whatever example
inputs traced it. Each graph is then run by onnxruntime on random inputs
(relative heights around the ground with unknown blocks, commands over the robot's range)
and compared with torch (values with the torch module, derivatives with torch autograd); a
difference above :data:`CHECK_TOLERANCE` (relative to the largest reference value where that
exceeds 1) is a :class:`~safefilter.errors.FileFormatError`, raised before that network's
files are written.
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import hashlib
import inspect
import io
import json
import logging
import os
import shutil
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from safefilter._version import __version__
from safefilter.barriers.tcbf.barrier import TCBFBarrier, guard_path
from safefilter.barriers.tcbf.io import default_model_path, load_model, read_model_info
from safefilter.barriers.tcbf.onnx_graphs import TCBFJVP, DynJVP, TCBFGraph
from safefilter.barriers.tcbf.onnx_io import INPUTS, ONNX_FORMAT, ONNX_SCHEMA_VERSION, require_onnxruntime
from safefilter.barriers.tcbf.onnx_kinematics import Kinematics
from safefilter.barriers.tcbf.onnx_sidecar import dynamics_sidecar, tcbf_sidecars
from safefilter.dynamics.learned.io import default_dynamics_path, load_learned_dynamics
from safefilter.dynamics.learned.model import LearnedKinodynamicModel
from safefilter.errors import ConfigError, FileFormatError
from safefilter.fileio import write_atomic
from safefilter.terrain.patches import PatchSpec

__all__ = [
    "ONNX_OPSET",
    "IR_VERSION",
    "CHECK_TOLERANCE",
    "ExportedGraph",
    "OnnxExport",
    "export_onnx",
    "export_tcbf",
    "export_dynamics",
]

ONNX_OPSET = 18
"""ONNX opset of the exported graphs (pinned)."""

IR_VERSION = 8
"""ONNX IR version written: the graphs use nothing newer, so onnxruntime ≥ 1.14 loads them."""

CHECK_TOLERANCE = 1e-5
"""Largest |onnxruntime − torch| accepted on the export's random inputs (× the largest |reference| when > 1)."""


@dataclass(frozen=True)
class ExportedGraph:
    """One written graph: the ``.onnx``, its sidecar, the file's sha256, and the export check
    (largest |onnxruntime − torch| over ``n_checked`` random rows and batch 1)."""

    onnx: Path
    sidecar: Path
    sha256: str
    max_abs_diff: float
    n_checked: int


@dataclass(frozen=True)
class OnnxExport:
    """What :func:`export_onnx` wrote (the dynamics and the guard None when not written)."""

    directory: Path
    tcbf: ExportedGraph
    tcbf_jvp: ExportedGraph
    dynamics: ExportedGraph | None
    guard: Path | None


def _require_exporter() -> Any:
    """``import onnx`` and ``onnxscript`` (the dynamo exporter needs it), else a ConfigError naming the extra."""
    try:
        import onnx
        import onnxscript  # noqa: F401
    except ImportError as exc:
        raise ConfigError(f"ONNX export needs onnx and onnxscript ({exc}): pip install 'safefilter[onnx]'") from exc
    require_onnxruntime()
    params = inspect.signature(torch.onnx.export).parameters
    if "dynamo" not in params or "dynamic_shapes" not in params:
        raise ConfigError(
            f"ONNX export needs torch.onnx.export(dynamo=True, dynamic_shapes=...), which torch {torch.__version__} "
            "lacks: upgrade torch"
        )
    return onnx


@contextlib.contextmanager
def _quiet() -> Any:
    """The exporter's progress lines and warnings (torchvision absent, ...) silenced, the log level put back."""
    log = logging.getLogger("torch.onnx")
    level = log.level
    log.setLevel(logging.ERROR)
    try:
        with warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()):
            warnings.simplefilter("ignore")
            yield
    finally:
        log.setLevel(level)


def _export_graph(
    module: nn.Module, args: tuple, names: tuple[str, ...], outputs: list[str], what: str, meta: dict
) -> bytes:
    """ONNX bytes of ``module`` (dynamic batch, pinned opset and IR version, metadata stripped, checked)."""
    onnx = _require_exporter()
    batch = torch.export.Dim("batch", min=1, max=65536)
    try:
        with torch.no_grad(), _quiet():
            program = torch.onnx.export(
                module,
                args,
                dynamo=True,
                input_names=list(names),
                output_names=outputs,
                dynamic_shapes=tuple({0: batch} for _ in names),
                opset_version=ONNX_OPSET,
                optimize=True,
            )
    except ImportError as exc:
        raise ConfigError(
            f"torch.onnx.export(dynamo=True) cannot import its onnxscript support ({exc}); the installed onnxscript "
            f"may be older than torch {torch.__version__} needs: pip install -U onnxscript"
        ) from exc
    except Exception as exc:  # the exporter's many error types all mean: this graph did not export
        raise ConfigError(f"exporting {what} failed: {type(exc).__name__}: {exc}") from exc
    if program is None:  # pragma: no cover - dynamo=True always returns a program
        raise ConfigError(f"exporting {what} returned no ONNX program")
    model = program.model_proto
    model.ir_version = IR_VERSION
    model.producer_name, model.producer_version, model.doc_string = "safefilter", __version__, ""
    graph = model.graph
    for item in [graph, *graph.node, *graph.value_info, *graph.input, *graph.output, *graph.initializer]:
        del item.metadata_props[:]  # exporter's notes: source paths, stack traces, symbol names of the trace
        item.doc_string = ""
    del model.metadata_props[:]
    for k, v in sorted(meta.items()):
        model.metadata_props.add(key=k, value=str(v))
    try:
        onnx.checker.check_model(model, full_check=True)
    except Exception as exc:  # onnx.checker.ValidationError and shape-inference errors
        raise FileFormatError(f"the exported {what} fails the ONNX checker: {exc}") from exc
    return model.SerializeToString(deterministic=True)


def _compare(blob: bytes, feeds: dict[str, np.ndarray], reference: list[np.ndarray], what: str) -> float:
    """Largest |onnxruntime − torch| over the outputs, each relative to max(1, largest |reference|)."""
    ort = require_onnxruntime()
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    outs = ort.InferenceSession(blob, sess_options=opts, providers=["CPUExecutionProvider"]).run(None, feeds)
    worst = 0.0
    for out, ref in zip(outs, reference, strict=True):
        if out.shape != ref.shape or not np.isfinite(out).all():
            raise FileFormatError(f"{what}: onnxruntime returned shape {out.shape} or non-finite values")
        scale = max(1.0, float(np.abs(ref).max()))
        worst = max(worst, float(np.abs(out.astype(np.float64) - ref.astype(np.float64)).max()) / scale)
    if not worst <= CHECK_TOLERANCE:
        raise FileFormatError(
            f"{what}: onnxruntime differs from torch by {worst:.3g} (> {CHECK_TOLERANCE:g}) on the "
            "check inputs; its files are not written"
        )
    return worst


def _check_inputs(spec: PatchSpec, n: int, seed: int) -> dict[str, torch.Tensor]:
    """Random float32 check inputs: relative heights ≈ −0.06 ± 0.08 m with unknown blocks in every other
    row, commands over the V4W's range, angles of a few tenths of a radian, tangents of patch-like size."""
    g = torch.Generator().manual_seed(seed)
    R, C = spec.rows, spec.cols
    patch = -0.06 + 0.08 * torch.randn(n, R, C, generator=g)
    for b in range(0, n, 2):
        r0, c0 = int(torch.randint(0, R - 10, (1,), generator=g)), int(torch.randint(0, C - 5, (1,), generator=g))
        patch[b, r0 : r0 + 10, c0 : c0 + 5] = float("nan")
    lo, hi = torch.tensor([-0.8, -1.5]), torch.tensor([2.1, 1.5])
    pdot = torch.where(torch.isnan(patch)[:, None], 0.0, 0.02 * torch.randn(n, 2, R, C, generator=g))
    return {
        "patch": patch,
        "u": lo + (hi - lo) * torch.rand(n, 2, generator=g),
        "angles": 0.3 * torch.randn(n, 2, generator=g),
        "patch_dot": pdot,
        "angles_dot": 0.02 * torch.randn(n, 2, 2, generator=g),
    }


def _export_checked(
    module: nn.Module,
    names: tuple[str, ...],
    outputs: list[str],
    inputs: list[torch.Tensor],
    reference: Callable[..., list[np.ndarray]],
    what: str,
    meta: dict,
) -> tuple[bytes, float, int]:
    """Export, then compare with ``reference(*inputs)`` on all rows and on batch 1."""
    blob = _export_graph(module, tuple(t[:2] for t in inputs), names, outputs, what, meta)
    diff = 0.0
    for rows in (slice(None), slice(0, 1)):
        part = [t[rows] for t in inputs]
        feeds = {n: t.numpy() for n, t in zip(names, part)}
        diff = max(diff, _compare(blob, feeds, reference(*part), what))
    return blob, diff, int(inputs[0].shape[0])


def _tcbf_jvp_reference(model: Any, attitude: bool) -> Callable[..., list[np.ndarray]]:
    """(h, ∂h/∂u along the tangents) by torch autograd."""

    def ref(patch, u, *rest):
        att, pdot, adot = rest if attitude else (None, rest[0], None)
        p, uu = patch.clone().requires_grad_(True), u.clone().requires_grad_(True)
        a = att.clone().requires_grad_(True) if attitude else None
        h = model(p, uu, a)
        grads = torch.autograd.grad(h.sum(), [p, uu] + ([a] if attitude else []))
        J = grads[1] + (torch.nan_to_num(grads[0])[:, None] * pdot).sum((2, 3))
        if attitude:
            J = J + (grads[2][:, None, :] * adot).sum(-1)
        return [h.detach().numpy(), J.numpy()]

    return ref


def _dyn_jvp_reference(model: LearnedKinodynamicModel) -> Callable[..., list[np.ndarray]]:
    def ref(patch, rp, u):
        uu = u.clone().requires_grad_(True)
        out = model.predict(patch, rp, uu)
        J = torch.stack([torch.autograd.grad(out[:, j].sum(), uu, retain_graph=True)[0] for j in range(6)], dim=1)
        return [out.detach().numpy(), J.numpy()]

    return ref


def _versions() -> dict[str, str]:
    import onnx
    import onnxscript

    return {
        "safefilter_version": __version__,
        "torch_version": torch.__version__,
        "onnx_version": onnx.__version__,
        "onnxscript_version": getattr(onnxscript, "__version__", "?"),
        "onnxruntime_version": require_onnxruntime().__version__,
        "exporter": f"torch.onnx.export(dynamo=True), opset {ONNX_OPSET}, IR version {IR_VERSION}",
        "created_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
    }


def _write(out: Path, name: str, blob: bytes, sidecar: dict, diff: float, rows: int) -> ExportedGraph:
    out.mkdir(parents=True, exist_ok=True)
    onnx_path, side = out / f"{name}.onnx", out / f"{name}.onnx.json"
    sha = hashlib.sha256(blob).hexdigest()
    doc = {
        "format": ONNX_FORMAT,
        "schema_version": ONNX_SCHEMA_VERSION,
        "onnx_file": onnx_path.name,
        "onnx_sha256": sha,
        "opset": ONNX_OPSET,
        "ir_version": IR_VERSION,
        "check": {"rows": rows, "max_abs_diff": diff, "tolerance": CHECK_TOLERANCE},
        **sidecar,
    }
    doc["provenance"] = {**doc["provenance"], "onnx_sha256": sha}
    write_atomic(onnx_path, blob)
    write_atomic(side, (json.dumps(doc, indent=2, sort_keys=True, allow_nan=False) + "\n").encode())
    return ExportedGraph(onnx_path, side, sha, diff, rows)


def export_tcbf(
    model_path: str | os.PathLike, out_dir: str | os.PathLike, *, check_rows: int = 64, seed: int = 0
) -> tuple[ExportedGraph, ExportedGraph, Path | None]:
    """Export the T-CBF of ``model_path`` (its ``.json``): ``<name>.onnx``, ``<name>.jvp.onnx``, their
    sidecars, and a copy of its guard (``<name>.guard.json``, named with its sha256 in the sidecars).

    γ and the guard are read as :meth:`TCBFBarrier.from_file` reads them. Returns (value graph,
    Jacobian graph, guard copy or None).

    Raises
    ------
    FileFormatError
        An unreadable model, or onnxruntime off torch by more than :data:`CHECK_TOLERANCE`.
    ConfigError
        The onnx extra is missing, the export fails, the model is not float32, or it is an ensemble.
    """
    info = read_model_info(model_path)
    model = load_model(model_path)
    from safefilter.barriers.tcbf.ensemble import TCBFEnsemble

    if isinstance(model, TCBFEnsemble):
        raise ConfigError(f"{model_path} is an ensemble: export its members one by one (an ensemble has no layers)")
    if model.features.weight.dtype != torch.float32:
        raise ConfigError(f"only float32 T-CBF models are exported; {model_path} is {model.features.weight.dtype}")
    reference = TCBFBarrier.from_file(info.files.config)  # γ, guard and patch as the torch barrier reads them
    cfg, spec = model.config, reference.patch_spec
    stem = info.files.config.name.removesuffix(".json")
    att = cfg.attitude_inputs
    names = INPUTS["tcbf_attitude" if att else "tcbf"]
    jnames = INPUTS["tcbf_jvp_attitude" if att else "tcbf_jvp"]
    x = _check_inputs(spec, max(int(check_rows), 2), seed)
    key = {"patch": "patch", "u": "u", "attitude": "angles", "patch_dot": "patch_dot", "attitude_dot": "angles_dot"}
    meta = {"source_model": stem, "source_sha256": info.weights_sha256}
    with torch.no_grad():
        blob, diff, rows = _export_checked(
            TCBFGraph(model).eval(),
            names,
            ["h"],
            [x[key[n]] for n in names],
            lambda *a: [model(*a).numpy()],
            f"T-CBF {stem}",
            meta,
        )
    jblob, jdiff, _ = _export_checked(
        TCBFJVP(model).eval(),
        jnames,
        ["h", "h_dot"],
        [x[key[n]] for n in jnames],
        _tcbf_jvp_reference(model, att),
        f"T-CBF Jacobian {stem}",
        meta,
    )
    out = Path(out_dir)
    guard_copy, guard_entry = None, None
    src_guard = guard_path(info.files.config)
    if reference.guard is not None and src_guard.is_file():
        out.mkdir(parents=True, exist_ok=True)
        guard_copy = out / f"{stem}.guard.json"
        if src_guard.resolve() != guard_copy.resolve():
            shutil.copyfile(src_guard, guard_copy)
        guard_entry = {
            "file": guard_copy.name,
            "sha256": hashlib.sha256(guard_copy.read_bytes()).hexdigest(),
            "limits": reference.guard.to_dict(),
        }
    value_side, jvp_side = tcbf_sidecars(
        stem, info, model.config, spec, reference.gamma, guard_entry, names, jnames, _versions()
    )
    jvp = _write(out, f"{stem}.jvp", jblob, jvp_side, jdiff, rows)
    value_side["jacobian"] = {"file": jvp.onnx.name, "sha256": jvp.sha256}
    return _write(out, stem, blob, value_side, diff, rows), jvp, guard_copy


def export_dynamics(
    path: str | os.PathLike, out_dir: str | os.PathLike, *, check_rows: int = 64, seed: int = 0
) -> ExportedGraph:
    """Export the learned forward model of ``path`` (its ``.json``) to ``<name>.onnx`` (its step and the
    step's Jacobian in u) and its sidecar. Raises as :func:`export_tcbf`."""
    src = Path(path)
    jpath = src.with_suffix(".json") if src.suffix == ".safetensors" else src
    loaded = load_learned_dynamics(jpath)
    desc = json.loads(jpath.read_text())

    def fresh() -> LearnedKinodynamicModel:
        # a private copy per trace: the analytic model caches constant tensors, which tracing fills with fake ones
        return LearnedKinodynamicModel(copy.deepcopy(loaded.net), dataclasses.replace(loaded.kinematics))

    cfg, kin, spec = loaded.config, loaded.kinematics, loaded.patch_spec
    kinematics = Kinematics(
        kin.robot, kin.clearance, kin.slope_projection, kin.limit_speed, kin.limit, kin.soft_sharpness
    )
    stem = jpath.name.removesuffix(".json")
    names = INPUTS["dynamics"]
    x = _check_inputs(spec, max(int(check_rows), 2), seed + 1)
    inputs = [x["patch"], x["angles"], x["u"]]
    meta = {"source_model": stem, "source_sha256": desc["weights_sha256"]}
    blob, diff, rows = _export_checked(
        DynJVP(fresh()).eval(),
        names,
        ["delta", "delta_dot"],
        inputs,
        _dyn_jvp_reference(loaded),
        f"dynamics {stem}",
        meta,
    )
    side = dynamics_sidecar(stem, jpath, desc, cfg, spec, kinematics, names, _versions())
    return _write(Path(out_dir), stem, blob, side, diff, rows)


def export_onnx(
    out_dir: str | os.PathLike,
    model: str | os.PathLike | None = None,
    dynamics: str | os.PathLike | None = "default",
    *,
    check_rows: int = 64,
    seed: int = 0,
) -> OnnxExport:
    """Export a T-CBF model (default the shipped ``tcbf_default``) and a learned dynamics model
    (``"default"``: the shipped ``dynamics_default``; None: none) into ``out_dir`` (created; files of
    the same names replaced). ``check_rows`` random rows (and batch 1) check each graph, drawn from ``seed``.
    """
    _require_exporter()
    tcbf, tcbf_jvp, guard = export_tcbf(
        default_model_path() if model is None else model, out_dir, check_rows=check_rows, seed=seed
    )
    dyn = None
    if dynamics is not None:
        path = default_dynamics_path() if isinstance(dynamics, str) and dynamics == "default" else dynamics
        dyn = export_dynamics(path, out_dir, check_rows=check_rows, seed=seed)
    return OnnxExport(Path(out_dir), tcbf, tcbf_jvp, dyn, guard)
