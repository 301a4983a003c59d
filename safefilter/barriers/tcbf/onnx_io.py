"""Files of the exported T-CBF: the ONNX sidecar format and loading a graph without executing code.

Every exported graph ``x.onnx`` has a sidecar ``x.onnx.json`` (format :data:`ONNX_FORMAT`, schema
:data:`ONNX_SCHEMA_VERSION`; its fields are listed in ``docs/deploy.md``). :meth:`OnnxNetwork.load`
reads the sidecar (JSON), reads the ``.onnx`` bytes once, checks their sha256 against the sidecar
(a modified file is a :class:`~safefilter.errors.FileFormatError`), hands those same bytes to an
``onnxruntime.InferenceSession`` (no custom-op library registered: loading runs no code of the
file's), and checks that the session's input and output names, dtypes and shapes are the sidecar's.
:class:`GuardLimits` reads a T-CBF input guard's JSON. Nothing here imports torch; onnxruntime is
imported when a graph is loaded (:func:`require_onnxruntime` names the extra to install).
"""

from __future__ import annotations

import hashlib
import math
import os
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from safefilter.barriers.tcbf.onnx_geometry import F32
from safefilter.errors import ConfigError, FileFormatError
from safefilter.fileio import check_format, read_json

__all__ = [
    "ONNX_FORMAT",
    "ONNX_SCHEMA_VERSION",
    "INPUTS",
    "OnnxNetwork",
    "GuardLimits",
    "guard_from_sidecar",
    "read_sidecar",
    "sidecar_path",
    "require_onnxruntime",
]

ONNX_FORMAT = "safefilter.onnx"
"""The ``format`` tag of an ONNX sidecar (``<name>.onnx.json``)."""

ONNX_SCHEMA_VERSION = 1
"""Version of the sidecar layout."""

INPUTS = {
    "tcbf": ("patch", "u"),
    "tcbf_attitude": ("patch", "u", "attitude"),
    "tcbf_jvp": ("patch", "u", "patch_dot"),
    "tcbf_jvp_attitude": ("patch", "u", "attitude", "patch_dot", "attitude_dot"),
    "dynamics": ("patch", "roll_pitch", "u"),
}
"""Input names of the exported graphs, in order, by kind (with ``_attitude``: a T-CBF with attitude inputs)."""

_ORT_DTYPES = {"tensor(float)": "float32", "tensor(double)": "float64"}


def require_onnxruntime() -> Any:
    """``import onnxruntime``, or a :class:`ConfigError` naming the extra to install."""
    try:
        import onnxruntime
    except ImportError as exc:
        raise ConfigError(f"the ONNX T-CBF needs onnxruntime ({exc}): pip install 'safefilter[onnx]'") from exc
    return onnxruntime


def sidecar_path(onnx_path: str | os.PathLike) -> Path:
    """The sidecar of ``x.onnx``: ``x.onnx.json`` (a sidecar path is returned as it is)."""
    p = Path(onnx_path)
    return p if p.name.endswith(".onnx.json") else p.with_name(p.name + ".json")


def read_sidecar(path: str | os.PathLike) -> Any:
    """The parsed JSON of a sidecar (FileFormatError when missing or not JSON)."""
    return read_json(Path(path), "ONNX sidecar")


def _plain_name(value: Any, where: Path, key: str) -> str:
    if not isinstance(value, str) or not value or Path(value).name != value or value in (".", ".."):
        raise FileFormatError(f"{where}: {key!r} must be a plain file name, got {value!r}")
    return value


def _verified_bytes(path: Path, sha: Any, side: Path, what: str) -> bytes:
    try:
        blob = path.read_bytes()
    except OSError as exc:
        raise FileFormatError(f"cannot read {what} {path}: {exc}") from exc
    if hashlib.sha256(blob).hexdigest() != sha:
        raise FileFormatError(f"{what} {path} does not match the sha256 in {side} (corrupted or replaced)")
    return blob


@dataclass(frozen=True, eq=False)
class OnnxNetwork:
    """One exported graph: its verified sidecar and an onnxruntime session on its bytes.

    Attributes
    ----------
    path : Path
        The ``.onnx`` file.
    sidecar : dict
        The parsed ``<name>.onnx.json`` (fields: ``docs/deploy.md``).
    kind : str
        A key of :data:`INPUTS` without ``_attitude``.
    input_names, output_names : tuple of str
    session : onnxruntime.InferenceSession
    """

    path: Path
    sidecar: dict
    kind: str
    input_names: tuple[str, ...]
    output_names: tuple[str, ...]
    session: Any

    @classmethod
    def load(cls, path: str | os.PathLike, *, threads: int = 1, kind: str | None = None) -> OnnxNetwork:
        """Load ``x.onnx`` (or its sidecar ``x.onnx.json``) after checking the sidecar and the sha256.

        Parameters
        ----------
        path : path
        threads : int
            onnxruntime intra-op threads (1: one core, as the latency benchmark measures).
        kind : str, optional
            The kind the sidecar must declare.

        Raises
        ------
        FileFormatError
            A missing or malformed sidecar, a missing ``.onnx``, a sha256 mismatch, a graph
            onnxruntime rejects, inputs or outputs that differ from the sidecar's, another kind.
        ConfigError
            onnxruntime is not installed.
        """
        ort = require_onnxruntime()
        side = sidecar_path(path)
        doc = read_json(side, "ONNX sidecar")
        if not isinstance(doc, dict):
            raise FileFormatError(f"ONNX sidecar {side} must hold a JSON object")
        check_format(
            doc, ONNX_FORMAT, ONNX_SCHEMA_VERSION, where=f"ONNX sidecar {side}", kind="safefilter ONNX sidecar"
        )
        need = {"kind", "onnx_file", "onnx_sha256", "inputs", "outputs", "conventions", "provenance"}
        missing = sorted(need - set(doc))
        if missing:
            raise FileFormatError(f"ONNX sidecar {side}: missing keys {missing}")
        found = doc["kind"]
        if found not in ("tcbf", "tcbf_jvp", "dynamics") or (kind is not None and found != kind):
            raise FileFormatError(f"ONNX sidecar {side}: kind {found!r}, expected {kind or 'a graph kind'!r}")
        onnx_path = side.parent / _plain_name(doc["onnx_file"], side, "onnx_file")
        blob = _verified_bytes(onnx_path, doc["onnx_sha256"], side, "ONNX file")
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = int(threads)
        opts.inter_op_num_threads = 1
        try:
            session = ort.InferenceSession(blob, sess_options=opts, providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime's own error types: all mean "not a usable graph"
            raise FileFormatError(f"onnxruntime cannot load {onnx_path}: {type(exc).__name__}: {exc}") from exc
        _check_io(side, "inputs", doc["inputs"], session.get_inputs())
        _check_io(side, "outputs", doc["outputs"], session.get_outputs())
        names = tuple(a.name for a in session.get_inputs())
        if names not in (INPUTS[found], INPUTS.get(found + "_attitude")):
            raise FileFormatError(f"{onnx_path}: inputs {names} are not those of a {found} graph")
        outs = tuple(a.name for a in session.get_outputs())
        return cls(path=onnx_path, sidecar=doc, kind=found, input_names=names, output_names=outs, session=session)

    def run(self, *inputs: np.ndarray) -> list[np.ndarray]:
        """The graph's outputs for inputs in :attr:`input_names` order (cast to C-contiguous float32)."""
        feeds = {k: np.ascontiguousarray(v, dtype=F32) for k, v in zip(self.input_names, inputs, strict=True)}
        return self.session.run(None, feeds)

    def jacobian(self, *, threads: int = 1) -> OnnxNetwork:
        """The Jacobian graph this value graph's sidecar names, its sha256 checked against both sidecars."""
        entry = self.sidecar.get("jacobian")
        side = sidecar_path(self.path)
        if not isinstance(entry, dict) or "file" not in entry or "sha256" not in entry:
            raise FileFormatError(f"ONNX sidecar {side} names no Jacobian graph ('jacobian': file, sha256)")
        jpath = side.parent / _plain_name(entry["file"], side, "jacobian.file")
        _verified_bytes(jpath, entry["sha256"], side, "ONNX Jacobian file")
        return OnnxNetwork.load(jpath, threads=threads, kind=self.kind + "_jvp")


def _check_io(side: Path, what: str, declared: Any, actual: list) -> None:
    if not isinstance(declared, list) or not all(isinstance(d, dict) for d in declared):
        raise FileFormatError(f"ONNX sidecar {side}: {what!r} must be a list of objects")
    got = [
        (a.name, _ORT_DTYPES.get(a.type, a.type), [d if isinstance(d, int) else "batch" for d in a.shape])
        for a in actual
    ]
    want = [(d.get("name"), d.get("dtype"), d.get("shape")) for d in declared]
    if got != want:
        raise FileFormatError(f"{side}: the graph's {what} {got} differ from the sidecar's {want}")


@dataclass(frozen=True)
class GuardLimits:
    """The limits of a :class:`~safefilter.barriers.tcbf.guard.PatchGuard`, read from its JSON without torch.

    Same fields, defaults and meaning (a file without ``max_clipped`` does not check ``clipped``);
    :meth:`load` refuses a guard file with a field it does not know (a check this reader would
    silently skip), and :meth:`rejects` is :meth:`PatchGuard.rejects`.
    """

    max_impulse: float
    max_plateau: float
    max_tilt: float
    height_center: float
    max_height: float
    impulse_tol: float = 0.03
    unsafe_value: float = 1.0
    max_map_age: float | None = None
    max_pose_jump: float | None = None
    max_clipped: float | None = None
    clip_edge_tol: float = 0.003

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name in ("max_map_age", "max_pose_jump", "max_clipped") and v is None:
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ConfigError(f"GuardLimits.{f.name} must be a finite number, got {v!r}")
            if f.name != "height_center" and v < 0:
                raise ConfigError(f"GuardLimits.{f.name} must be ≥ 0, got {v!r}")

    @classmethod
    def load(cls, path: str | os.PathLike) -> GuardLimits:
        """Read a guard file (``<model>.guard.json``, format ``safefilter.tcbf_guard``)."""
        data = read_json(Path(path), "T-CBF guard")
        if not isinstance(data, dict) or data.get("format") != "safefilter.tcbf_guard":
            raise FileFormatError(f"{path} is not a T-CBF guard file (format 'safefilter.tcbf_guard')")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known - {"format", "version", "provenance"})
        if unknown:
            raise FileFormatError(f"{path}: guard fields {unknown} are not known to this reader (a newer guard?)")
        try:
            return cls(**{k: data[k] for k in known if k in data})
        except (TypeError, ConfigError) as exc:
            raise FileFormatError(f"{path}: invalid guard: {exc}") from exc

    def rejects(self, obs: Any) -> bool:
        """Whether an observation's map is too old or its pose jumped too far (``obs.map_age``,
        ``obs.pose_jump``; an observation without them passes)."""
        age, jump = float(getattr(obs, "map_age", 0.0)), float(getattr(obs, "pose_jump", 0.0))
        return (self.max_map_age is not None and age > self.max_map_age) or (
            self.max_pose_jump is not None and jump > self.max_pose_jump
        )

    def as_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


def guard_from_sidecar(net: OnnxNetwork) -> GuardLimits | None:
    """The guard the T-CBF sidecar names, beside it, its sha256 checked (None when it names none)."""
    entry = (net.sidecar.get("barrier") or {}).get("guard")
    if entry is None:
        return None
    side = sidecar_path(net.path)
    if not isinstance(entry, dict) or "file" not in entry or "sha256" not in entry:
        raise FileFormatError(f"ONNX sidecar {side}: 'barrier.guard' must have 'file' and 'sha256'")
    path = side.parent / _plain_name(entry["file"], side, "barrier.guard.file")
    _verified_bytes(path, entry["sha256"], side, "guard file")
    return GuardLimits.load(path)
