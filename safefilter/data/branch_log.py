"""The compact log of branched drives: small enough to commit, complete enough to rebuild every patch.

A counterfactual collection (:mod:`safefilter.data.counterfactual`) does not
store patches (two 100 × 40 float32 patches per sample, 32 kB). It stores what
reproduces them exactly: each drive's terrain seed, its states and commands at
every control instant, the camera poses the local map was built from
(:attr:`~safefilter.sim.LocalMapper.observations`), and per branch the held
command, the state one step in and the labels. :func:`~safefilter.data.counterfactual.build_dataset`
regenerates the terrain, replays the camera and extracts the patches.

Arrays (``.npz``, compressed), one row per ...

=================  ==========  ========  ============================================================
name               shape       dtype     meaning
=================  ==========  ========  ============================================================
drive_id           (D,)        int64     ... drive: its index in the collection plan
drive_difficulty   (D,)        int8      index into ``metadata["difficulty_names"]``
drive_testbed      (D,)        int64     testbed seed (``generate(difficulty, seed=...)``)
drive_kind         (D,)        int8      0 random, 1 hazard (the driver actually used)
drive_steps        (D,)        int64     instants logged (T_i, instant 0 included)
drive_obs          (D,)        int64     camera observations logged
step_time          (S,)        float64   ... instant of every drive, drives one after another [s]
step_state         (S, 12)     float64   state vector (x, y, z, roll, pitch, yaw, body velocity,
                                         angular velocity) [m, rad, m/s, rad/s]
step_command       (S, 2)      float64   command in effect (v [m/s], ω [rad/s])
step_obs_count     (S,)        int64     camera observations (of this drive) behind the map of the instant
observations       (M, 5)      float64   ... camera observation: x, y, z [m], yaw, pitch [rad]
branch_drive       (N,)        int64     ... branch: the drive_id
branch_step        (N,)        int64     instant t it starts from
branch_kind        (N,)        int8      index into :data:`~safefilter.data.branches.BRANCH_KINDS`
branch_command     (N, 2)      float64   the held command (v [m/s], ω [rad/s]) as the world received it
branch_state_next  (N, 12)     float64   state one control step into the branch (NaN: none)
branch_unsafe      (N, 2)      bool      labels of t and t+1
branch_certain     (N, 2)      bool      whether each label is certain
branch_reason      (N, 2)      uint8     reason bits of t and t+1
branch_steps       (N,)        int16     control steps simulated
=================  ==========  ========  ============================================================

``metadata`` (JSON) holds the collection and branch configs, the seed, the
difficulty names, timing and creation info.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from safefilter.errors import FileFormatError, InputError

__all__ = ["LOG_FORMAT", "LOG_FIELDS", "BranchLog"]

LOG_FORMAT = "safefilter.branch_log"
_VERSION = 1

LOG_FIELDS: dict[str, tuple[str, tuple[int, ...], str]] = {
    "drive_id": ("D", (), "int64"),
    "drive_difficulty": ("D", (), "int8"),
    "drive_testbed": ("D", (), "int64"),
    "drive_kind": ("D", (), "int8"),
    "drive_steps": ("D", (), "int64"),
    "drive_obs": ("D", (), "int64"),
    "step_time": ("S", (), "float64"),
    "step_state": ("S", (12,), "float64"),
    "step_command": ("S", (2,), "float64"),
    "step_obs_count": ("S", (), "int64"),
    "observations": ("M", (5,), "float64"),
    "branch_drive": ("N", (), "int64"),
    "branch_step": ("N", (), "int64"),
    "branch_kind": ("N", (), "int8"),
    "branch_command": ("N", (2,), "float64"),
    "branch_state_next": ("N", (12,), "float64"),
    "branch_unsafe": ("N", (2,), "bool"),
    "branch_certain": ("N", (2,), "bool"),
    "branch_reason": ("N", (2,), "uint8"),
    "branch_steps": ("N", (), "int16"),
}
"""name → (row kind, trailing shape, dtype) of every array of a :class:`BranchLog`."""


@dataclass
class BranchLog:
    """Branched drives (arrays of :data:`LOG_FIELDS`) and their metadata.

    Build one with :meth:`from_drives` or :meth:`load`; join several with :meth:`concat`.
    """

    arrays: dict[str, np.ndarray]
    metadata: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        missing = sorted(set(LOG_FIELDS) - set(self.arrays))
        extra = sorted(set(self.arrays) - set(LOG_FIELDS))
        if missing or extra:
            raise InputError(f"a branch log needs exactly the fields of LOG_FIELDS; missing {missing}, extra {extra}")
        sizes: dict[str, int] = {}
        out = {}
        for name, (rows, trailing, dtype) in LOG_FIELDS.items():
            a = np.asarray(self.arrays[name])
            if a.ndim != 1 + len(trailing) or tuple(a.shape[1:]) != trailing:
                raise InputError(f"branch log field {name!r} must have shape ({rows}, {trailing}), got {a.shape}")
            if sizes.setdefault(rows, a.shape[0]) != a.shape[0]:
                raise InputError(f"branch log field {name!r} has {a.shape[0]} rows, other {rows} fields {sizes[rows]}")
            out[name] = a.astype(dtype, copy=False)
        self.arrays = out
        if int(out["drive_steps"].sum()) != sizes["S"] or int(out["drive_obs"].sum()) != sizes["M"]:
            raise InputError("branch log: drive_steps / drive_obs do not add up to the step / observation rows")
        if not np.isfinite(out["step_state"]).all() or not np.isfinite(out["observations"]).all():
            raise InputError("branch log: step states and observations must be finite")
        if not isinstance(self.metadata, dict):
            raise InputError("branch log metadata must be a dict")

    # ---------------------------------------------------------------- sizes
    @property
    def n_drives(self) -> int:
        return int(self.arrays["drive_id"].shape[0])

    @property
    def n_branches(self) -> int:
        return int(self.arrays["branch_drive"].shape[0])

    def step_offsets(self) -> np.ndarray:
        """Row of each drive's instant 0 in the ``step_*`` arrays, shape (D + 1,)."""
        return np.concatenate([[0], np.cumsum(self.arrays["drive_steps"])]).astype(np.int64)

    def obs_offsets(self) -> np.ndarray:
        """Row of each drive's first observation, shape (D + 1,)."""
        return np.concatenate([[0], np.cumsum(self.arrays["drive_obs"])]).astype(np.int64)

    def branch_owner(self) -> np.ndarray:
        """Row (in the ``drive_*`` arrays) of the drive each branch belongs to, shape (N,).

        A branch names its drive by ``branch_drive`` (the drive's id), and ids repeat when
        logs of different collections (seeds) are joined; but every log keeps a drive's
        branches together and in the drives' order, so the owner is the drive whose id
        the run of branches carries, found walking both in order.

        Raises
        ------
        InputError
            If the branches are not grouped in the drives' order.
        """
        bd = self.arrays["branch_drive"]
        ids = self.arrays["drive_id"]
        owner = np.empty(bd.shape[0], dtype=np.int64)
        if bd.size == 0:
            return owner
        starts = np.r_[0, np.flatnonzero(np.diff(bd) != 0) + 1]
        ends = np.r_[starts[1:], bd.size]
        j = 0
        for a, b in zip(starts.tolist(), ends.tolist()):
            while j < ids.shape[0] and ids[j] != bd[a]:
                j += 1
            if j == ids.shape[0]:
                raise InputError(f"branch {a} names drive {int(bd[a])}, which is not among the following drives")
            owner[a:b] = j
            j += 1
        return owner

    # ---------------------------------------------------------------- building
    @classmethod
    def from_drives(cls, drives: list[dict[str, np.ndarray]], metadata: dict[str, Any]) -> BranchLog:
        """Join per-drive arrays (each a dict of :data:`LOG_FIELDS`) in order."""
        if not drives:
            empty = {name: np.zeros((0, *trailing), dtype=dtype) for name, (_, trailing, dtype) in LOG_FIELDS.items()}
            return cls(empty, dict(metadata))
        arrays = {name: np.concatenate([d[name] for d in drives], axis=0) for name in LOG_FIELDS}
        return cls(arrays, dict(metadata))

    @classmethod
    def concat(cls, logs: list[BranchLog]) -> BranchLog:
        """Join logs (e.g. the chunks of one collection); drive ids must not repeat.

        The metadata of the first is kept, with ``"parts"`` listing every part's metadata.
        """
        if not logs:
            raise InputError("concat needs at least one branch log")
        # terrain kinds are only ever appended to the names, so a shorter list must be a prefix of the longest
        names = sorted({tuple(log.metadata.get("difficulty_names", ())) for log in logs}, key=len)
        if any(n != names[-1][: len(n)] for n in names):
            raise InputError(f"branch logs with different difficulty names cannot be joined: {names}")
        arrays = {name: np.concatenate([log.arrays[name] for log in logs], axis=0) for name in LOG_FIELDS}
        seeds = np.concatenate(
            [np.full(log.n_drives, int(log.metadata.get("seed", -1)), dtype=np.int64) for log in logs]
        )
        pairs = np.stack([seeds, arrays["drive_id"]], axis=1)
        if np.unique(pairs, axis=0).shape[0] != pairs.shape[0]:
            raise InputError("branch logs repeat a (seed, drive) pair: the same drives were joined twice")
        meta = dict(logs[0].metadata)
        meta["difficulty_names"] = list(names[-1])
        meta["parts"] = [{k: v for k, v in log.metadata.items() if k != "parts"} for log in logs]
        return cls(arrays, meta)

    # ---------------------------------------------------------------- files
    def save(self, path: str | os.PathLike) -> Path:
        """Write a compressed ``.npz`` (``.npz`` is appended if missing); returns the path."""
        p = Path(path)
        if p.suffix != ".npz":
            p = p.with_name(p.name + ".npz")
        header = {"format": LOG_FORMAT, "version": _VERSION, "metadata": self.metadata}
        tmp = p.with_name(p.name + ".tmp.npz")
        payload: dict[str, Any] = {"__header__": np.array(json.dumps(header)), **self.arrays}
        np.savez_compressed(tmp, **payload)
        os.replace(tmp, p)
        return p

    @classmethod
    def load(cls, path: str | os.PathLike) -> BranchLog:
        """Read a log written by :meth:`save` (no pickles are loaded)."""
        p = Path(path)
        try:
            with np.load(p, allow_pickle=False) as f:
                header = json.loads(str(f["__header__"]))
                arrays = {name: f[name] for name in LOG_FIELDS}
        except (OSError, KeyError, ValueError) as exc:
            raise FileFormatError(f"{p}: not a readable branch log ({exc})") from exc
        if not isinstance(header, dict) or header.get("format") != LOG_FORMAT:
            raise FileFormatError(f"{p}: not a {LOG_FORMAT} file")
        if header.get("version") != _VERSION:
            raise FileFormatError(f"{p}: branch log version {header.get('version')!r}, this library reads {_VERSION}")
        try:
            return cls(arrays, header.get("metadata") or {})
        except InputError as exc:
            raise FileFormatError(f"{p}: {exc}") from exc

    @staticmethod
    def is_log(path: str | os.PathLike) -> bool:
        """Whether ``path`` is a branch log file (reads only its header)."""
        try:
            with np.load(Path(path), allow_pickle=False) as f:
                if "__header__" not in f.files:
                    return False
                return json.loads(str(f["__header__"])).get("format") == LOG_FORMAT
        except (OSError, ValueError, AttributeError):
            return False
