"""``TCBFEnsemble``: the mean of several T-CBF networks, and its model file.

Networks trained with the same recipe and different seeds disagree: on the closed-loop gate of
``benchmarks/results/tcbf_v2/closed_loop/`` two seeds of the shipped recipe reached the goal on
28 and 26 of 34 rock testbeds and 11 and 16 of 18 natural ones. An ensemble answers with their
mean, ``h = mean_i h_i(patch, u) − output_offset``, where each member keeps its own
``conservative_unknown`` pass and calibrated ``output_offset``; ``output_offset`` moves the
ensemble's own zero level (e.g. calibrated on the members' common selection testbeds).

It is a :class:`~safefilter.barriers.tcbf.TCBF` to every consumer that calls it — the barrier
(:class:`~safefilter.barriers.tcbf.TCBFBarrier`), :func:`~safefilter.barriers.tcbf.evaluate_tcbf`,
:func:`~safefilter.barriers.tcbf.calibrate_offset`, the probes — and costs one pass per member.
It has no layers of its own: the ONNX export refuses it.

File
----
``<name>.json`` with ``format`` ``"safefilter.tcbf_ensemble"``: the members' model files (names
relative to this file, each with the sha256 of its weights), the ensemble's ``output_offset``,
provenance and an optional metrics file. :func:`~safefilter.barriers.tcbf.load_model` and
:func:`~safefilter.barriers.tcbf.read_model_info` read it like a single model's file; every member
is loaded and verified as in :func:`~safefilter.barriers.tcbf.io.load_model`.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from dataclasses import replace
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import torch
from torch import nn

from safefilter.barriers.tcbf.network import TCBF
from safefilter.errors import ConfigError, FileFormatError, InputError

__all__ = ["TCBFEnsemble", "ENSEMBLE_FORMAT", "ENSEMBLE_SCHEMA_VERSION", "save_ensemble"]

ENSEMBLE_FORMAT = "safefilter.tcbf_ensemble"
"""The ``format`` tag of an ensemble's JSON."""

ENSEMBLE_SCHEMA_VERSION = 1

# the parts of the members' configs that must agree: the inputs they take
_LAYOUT = ("rows", "cols", "attitude_inputs")


class TCBFEnsemble(TCBF):
    """The mean of T-CBF networks that take the same inputs.

    Parameters
    ----------
    members : sequence of TCBF
        At least one network (not an ensemble); the same patch size, attitude inputs and dtype.
    output_offset : float
        Subtracted from the members' mean [h units].

    Raises
    ------
    ConfigError
        No member, a member that is not a single TCBF, or members that take other inputs.
    """

    def __init__(self, members: Sequence[TCBF], *, output_offset: float = 0.0) -> None:
        members = list(members)
        if not members:
            raise ConfigError("an ensemble needs at least one member")
        for m in members:
            if not isinstance(m, TCBF) or isinstance(m, TCBFEnsemble):
                raise ConfigError(f"ensemble members must be single TCBF networks, got {type(m).__name__}")
        first = members[0].config
        for i, m in enumerate(members[1:], 1):
            diff = [k for k in _LAYOUT if getattr(m.config, k) != getattr(first, k)]
            if diff:
                raise ConfigError(f"member {i} takes other inputs than member 0 ({', '.join(diff)} differ)")
        dtypes = {m.features.weight.dtype for m in members}
        if len(dtypes) > 1:
            raise ConfigError(f"ensemble members mix dtypes {sorted(map(str, dtypes))}")
        if isinstance(output_offset, bool) or not (
            isinstance(output_offset, (int, float)) and math.isfinite(output_offset)
        ):
            raise ConfigError(f"output_offset must be a finite number, got {output_offset!r}")
        nn.Module.__init__(self)  # not TCBF.__init__: the members hold every layer
        self.members = nn.ModuleList(members)
        self._networks: list[TCBF] = members  # the same modules, typed
        # the first member's layout, with the ensemble's own zero level (what consumers read of a config)
        self.config = replace(first, output_offset=float(output_offset))
        self.features = members[0].features  # consumers read the parameters' dtype here

    def forward(self, patch: torch.Tensor, u: torch.Tensor, attitude: torch.Tensor | None = None) -> torch.Tensor:
        """``mean_i member_i(patch, u, attitude) − output_offset``, shape (B,) (inputs as :meth:`TCBF.forward`)."""
        nets = self._networks
        h = nets[0](patch, u, attitude)
        for m in nets[1:]:
            h = h + m(patch, u, attitude)
        if len(nets) > 1:
            h = h / len(nets)
        if self.config.output_offset:
            h = h - self.config.output_offset
        return h

    def with_offset(self, delta: float) -> TCBFEnsemble:
        """The same members with ``delta`` added to the ensemble's ``output_offset``."""
        return TCBFEnsemble(self._networks, output_offset=self.config.output_offset + float(delta)).eval()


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
    from safefilter.barriers.tcbf.io import _json_ready, _write_atomic, load_model, read_model_info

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


def _ensemble_sha(doc: dict[str, Any]) -> str:
    """The identity of an ensemble: sha256 of its members' weights digests and its offset."""
    import hashlib

    key = json.dumps([[m["weights_sha256"] for m in doc["members"]], doc["output_offset"]])
    return hashlib.sha256(key.encode()).hexdigest()


def _members(doc: dict[str, Any], json_path: Path) -> list[tuple[Path, str]]:
    """The members' (JSON path, weights sha256) of an ensemble document, checked."""
    members = doc.get("members")
    if not isinstance(members, list) or not members:
        raise FileFormatError(f"ensemble file {json_path}: 'members' must be a non-empty list")
    out = []
    for i, m in enumerate(members):
        if (
            not isinstance(m, dict)
            or not isinstance(m.get("file"), str)
            or not isinstance(m.get("weights_sha256"), str)
        ):
            raise FileFormatError(f"ensemble file {json_path}: member {i} needs 'file' and 'weights_sha256' strings")
        out.append((json_path.parent / m["file"], m["weights_sha256"]))
    offset = doc.get("output_offset")
    if isinstance(offset, bool) or not isinstance(offset, (int, float)) or not math.isfinite(offset):
        raise FileFormatError(f"ensemble file {json_path}: 'output_offset' must be a finite number")
    return out


def load_ensemble(doc: dict[str, Any], json_path: Path) -> TCBFEnsemble:
    """An ensemble from its checked document (:func:`~safefilter.barriers.tcbf.load_model` calls this)."""
    from safefilter.barriers.tcbf.io import load_model, read_model_info

    models = []
    for path, sha in _members(doc, json_path):
        if read_model_info(path).weights_sha256 != sha:
            raise FileFormatError(f"ensemble file {json_path}: member {path} has other weights than recorded")
        models.append(load_model(path))
    try:
        return TCBFEnsemble(models, output_offset=float(doc["output_offset"])).eval()
    except ConfigError as exc:
        raise FileFormatError(f"ensemble file {json_path}: {exc}") from exc
