"""The sidecars' contents: what each exported graph's ``<file>.onnx.json`` says (``docs/deploy.md``).

Built by :mod:`~safefilter.barriers.tcbf.onnx_export` from the models' own descriptions and read by
:mod:`~safefilter.barriers.tcbf.onnx_io`: plain dicts of JSON values.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

from safefilter.barriers.tcbf.onnx_kinematics import Kinematics
from safefilter.dynamics.learned.model import OUTPUT_NAMES
from safefilter.terrain.patches import PatchSpec

__all__ = ["tcbf_sidecars", "dynamics_sidecar", "STATE", "COMMAND"]

STATE = {
    "order": ["x", "y", "z", "roll", "pitch", "yaw"],
    "units": ["m", "m", "m", "rad", "rad", "rad"],
    "frame": "world; yaw about +z; pitch positive = nose down; roll positive = left side up",
}
"""The state convention the sidecars state."""

COMMAND = {"order": ["v", "omega"], "units": ["m/s", "rad/s"]}
"""The command convention the sidecars state."""

_AXES = (
    "patch[r, c]: r along the heading (row 0 = back), c across it (column 0 = right); sample (r, c) lies "
    "s_r = forward_offset + (r - (rows-1)/2)*resolution ahead of the robot's centre and "
    "l_c = (c - (cols-1)/2)*resolution to its left (safefilter.terrain.patches)"
)


def _io(names: tuple[str, ...], shapes: dict[str, list], doc: dict[str, dict]) -> list[dict]:
    return [{"name": n, "dtype": "float32", "shape": ["batch", *shapes[n]], **doc.get(n, {})} for n in names]


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _spec_dict(spec: PatchSpec) -> dict[str, Any]:
    return {"rows": spec.rows, "cols": spec.cols, "resolution": spec.resolution, "forward_offset": spec.forward_offset}


def tcbf_sidecars(
    stem: str,
    info: Any,
    cfg: Any,
    spec: PatchSpec,
    gamma: float,
    guard_entry: dict | None,
    names: tuple[str, ...],
    jnames: tuple[str, ...],
    versions: dict[str, str],
) -> tuple[dict, dict]:
    """(value graph's, Jacobian graph's) sidecar fields of a T-CBF export.

    ``info`` is the model's :class:`~safefilter.barriers.tcbf.io.ModelInfo`, ``cfg`` its
    :class:`~safefilter.barriers.tcbf.TCBFConfig`, ``gamma`` and ``guard_entry`` the torch barrier's.
    The value sidecar gets its ``jacobian`` entry when that graph is written.
    """
    loss = ((info.provenance or {}).get("train_config") or {}).get("loss") or {}
    shapes = {
        "patch": [spec.rows, spec.cols],
        "u": [2],
        "attitude": [2],
        "patch_dot": [2, spec.rows, spec.cols],
        "attitude_dot": [2, 2],
    }
    doc: dict[str, dict[str, Any]] = {
        "patch": {"units": "m", "description": "terrain height minus the robot's z reference; NaN = unknown"},
        "u": {"units": COMMAND["units"], "description": "command (v, omega)"},
        "attitude": {"units": ["rad", "rad"], "description": "(roll, pitch) at the patch's instant"},
        "patch_dot": {
            "units": ["m/(m/s)", "m/(rad/s)"],
            "description": "d patch / d u_k for k = (v, omega); 0 at unknown cells",
        },
        "attitude_dot": {"units": "rad per unit of u_k", "description": "d (roll, pitch) / d u_k"},
    }
    common = {
        "conventions": {
            "patch": {
                "spec": _spec_dict(spec),
                "axes": _AXES,
                "heights": "bilinear map height at the sample minus z_ref [m]; NaN where the sample is off the map "
                "or interpolates an unknown cell (a cell whose bilinear weight is not zero)",
                "z_ref": "h_now: the measured z; h_next: measured z + (z_pred(u) - z_pred(0)) of the dynamics",
                "unknown_map_cells": "filled with the lowest known height of the whole map before interpolation",
                "height_clip": cfg.height_clip,
                "unknown_fill": cfg.unknown_fill,
                "conservative_unknown": cfg.conservative_unknown,
                "ground_fill": cfg.ground_fill,
            },
            "command": COMMAND,
            "state": STATE,
            "barrier_sign": "h >= 0 safe, h < 0 unsafe",
        },
        "barrier": {
            "gamma": gamma,
            "gamma_source": "provenance.train_config.loss.gamma" if "gamma" in loss else "the TCBFBarrier default",
            "condition": "h_next(u) >= (1 - gamma) * h_now",
            "output_offset": cfg.output_offset,
            "control_period_s": (info.provenance or {}).get("control_dt"),
            "guard": guard_entry,
            "guard_rule": "a flagged patch has h = min(h, -unsafe_value); a flag at the current pose, a map older "
            "than max_map_age or a pose jump beyond max_pose_jump flags every h of the observation",
        },
        "config": cfg.to_dict(),
        "provenance": {
            "source_model": stem,
            "source_json": info.files.config.name,
            "source_json_sha256": _sha(info.files.config),
            "source_safetensors": info.files.weights.name,
            "source_sha256": info.weights_sha256,
            "source_command": (info.provenance or {}).get("command"),
            **versions,
        },
    }
    jside = {
        "kind": "tcbf_jvp",
        "inputs": _io(jnames, shapes, doc),
        "value_file": f"{stem}.onnx",
        "outputs": [
            {"name": "h", "dtype": "float32", "shape": ["batch"]},
            {
                "name": "h_dot",
                "dtype": "float32",
                "shape": ["batch", 2],
                "description": "dh/du_k along u tangent e_k and the given patch/attitude tangents",
            },
        ],
        **common,
    }
    side = {
        "kind": "tcbf",
        "inputs": _io(names, shapes, doc),
        "outputs": [{"name": "h", "dtype": "float32", "shape": ["batch"], "description": "h >= 0 safe"}],
        **common,
    }
    return side, jside


def dynamics_sidecar(
    stem: str,
    jpath: Path,
    desc: dict,
    cfg: Any,
    spec: PatchSpec,
    kinematics: Kinematics,
    names: tuple[str, ...],
    versions: dict[str, str],
) -> dict:
    """The sidecar fields of a learned dynamics export (``desc``: its model JSON, ``cfg`` its config)."""
    doc: dict[str, dict[str, Any]] = {
        "patch": {"units": "m", "description": "terrain height minus the robot's z at the current pose; NaN = unknown"},
        "roll_pitch": {"units": ["rad", "rad"], "description": "current (roll, pitch)"},
        "u": {"units": COMMAND["units"], "description": "command (v, omega)"},
    }
    delta = {
        "name": "delta",
        "dtype": "float32",
        "shape": ["batch", 6],
        "order": list(OUTPUT_NAMES),
        "units": ["m", "m", "rad", "rad", "rad", "m"],
        "description": "one control period: displacement in the body frame of the current pose, yaw change, "
        "next roll and pitch, change of z",
    }
    common = {
        "inputs": _io(names, {"patch": [spec.rows, spec.cols], "roll_pitch": [2], "u": [2]}, doc),
        "conventions": {
            "patch": {
                "spec": _spec_dict(spec),
                "axes": _AXES,
                "heights": "relative to the robot's z at the current pose; NaN = unknown",
            },
            "dt": cfg.dt,
            "state": STATE,
            "command": COMMAND,
            "next_state": "x' = x + cos(yaw) dx_b - sin(yaw) dy_b, y' = y + sin(yaw) dx_b + cos(yaw) dy_b, "
            "z' = z + dz, roll' and pitch' as predicted, yaw' = wrap(yaw + dyaw) to [-pi, pi)",
            "kinematics": kinematics.to_dict(),
            "residual": cfg.residual,
        },
        "config": cfg.to_dict(),
        "provenance": {
            "source_model": stem,
            "source_json": jpath.name,
            "source_json_sha256": _sha(jpath),
            "source_safetensors": desc.get("weights_file"),
            "source_sha256": desc["weights_sha256"],
            "source_command": (desc.get("provenance") or {}).get("command"),
            **versions,
        },
    }
    side = {
        "kind": "dynamics",
        "outputs": [
            delta,
            {
                "name": "delta_dot",
                "dtype": "float32",
                "shape": ["batch", 6, 2],
                "description": "d delta / d (v, omega)",
            },
        ],
        **common,
    }
    return side
