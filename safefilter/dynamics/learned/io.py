"""Files of the learned forward model: weights and description, never a pickle.

``<name>.safetensors`` (weights; config JSON in the header) and
``<name>.json`` (format ``safefilter.dynamics``, schema version, config,
sha256 of the weights, tensors, metrics, provenance), written by
:func:`save_learned_dynamics`, read by :func:`load_learned_dynamics`
(any mismatch is a :class:`~safefilter.errors.FileFormatError`).
"""

from __future__ import annotations

import hashlib
import json
import os
from datetime import datetime, timezone
from importlib import resources
from pathlib import Path
from typing import Any

import safetensors
import safetensors.torch
import torch

from safefilter.dynamics.learned.model import (
    OUTPUT_NAMES,
    ForwardDynamicsNet,
    LearnedDynamicsConfig,
    LearnedKinodynamicModel,
)
from safefilter.errors import ConfigError, FileFormatError, InputError
from safefilter.fileio import check_format
from safefilter.fileio import write_atomic as _write_atomic

__all__ = [
    "save_learned_dynamics",
    "load_learned_dynamics",
    "DYNAMICS_FORMAT",
    "DYNAMICS_SCHEMA_VERSION",
    "DEFAULT_DYNAMICS_NAME",
    "default_dynamics_path",
    "load_default_dynamics",
]

DYNAMICS_FORMAT = "safefilter.dynamics"
DYNAMICS_SCHEMA_VERSION = 1
DEFAULT_DYNAMICS_NAME = "dynamics_default"


def _json_path(path: str | os.PathLike) -> Path:
    p = Path(path)
    if p.suffix == ".safetensors":
        return p.with_suffix(".json")
    if p.suffix == ".json":
        return p
    return p.with_name(p.name + ".json")


def save_learned_dynamics(
    model: LearnedKinodynamicModel,
    prefix: str | os.PathLike,
    *,
    metrics: Any = None,
    provenance: dict[str, Any] | None = None,
) -> tuple[Path, Path]:
    """Write ``<prefix>.safetensors`` and ``<prefix>.json`` (metrics inside the JSON); returns both paths."""
    if not isinstance(model, LearnedKinodynamicModel):
        raise InputError(f"model must be a LearnedKinodynamicModel, got {type(model).__name__}")
    p = Path(prefix)
    if p.suffix in (".json", ".safetensors"):
        p = p.with_suffix("")
    p.parent.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().cpu().contiguous().float() for k, v in model.net.state_dict().items()}
    cfg_json = json.dumps(model.config.to_dict(), sort_keys=True)
    blob = safetensors.torch.save(
        state, metadata={"format": DYNAMICS_FORMAT, "schema_version": str(DYNAMICS_SCHEMA_VERSION), "config": cfg_json}
    )
    if hasattr(metrics, "to_dict"):
        metrics = metrics.to_dict()
    try:
        extra = json.loads(json.dumps({"metrics": metrics, "provenance": provenance}, allow_nan=False))
    except (TypeError, ValueError) as exc:
        raise InputError(f"metrics and provenance must be JSON-serializable with finite numbers: {exc}") from exc
    weights = p.with_name(p.name + ".safetensors")
    doc = {
        "format": DYNAMICS_FORMAT,
        "schema_version": DYNAMICS_SCHEMA_VERSION,
        "config": model.config.to_dict(),
        "weights_file": weights.name,
        "weights_sha256": hashlib.sha256(blob).hexdigest(),
        "tensors": {k: {"shape": list(v.shape), "dtype": "float32"} for k, v in state.items()},
        "num_parameters": sum(v.numel() for v in state.values()),
        "outputs": list(OUTPUT_NAMES),
        "metrics": extra["metrics"],
        "provenance": extra["provenance"],
        "created_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
    }
    _write_atomic(weights, blob)
    json_path = p.with_name(p.name + ".json")
    _write_atomic(json_path, (json.dumps(doc, indent=2, sort_keys=True) + "\n").encode())
    return weights, json_path


def load_learned_dynamics(path: str | os.PathLike) -> LearnedKinodynamicModel:
    """Load a model written by :func:`save_learned_dynamics` (``.json``, ``.safetensors`` or the prefix).

    Raises
    ------
    FileFormatError
        Missing or corrupted files, wrong format or schema version, sha256 or config
        mismatch, missing / extra tensors, wrong shapes, non-finite weights.
    """
    jpath = _json_path(path)
    try:
        doc = json.loads(jpath.read_bytes().decode("utf-8"))
    except FileNotFoundError as exc:
        raise FileFormatError(f"dynamics model file {jpath} does not exist") from exc
    except (OSError, UnicodeError, ValueError) as exc:
        raise FileFormatError(f"dynamics model file {jpath} cannot be read as JSON: {exc}") from exc
    if not isinstance(doc, dict):
        raise FileFormatError(f"dynamics model file {jpath} must hold a JSON object")
    check_format(
        doc,
        DYNAMICS_FORMAT,
        DYNAMICS_SCHEMA_VERSION,
        where=f"dynamics model file {jpath}",
        kind="learned dynamics model file",
    )
    try:
        config = LearnedDynamicsConfig.from_dict(doc["config"])
        wname = doc["weights_file"]
        sha = doc["weights_sha256"]
    except (KeyError, TypeError, ConfigError) as exc:
        raise FileFormatError(f"{jpath}: invalid model description: {exc}") from exc
    if not isinstance(wname, str) or Path(wname).name != wname:
        raise FileFormatError(f"{jpath}: 'weights_file' must be a plain file name, got {wname!r}")
    wpath = jpath.parent / wname
    try:
        blob = wpath.read_bytes()
    except OSError as exc:
        raise FileFormatError(f"cannot read weights file {wpath}: {exc}") from exc
    if hashlib.sha256(blob).hexdigest() != sha:
        raise FileFormatError(f"weights file {wpath} does not match the sha256 in {jpath} (corrupted or replaced)")
    try:
        n = int.from_bytes(blob[:8], "little")
        meta = json.loads(blob[8 : 8 + n].decode("utf-8")).get("__metadata__") or {}
        state = safetensors.torch.load(blob)
    except Exception as exc:  # the safetensors parser's errors are all format errors
        raise FileFormatError(f"weights file {wpath} cannot be parsed: {type(exc).__name__}: {exc}") from exc
    if meta.get("format") != DYNAMICS_FORMAT or meta.get("config") != json.dumps(config.to_dict(), sort_keys=True):
        raise FileFormatError(f"weights file {wpath} does not belong to the config in {jpath}")
    net = ForwardDynamicsNet(config)
    expected = net.state_dict()
    if set(state) != set(expected):
        raise FileFormatError(
            f"{wpath}: tensors {sorted(set(expected) ^ set(state))} are missing or unknown for this architecture"
        )
    for name, ref in expected.items():
        t = state[name]
        if t.shape != ref.shape or t.dtype != torch.float32:
            raise FileFormatError(
                f"{wpath}: tensor {name!r} is {tuple(t.shape)} {t.dtype}, expected {tuple(ref.shape)}"
            )
        if not bool(torch.isfinite(t).all()):
            raise FileFormatError(f"{wpath}: tensor {name!r} has non-finite values")
    net.load_state_dict(state, strict=True)
    return LearnedKinodynamicModel(net)


def default_dynamics_path() -> Path:
    """``safefilter/models/dynamics_default.json`` (shipped with the package)."""
    return Path(str(resources.files("safefilter"))) / "models" / f"{DEFAULT_DYNAMICS_NAME}.json"


def load_default_dynamics() -> LearnedKinodynamicModel:
    """The learned dynamics model shipped with the package (FileFormatError if absent or invalid)."""
    path = default_dynamics_path()
    if not path.is_file():
        raise FileFormatError(f"no default learned dynamics model is shipped in this installation (expected {path})")
    return load_learned_dynamics(path)
