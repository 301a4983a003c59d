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
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import torch
from torch import nn

from safefilter.barriers.tcbf.network import TCBF
from safefilter.errors import ConfigError, FileFormatError

__all__ = ["TCBFEnsemble", "ENSEMBLE_FORMAT", "ENSEMBLE_SCHEMA_VERSION"]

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
