"""T-CBF model files: safetensors weights + a JSON description; loading executes no code.

A model ``<name>`` is stored as

* ``<name>.safetensors`` — the state dict (:func:`safetensors.torch.save_file`);
  its header metadata also holds the :class:`TCBFConfig` JSON and the schema
  version, so the weights file alone is self-describing and its sha256 covers
  the configuration too;
* ``<name>.json`` — ``format``, ``schema_version``, the config, the weights
  file name and sha256, every tensor's name / shape / dtype, provenance, and
  the metrics file name;
* ``<name>.metrics.json`` (optional) — the held-out metrics.

:func:`load_model` reads only JSON and safetensors (never a pickle), verifies
the sha256 of the weights, that the config in the JSON equals the one inside
the weights file, that the tensor set, shapes and dtypes match both the JSON
and the architecture the config builds, and that every weight is finite. Any
mismatch, truncation or corruption is a :class:`~safefilter.errors.FileFormatError`.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import datetime, timezone
from importlib import resources
from pathlib import Path
from typing import Any

import safetensors
import safetensors.torch
import torch

from safefilter.barriers.tcbf.ensemble import (
    ENSEMBLE_FORMAT,
    ENSEMBLE_SCHEMA_VERSION,
    TCBFEnsemble,
    _ensemble_sha,
    _members,
)
from safefilter.barriers.tcbf.network import TCBF, TCBFConfig
from safefilter.errors import ConfigError, FileFormatError, InputError
from safefilter.fileio import check_format, read_json
from safefilter.fileio import write_atomic as _write_atomic

__all__ = [
    "MODEL_SCHEMA_VERSION",
    "MODEL_FORMAT",
    "DEFAULT_MODEL_NAME",
    "ModelFiles",
    "ModelInfo",
    "save_model",
    "save_ensemble",
    "load_model",
    "read_model_info",
    "default_model_path",
    "shipped_model_path",
    "load_default",
]

MODEL_SCHEMA_VERSION = 1
"""Version of the model file layout."""

MODEL_FORMAT = "safefilter.tcbf"
"""The ``format`` tag of a model JSON."""

DEFAULT_MODEL_NAME = "tcbf_default"
"""Name of the model shipped in ``safefilter/models/``."""

_DTYPES = {"float32": torch.float32, "float64": torch.float64}


@dataclass(frozen=True)
class ModelFiles:
    """Paths written by :func:`save_model`."""

    weights: Path
    config: Path
    metrics: Path | None


@dataclass(frozen=True)
class ModelInfo:
    """Everything a model JSON says, validated.

    Attributes
    ----------
    config : TCBFConfig
    weights_sha256 : str
    tensors : dict
        name → (shape, dtype name).
    provenance : dict or None
        How the model was made (data, training config, commit, ...).
    metrics : dict or None
        Contents of the metrics file, if there is one.
    files : ModelFiles
    """

    config: TCBFConfig
    weights_sha256: str
    tensors: dict[str, tuple[tuple[int, ...], str]]
    provenance: dict[str, Any] | None
    metrics: dict[str, Any] | None
    files: ModelFiles


def _json_ready(value: Any, what: str) -> Any:
    if value is None:
        return None
    if hasattr(value, "to_dict"):
        value = value.to_dict()
    try:
        return json.loads(json.dumps(value, allow_nan=False))
    except (TypeError, ValueError) as exc:
        raise InputError(f"{what} must be JSON-serializable with finite numbers: {exc}") from exc


def _prefix(dir_or_prefix: str | os.PathLike) -> Path:
    text = os.fspath(dir_or_prefix)
    path = Path(text)
    if path.is_dir() or text.endswith(("/", os.sep)):
        return path / "tcbf"
    if path.suffix in (".json", ".safetensors"):
        return path.with_suffix("")
    return path


def save_model(
    model: TCBF,
    dir_or_prefix: str | os.PathLike,
    *,
    metrics: Any = None,
    provenance: dict[str, Any] | None = None,
) -> ModelFiles:
    """Write ``<name>.safetensors``, ``<name>.json`` and, with ``metrics``, ``<name>.metrics.json``.

    Parameters
    ----------
    model : TCBF
    dir_or_prefix : path
        An existing directory (the name is ``tcbf``) or a path prefix such as
        ``out/tcbf_v1`` (a ``.json``/``.safetensors`` suffix is dropped).
        Missing parent directories are created.
    metrics : Metrics or dict, optional
        Anything with ``to_dict()`` or a JSON-serializable dict.
    provenance : dict, optional
        How the model was made; JSON-serializable.

    Returns
    -------
    ModelFiles
    """
    if not isinstance(model, TCBF):
        raise InputError(f"model must be a TCBF, got {type(model).__name__}")
    prefix = _prefix(dir_or_prefix)
    prefix.parent.mkdir(parents=True, exist_ok=True)
    metrics_dict = _json_ready(metrics, "metrics")
    provenance_dict = _json_ready(provenance, "provenance")
    state = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    dtypes = {str(v.dtype).removeprefix("torch.") for v in state.values()}
    if not dtypes <= set(_DTYPES):
        raise InputError(f"model tensors must be float32 or float64, got {sorted(dtypes)}")
    config_json = model.config.to_json()
    blob = safetensors.torch.save(
        state, metadata={"format": MODEL_FORMAT, "schema_version": str(MODEL_SCHEMA_VERSION), "config": config_json}
    )
    weights = prefix.with_name(prefix.name + ".safetensors")
    config_path = prefix.with_name(prefix.name + ".json")
    metrics_path = prefix.with_name(prefix.name + ".metrics.json") if metrics_dict is not None else None
    sha = hashlib.sha256(blob).hexdigest()
    doc = {
        "format": MODEL_FORMAT,
        "schema_version": MODEL_SCHEMA_VERSION,
        "config": model.config.to_dict(),
        "weights_file": weights.name,
        "weights_sha256": sha,
        "tensors": {
            k: {"shape": list(v.shape), "dtype": str(v.dtype).removeprefix("torch.")} for k, v in state.items()
        },
        "num_parameters": model.num_parameters,
        "metrics_file": metrics_path.name if metrics_path is not None else None,
        "provenance": provenance_dict,
        "created_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
    }
    _write_atomic(weights, blob)
    if metrics_path is not None:
        mdoc = {"format": MODEL_FORMAT + ".metrics", "weights_sha256": sha, "metrics": metrics_dict}
        _write_atomic(metrics_path, (json.dumps(mdoc, indent=2, sort_keys=True) + "\n").encode())
    _write_atomic(config_path, (json.dumps(doc, indent=2, sort_keys=True) + "\n").encode())
    return ModelFiles(weights=weights, config=config_path, metrics=metrics_path)


def _json_path(path: str | os.PathLike) -> Path:
    p = Path(path)
    if p.is_dir():
        return p / "tcbf.json"
    if p.suffix == ".safetensors":
        return p.with_suffix(".json")
    if p.suffix == ".json":
        return p
    return p.with_name(p.name + ".json")


def _plain_name(value: Any, path: Path, key: str) -> str:
    if not isinstance(value, str) or not value or Path(value).name != value or value in (".", ".."):
        raise FileFormatError(f"model file {path}: {key!r} must be a plain file name, got {value!r}")
    return value


def _parse_tensors(value: Any, path: Path) -> dict[str, tuple[tuple[int, ...], str]]:
    if not isinstance(value, dict):
        raise FileFormatError(f"model file {path}: 'tensors' must be an object")
    out = {}
    for name, spec in value.items():
        if not isinstance(spec, dict) or set(spec) != {"shape", "dtype"}:
            raise FileFormatError(f"model file {path}: tensor {name!r} must be {{'shape', 'dtype'}}")
        shape, dtype = spec["shape"], spec["dtype"]
        if not isinstance(shape, list) or not all(
            isinstance(d, int) and not isinstance(d, bool) and d >= 0 for d in shape
        ):
            raise FileFormatError(f"model file {path}: tensor {name!r} has an invalid shape {shape!r}")
        if dtype not in _DTYPES:
            raise FileFormatError(
                f"model file {path}: tensor {name!r} has dtype {dtype!r}, expected one of {sorted(_DTYPES)}"
            )
        out[name] = (tuple(shape), dtype)
    return out


def read_model_info(path: str | os.PathLike) -> ModelInfo:
    """Read and validate a model JSON (and its metrics file) without loading the weights.

    Parameters
    ----------
    path : path
        ``<name>.json``, ``<name>.safetensors``, the prefix ``<name>``, or a
        directory holding ``tcbf.json``.

    Raises
    ------
    FileFormatError
    """
    json_path = _json_path(path)
    doc = read_json(json_path, "model file")
    if not isinstance(doc, dict):
        raise FileFormatError(f"model file {json_path} must hold a JSON object")
    if _is_ensemble(doc):
        return _ensemble_info(doc, json_path)
    check_format(doc, MODEL_FORMAT, MODEL_SCHEMA_VERSION, where=f"model file {json_path}", kind="T-CBF model file")
    required = {"config", "weights_file", "weights_sha256", "tensors", "metrics_file", "provenance"}
    missing = sorted(required - set(doc))
    if missing:
        raise FileFormatError(f"model file {json_path}: missing keys {missing}")
    try:
        config = TCBFConfig.from_dict(doc["config"])
    except (ConfigError, TypeError) as exc:
        raise FileFormatError(f"model file {json_path}: invalid config: {exc}") from exc
    sha = doc["weights_sha256"]
    if not isinstance(sha, str) or len(sha) != 64 or any(ch not in "0123456789abcdef" for ch in sha):
        raise FileFormatError(f"model file {json_path}: 'weights_sha256' is not a sha256 hex digest")
    weights = json_path.parent / _plain_name(doc["weights_file"], json_path, "weights_file")
    tensors = _parse_tensors(doc["tensors"], json_path)
    provenance = doc["provenance"]
    if provenance is not None and not isinstance(provenance, dict):
        raise FileFormatError(f"model file {json_path}: 'provenance' must be an object or null")
    metrics, metrics_path = _read_metrics(doc["metrics_file"], json_path, MODEL_FORMAT, sha, "other weights")
    return ModelInfo(
        config=config,
        weights_sha256=sha,
        tensors=tensors,
        provenance=provenance,
        metrics=metrics,
        files=ModelFiles(weights=weights, config=json_path, metrics=metrics_path),
    )


def _read_metrics(
    name: Any, json_path: Path, fmt: str, sha: str, owner: str
) -> tuple[dict[str, Any] | None, Path | None]:
    """The metrics (and their path) a model or ensemble file names, checked against its ``fmt`` and digest."""
    if name is None:
        return None, None
    metrics_path = json_path.parent / _plain_name(name, json_path, "metrics_file")
    mdoc = read_json(metrics_path, "metrics file")
    if (
        not isinstance(mdoc, dict)
        or mdoc.get("format") != fmt + ".metrics"
        or not isinstance(mdoc.get("metrics"), dict)
    ):
        kind = "T-CBF ensemble metrics file" if fmt == ENSEMBLE_FORMAT else "T-CBF metrics file"
        raise FileFormatError(f"metrics file {metrics_path} is not a {kind}")
    if mdoc.get("weights_sha256") != sha:
        raise FileFormatError(f"metrics file {metrics_path} belongs to {owner} (sha256 mismatch)")
    return mdoc["metrics"], metrics_path


def _is_ensemble(doc: dict[str, Any]) -> bool:
    return doc.get("format") == ENSEMBLE_FORMAT


def _ensemble_info(doc: dict[str, Any], json_path: Path) -> ModelInfo:
    """The :class:`ModelInfo` of an ensemble file (:mod:`safefilter.barriers.tcbf.ensemble`): the first member's
    config with the ensemble's offset, no tensors of its own, the identity digest of its members."""
    from dataclasses import replace

    check_format(
        doc, ENSEMBLE_FORMAT, ENSEMBLE_SCHEMA_VERSION, where=f"ensemble file {json_path}", kind="T-CBF ensemble file"
    )
    members = _members(doc, json_path)
    first = read_model_info(members[0][0])
    if not first.tensors:
        raise FileFormatError(f"ensemble file {json_path}: member {members[0][0]} is an ensemble itself")
    provenance = doc.get("provenance")
    if provenance is not None and not isinstance(provenance, dict):
        raise FileFormatError(f"ensemble file {json_path}: 'provenance' must be an object or null")
    sha = _ensemble_sha(doc)
    metrics, metrics_path = _read_metrics(doc.get("metrics_file"), json_path, ENSEMBLE_FORMAT, sha, "another ensemble")
    return ModelInfo(
        config=replace(first.config, output_offset=float(doc["output_offset"])),
        weights_sha256=sha,
        tensors={},
        provenance=provenance,
        metrics=metrics,
        files=ModelFiles(weights=first.files.weights, config=json_path, metrics=metrics_path),
    )


def _safetensors_metadata(blob: bytes, path: Path) -> dict[str, str]:
    """The ``__metadata__`` of a safetensors blob (8-byte little-endian header size, then JSON)."""
    if len(blob) < 8:
        raise FileFormatError(f"weights file {path} is truncated ({len(blob)} bytes)")
    n = int.from_bytes(blob[:8], "little")
    if n > len(blob) - 8:
        raise FileFormatError(f"weights file {path} is truncated (header of {n} bytes, file of {len(blob)})")
    try:
        header = json.loads(blob[8 : 8 + n].decode("utf-8"))
    except (UnicodeError, ValueError) as exc:
        raise FileFormatError(f"weights file {path} has an unreadable header: {exc}") from exc
    meta = header.get("__metadata__") if isinstance(header, dict) else None
    if not isinstance(meta, dict):
        raise FileFormatError(f"weights file {path} has no T-CBF metadata in its header")
    return meta


def load_model(path: str | os.PathLike) -> TCBF:
    """Load a model written by :func:`save_model` (in eval mode, on the CPU).

    ``path`` names the model as in :func:`read_model_info`.

    Raises
    ------
    FileFormatError
        Missing, truncated or corrupted files, wrong schema version, sha256
        mismatch, config mismatch between JSON and weights, missing / extra
        tensors, wrong shapes or dtypes, non-finite weights.
    """
    json_path = _json_path(path)
    doc = read_json(json_path, "model file")
    if isinstance(doc, dict) and _is_ensemble(doc):
        _ensemble_info(doc, json_path)  # its checks
        return _load_ensemble(doc, json_path)
    info = read_model_info(path)
    wpath = info.files.weights
    try:
        blob = wpath.read_bytes()
    except OSError as exc:
        raise FileFormatError(f"cannot read weights file {wpath}: {exc}") from exc
    if hashlib.sha256(blob).hexdigest() != info.weights_sha256:
        raise FileFormatError(
            f"weights file {wpath} does not match the sha256 in {info.files.config} (corrupted or replaced)"
        )
    header = _safetensors_metadata(blob, wpath)
    try:
        state = safetensors.torch.load(blob)
    except Exception as exc:  # the safetensors parser's errors (SafetensorError and others) are all format errors
        raise FileFormatError(f"weights file {wpath} cannot be parsed: {type(exc).__name__}: {exc}") from exc
    if header.get("format") != MODEL_FORMAT or header.get("schema_version") != str(MODEL_SCHEMA_VERSION):
        raise FileFormatError(f"weights file {wpath} is not a T-CBF weights file of schema {MODEL_SCHEMA_VERSION}")
    try:
        inner = TCBFConfig.from_json(header.get("config", ""))
    except (ConfigError, TypeError) as exc:
        raise FileFormatError(f"weights file {wpath}: invalid embedded config: {exc}") from exc
    if inner != info.config:
        raise FileFormatError(f"the config in {info.files.config} differs from the one inside {wpath}")
    model = TCBF(info.config)
    expected = model.state_dict()
    for what, names in (("the JSON", set(info.tensors)), ("the weights file", set(state))):
        missing, extra = sorted(set(expected) - names), sorted(names - set(expected))
        if missing or extra:
            raise FileFormatError(f"model {wpath}: {what} lacks tensors {missing} / has unknown tensors {extra}")
    dtypes = set()
    for name, ref in expected.items():
        t = state[name]
        shape, dtype = info.tensors[name]
        if tuple(t.shape) != tuple(ref.shape) or shape != tuple(ref.shape):
            raise FileFormatError(
                f"model {wpath}: tensor {name!r} has shape {tuple(t.shape)} (JSON {shape}), "
                f"the config builds {tuple(ref.shape)}"
            )
        if t.dtype != _DTYPES[dtype]:
            raise FileFormatError(f"model {wpath}: tensor {name!r} is {t.dtype}, the JSON says {dtype}")
        if not torch.isfinite(t).all():
            raise FileFormatError(f"model {wpath}: tensor {name!r} has non-finite values")
        dtypes.add(t.dtype)
    if len(dtypes) > 1:
        raise FileFormatError(f"model {wpath}: tensors mix dtypes {sorted(map(str, dtypes))}")
    if dtypes == {torch.float64}:
        model = model.double()
    model.load_state_dict(state, strict=True)
    return model.eval()


def default_model_path() -> Path:
    """Where the shipped default model's JSON lives (``safefilter/models/tcbf_default.json``)."""
    return shipped_model_path(DEFAULT_MODEL_NAME)


def shipped_model_path(name: str = DEFAULT_MODEL_NAME) -> Path:
    """The JSON of a model shipped in ``safefilter/models/`` by name (e.g. ``"tcbf_v1"``, the first model).

    Raises
    ------
    FileFormatError
        No shipped model of that name (the names there are listed); the default model's path
        is returned even when absent (:func:`load_default` says so).
    """
    models = Path(str(resources.files("safefilter"))) / "models"
    path = models / f"{name}.json"
    if name != DEFAULT_MODEL_NAME and not path.is_file():
        names = sorted(p.stem for p in models.glob("tcbf*.json"))
        raise FileFormatError(f"no shipped T-CBF model named {name!r}; shipped: {names}")
    return path


def load_default() -> TCBF:
    """The T-CBF model shipped with the package.

    Raises
    ------
    FileFormatError
        The shipped model is absent (not trained and packaged yet) or invalid.
    """
    path = default_model_path()
    if not path.is_file():
        raise FileFormatError(
            f"no default T-CBF model is shipped in this installation (expected {path}); "
            "train one with `safefilter train` and save it there, or load your own with load_model(path)"
        )
    return load_model(path)


def save_ensemble(
    members: Sequence[str | os.PathLike],
    path: str | os.PathLike,
    *,
    output_offset: float = 0.0,
    metrics: dict[str, Any] | None = None,
    provenance: dict[str, Any] | None = None,
) -> Path:
    """Write an ensemble's ``<name>.json`` (and ``<name>.metrics.json`` with ``metrics``) over saved models.

    Parameters
    ----------
    members : sequence of paths
        Model files of :func:`~safefilter.barriers.tcbf.save_model` (JSON paths); they are loaded and checked.
    path : path
        The ensemble's JSON (``.json`` is added when missing).
    output_offset, metrics, provenance
        As for :class:`TCBFEnsemble` and :func:`~safefilter.barriers.tcbf.save_model`.

    Returns
    -------
    Path
        The JSON written.
    """
    out = Path(path)
    if out.suffix != ".json":
        out = out.with_name(out.name + ".json")
    out.parent.mkdir(parents=True, exist_ok=True)
    entries = []
    loaded = []
    train_configs = []
    for p in members:
        info = read_model_info(p)
        if not info.tensors:
            raise InputError(f"ensemble member {p} must be a single model file, not an ensemble")
        loaded.append(load_model(p))
        rel = os.path.relpath(info.files.config, out.parent)
        entries.append({"file": Path(rel).as_posix(), "weights_sha256": info.weights_sha256})
        train_configs.append((info.provenance or {}).get("train_config"))
    TCBFEnsemble(loaded, output_offset=output_offset)  # the members fit together
    gammas = {json.dumps(((c or {}).get("loss") or {}).get("gamma")) for c in train_configs}
    if len(gammas) > 1:
        raise ConfigError(f"ensemble members were trained with different γ ({sorted(gammas)})")
    # the first member's training config: what TCBFBarrier.from_file reads γ from
    provenance = {"members": [e["file"] for e in entries], "train_config": train_configs[0], **(provenance or {})}
    metrics_dict = _json_ready(metrics, "metrics")
    metrics_path = out.with_name(out.name[: -len(".json")] + ".metrics.json") if metrics_dict is not None else None
    doc = {
        "format": ENSEMBLE_FORMAT,
        "schema_version": ENSEMBLE_SCHEMA_VERSION,
        "members": entries,
        "output_offset": float(output_offset),
        "metrics_file": metrics_path.name if metrics_path is not None else None,
        "provenance": _json_ready(provenance, "provenance"),
        "created_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
    }
    sha = _ensemble_sha(doc)
    if metrics_path is not None:
        mdoc = {"format": ENSEMBLE_FORMAT + ".metrics", "weights_sha256": sha, "metrics": metrics_dict}
        _write_atomic(metrics_path, (json.dumps(mdoc, indent=2, sort_keys=True) + "\n").encode())
    _write_atomic(out, (json.dumps(doc, indent=2, sort_keys=True) + "\n").encode())
    return out


def _load_ensemble(doc: dict[str, Any], json_path: Path) -> TCBFEnsemble:
    """An ensemble from its checked document."""
    models = []
    for path, sha in _members(doc, json_path):
        if read_model_info(path).weights_sha256 != sha:
            raise FileFormatError(f"ensemble file {json_path}: member {path} has other weights than recorded")
        models.append(load_model(path))
    try:
        return TCBFEnsemble(models, output_offset=float(doc["output_offset"])).eval()
    except ConfigError as exc:
        raise FileFormatError(f"ensemble file {json_path}: {exc}") from exc
