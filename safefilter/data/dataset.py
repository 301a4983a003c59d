"""Logged drive transitions for training T-CBF: the schema and its file format.

One sample = one control step of one drive
------------------------------------------
Let t index the control instants of a drive (spacing ``metadata.control_dt``
[s]) and let ``u_k`` denote the command *in effect at instant k*: the command
the robot executed over the step that ended at k (the filter's "last
command" at k; at a drive's first instant, the command before the drive
started — zero for a robot at rest). Sample i then holds two consecutive
instants t and t+1:

==============  ==================  =========  ==============================================
field           shape               dtype      meaning
==============  ==================  =========  ==============================================
patch_t         (N, rows, cols)     float32    patch at the pose of ``state_t``: heights
                                               relative to the robot [m], NaN = unknown
u_t             (N, 2)              float32    command in effect at t (executed over the
                                               step that ended at t): (v [m/s], ω [rad/s])
patch_next      (N, rows, cols)     float32    patch at t+1, in the robot frame at t+1
u_next          (N, 2)              float32    command executed from t to t+1 (the one the
                                               filter chooses at t)
state_t         (N, 6)              float64    (x, y, z [m], roll, pitch, yaw [rad]), world
state_next      (N, 6)              float64    the same at t+1
label_unsafe    (N,)                bool       instant t is unsafe (see below)
next_unsafe     (N,)                bool       instant t+1 is unsafe
unsafe_reason   (N,)                uint8      bitmask of :data:`REASON_FLAGS` that made t
                                               unsafe; 0 exactly when ``label_unsafe`` is False
testbed_id      (N,)                int64      terrain id (≥ 0); one testbed = one terrain
                                               of one difficulty
drive_id        (N,)                int64      drive id (≥ 0); a drive runs on one testbed
step            (N,)                int64      index t of the instant within its drive (≥ 0)
difficulty      (N,)                int8       index into ``metadata.difficulty_names``
==============  ==================  =========  ==============================================

``u``, ``state`` must be finite; patches may hold NaN but not ±inf.

How the network sees a sample (the T-CBF convention)
----------------------------------------------------
The network is always evaluated on a pair (patch at instant k, command in
effect at k). In the filter at time t that gives
``h_now = TCBF(patch_t, u_t)`` (current patch, last command) and
``h_next(u) = TCBF(patch at the pose predicted for u, u)``. In the data the
same pairs are ``(patch_t, u_t)`` and ``(patch_next, u_next)``, so:

* the safe / unsafe terms of the loss use ``(patch_t, u_t)`` with
  ``label_unsafe``;
* the CBF term uses the *safe transitions* (``label_unsafe`` and
  ``next_unsafe`` both False) with ``h_now = TCBF(patch_t, u_t)`` and
  ``h_next = TCBF(patch_next, u_next)`` — exactly the filter's row.

Labels (produced by the collection code)
----------------------------------------
Instant k is unsafe when the robot's state at k meets a criterion of
:class:`safefilter.criteria.SafetyCriteria` (|pitch| ≥ pitch_thresh, |roll| ≥
roll_thresh, tilt ≥ tilt_thresh, immobilized: displacement below
stuck_distance over stuck_window while |v_cmd| ≥ stuck_speed) — or, if the
collection uses a look-ahead, when one of them occurs within ``lookahead_s``
after k on the same drive (so the label anticipates the event the command
in effect is driving into). Store ``dataclasses.asdict(criteria)`` plus
``lookahead_s`` in ``metadata.criteria``; ``unsafe_reason`` records which
criteria fired (:data:`REASON_FLAGS`).

Each sample carries both ends of its transition, so subsetting (balancing,
splitting) never breaks a (t, t+1) pair; the last instant of a drive, which
has no t+1, is not a sample.

File format
-----------
``.npz`` written by :func:`numpy.savez_compressed`: one ``.npy`` member per
field plus ``metadata``, a 0-d unicode array holding the JSON of
:class:`DatasetMetadata` (with ``format`` and ``schema_version``). Loading never
unpickles (object dtypes are refused), checks every member's CRC, the schema
version, the presence, dtype and shape of every field, their consistency and
the finite values, and raises :class:`~safefilter.errors.FileFormatError`
for any mismatch, truncation or corruption.
"""

from __future__ import annotations

import json
import math
import os
import warnings
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from safefilter.errors import ConfigError, FileFormatError, InputError
from safefilter.fileio import NPZ_READ_ERRORS, check_format, open_atomic, read_npz

__all__ = [
    "SCHEMA_VERSION",
    "FORMAT",
    "FIELDS",
    "REASON_FLAGS",
    "DIFFICULTY_NAMES",
    "FieldSpec",
    "DatasetMetadata",
    "TransitionDataset",
    "split_by_testbed",
    "balance",
    "concat",
]

SCHEMA_VERSION = 1
"""Version of the dataset schema; bumped on any change of fields or meaning."""

FORMAT = "safefilter.transitions"
"""The ``format`` tag in a dataset file's metadata."""

DIFFICULTY_NAMES: tuple[str, ...] = ("low", "medium", "high", "hills", "side_slope", "ridges")
"""Default difficulty codes: ``difficulty == 0`` is "low", etc."""

REASON_FLAGS: dict[str, int] = {"pitch": 1, "roll": 2, "tilt": 4, "immobilized": 8, "other": 16}
"""Bits of ``unsafe_reason`` (the criteria of :class:`safefilter.criteria.SafetyCriteria`);
"other" covers e.g. leaving the terrain or a simulation failure."""

_REASON_MASK = sum(REASON_FLAGS.values())


@dataclass(frozen=True)
class FieldSpec:
    """One array of the schema.

    Attributes
    ----------
    dtype : str
        The exact NumPy dtype stored.
    trailing : tuple
        Shape after the sample axis; ``"rows"``/``"cols"`` stand for the patch size.
    finite : bool
        Values must be finite (else only ±inf is refused, NaN allowed).
    """

    dtype: str
    trailing: tuple
    finite: bool = True


FIELDS: dict[str, FieldSpec] = {
    "patch_t": FieldSpec("float32", ("rows", "cols"), finite=False),
    "u_t": FieldSpec("float32", (2,)),
    "patch_next": FieldSpec("float32", ("rows", "cols"), finite=False),
    "u_next": FieldSpec("float32", (2,)),
    "state_t": FieldSpec("float64", (6,)),
    "state_next": FieldSpec("float64", (6,)),
    "label_unsafe": FieldSpec("bool", ()),
    "next_unsafe": FieldSpec("bool", ()),
    "unsafe_reason": FieldSpec("uint8", ()),
    "testbed_id": FieldSpec("int64", ()),
    "drive_id": FieldSpec("int64", ()),
    "step": FieldSpec("int64", ()),
    "difficulty": FieldSpec("int8", ()),
}
"""The arrays of a :class:`TransitionDataset`, by name (see the module docstring)."""


def _check_json(value: Any, name: str) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise ConfigError(f"DatasetMetadata.{name} must be a dict, got {type(value).__name__}")
    try:
        text = json.dumps(value, allow_nan=False, sort_keys=True)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"DatasetMetadata.{name} must be JSON-serializable (finite numbers): {exc}") from exc
    return json.loads(text)


@dataclass(frozen=True)
class DatasetMetadata:
    """What a dataset is and how it was made.

    Attributes
    ----------
    patch_shape : (int, int)
        (rows along the heading, cols across) [cells].
    patch_resolution : float
        Cell size of the patch [m].
    control_dt : float
        Time from t to t+1 [s].
    difficulty_names : tuple of str
        Names of the ``difficulty`` codes.
    criteria : dict
        Labelling thresholds (e.g. ``pitch_thresh_rad``, ``roll_thresh_rad``,
        ``stuck_window_s``, ``stuck_min_displacement_m``,
        ``stuck_min_command_mps``, ``lookahead_s``), JSON values.
    patch_extra : dict
        Any further patch-extraction parameters (where the robot sits in the
        patch, interpolation, ...).
    seeds : dict
        Seeds the collection used.
    creation : dict
        Creation info (library version, date, command line, host, ...).
    """

    patch_shape: tuple[int, int] = (100, 40)
    patch_resolution: float = 0.008
    control_dt: float = 0.05
    difficulty_names: tuple[str, ...] = DIFFICULTY_NAMES
    criteria: dict[str, Any] = field(default_factory=dict)
    patch_extra: dict[str, Any] = field(default_factory=dict)
    seeds: dict[str, Any] = field(default_factory=dict)
    creation: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        shape = tuple(self.patch_shape) if not isinstance(self.patch_shape, (str, bytes)) else ()
        if len(shape) != 2 or not all(
            isinstance(v, (int, np.integer)) and not isinstance(v, bool) and v >= 1 for v in shape
        ):
            raise ConfigError(f"DatasetMetadata.patch_shape must be two positive integers, got {self.patch_shape!r}")
        object.__setattr__(self, "patch_shape", (int(shape[0]), int(shape[1])))
        for name in ("patch_resolution", "control_dt"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
                raise ConfigError(f"DatasetMetadata.{name} must be a positive finite number, got {value!r}")
            object.__setattr__(self, name, float(value))
        names = self.difficulty_names
        if isinstance(names, (str, bytes)) or not all(isinstance(n, str) for n in names) or len(names) == 0:
            raise ConfigError(f"DatasetMetadata.difficulty_names must be a non-empty sequence of str, got {names!r}")
        if len(set(names)) != len(names) or len(names) > 127:
            raise ConfigError(f"DatasetMetadata.difficulty_names must be distinct (at most 127), got {names!r}")
        object.__setattr__(self, "difficulty_names", tuple(names))
        for name in ("criteria", "patch_extra", "seeds", "creation"):
            object.__setattr__(self, name, _check_json(getattr(self, name), name))

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict including ``format`` and ``schema_version``."""
        return {
            "format": FORMAT,
            "schema_version": SCHEMA_VERSION,
            "patch_shape": list(self.patch_shape),
            "patch_resolution": self.patch_resolution,
            "control_dt": self.control_dt,
            "difficulty_names": list(self.difficulty_names),
            "criteria": self.criteria,
            "patch_extra": self.patch_extra,
            "seeds": self.seeds,
            "creation": self.creation,
        }

    @classmethod
    def from_dict(cls, data: Any) -> DatasetMetadata:
        """Inverse of :meth:`to_dict`; checks ``format`` and ``schema_version``.

        Raises
        ------
        FileFormatError
            Wrong format tag, schema version, or missing / unknown keys.
        """
        if not isinstance(data, dict):
            raise FileFormatError(f"dataset metadata must be a JSON object, got {type(data).__name__}")
        check_format(data, FORMAT, SCHEMA_VERSION, where="dataset metadata", kind="safefilter transition dataset")
        keys = {f.name for f in fields(cls)}
        body = {k: v for k, v in data.items() if k not in ("format", "schema_version")}
        missing = sorted(keys - set(body))
        extra = sorted(set(body) - keys)
        if missing or extra:
            raise FileFormatError(f"dataset metadata has missing keys {missing} / unknown keys {extra}")
        try:
            return cls(**body)
        except ConfigError as exc:
            raise FileFormatError(f"invalid dataset metadata: {exc}") from exc


def _coerce(name: str, value: Any, spec: FieldSpec) -> np.ndarray:
    """A C-contiguous, read-only copy of ``value`` in the field's dtype, checking the kind."""
    arr = np.asarray(value)
    target = np.dtype(spec.dtype)
    if arr.dtype.hasobject:
        raise InputError(f"{name}: object arrays are not allowed")
    if target.kind == "b":
        if arr.dtype.kind != "b":
            if arr.dtype.kind not in "iu" or not np.isin(arr, (0, 1)).all():
                raise InputError(f"{name} must be boolean (or 0/1 integers), got dtype {arr.dtype}")
    elif target.kind in "iu":
        if arr.dtype.kind not in "iub":
            raise InputError(f"{name} must be integer, got dtype {arr.dtype}")
        if arr.size:
            info = np.iinfo(target)
            lo, hi = int(arr.min()), int(arr.max())
            if lo < info.min or hi > info.max:
                raise InputError(f"{name} values [{lo}, {hi}] do not fit {target}")
    elif target.kind == "f":
        if arr.dtype.kind not in "iuf":
            raise InputError(f"{name} must be floating point, got dtype {arr.dtype}")
    out = np.array(arr, dtype=target, copy=True, order="C")
    out.flags.writeable = False
    return out


@dataclass(frozen=True, eq=False)
class TransitionDataset:
    """Logged transitions (see the module docstring for every field's meaning).

    Arrays are copied into their schema dtypes and made read-only; the
    constructor validates shapes, dtypes, finite values and consistency and
    raises :class:`~safefilter.errors.InputError` naming the problem.
    """

    patch_t: np.ndarray
    u_t: np.ndarray
    patch_next: np.ndarray
    u_next: np.ndarray
    state_t: np.ndarray
    state_next: np.ndarray
    label_unsafe: np.ndarray
    next_unsafe: np.ndarray
    unsafe_reason: np.ndarray
    testbed_id: np.ndarray
    drive_id: np.ndarray
    step: np.ndarray
    difficulty: np.ndarray
    metadata: DatasetMetadata = field(default_factory=DatasetMetadata)

    def __post_init__(self) -> None:
        if not isinstance(self.metadata, DatasetMetadata):
            raise InputError(f"metadata must be a DatasetMetadata, got {type(self.metadata).__name__}")
        rows, cols = self.metadata.patch_shape
        arrays = {name: _coerce(name, getattr(self, name), spec) for name, spec in FIELDS.items()}
        n = arrays["label_unsafe"].shape[0] if arrays["label_unsafe"].ndim == 1 else None
        if n is None:
            raise InputError(f"label_unsafe must be 1-D, got shape {arrays['label_unsafe'].shape}")
        for name, spec in FIELDS.items():
            arr = arrays[name]
            expected = (n, *(rows if d == "rows" else cols if d == "cols" else d for d in spec.trailing))
            if arr.shape != expected:
                raise InputError(f"{name} must have shape {expected}, got {arr.shape}")
            if arr.dtype.kind == "f":
                if spec.finite and not np.isfinite(arr).all():
                    raise InputError(f"{name} contains non-finite values")
                if not spec.finite and np.isinf(arr).any():
                    raise InputError(f"{name} contains ±inf (use NaN for unknown cells)")
        for name in ("testbed_id", "drive_id", "step"):
            if n and arrays[name].min() < 0:
                raise InputError(f"{name} must be ≥ 0")
        if n and (arrays["difficulty"].min() < 0 or arrays["difficulty"].max() >= len(self.metadata.difficulty_names)):
            raise InputError(
                f"difficulty codes must be in [0, {len(self.metadata.difficulty_names)}) "
                f"(metadata.difficulty_names = {self.metadata.difficulty_names})"
            )
        reason = arrays["unsafe_reason"]
        if np.any(reason & ~np.uint8(_REASON_MASK)):
            raise InputError(f"unsafe_reason has bits outside REASON_FLAGS {REASON_FLAGS}")
        if not np.array_equal(reason != 0, arrays["label_unsafe"]):
            raise InputError("unsafe_reason must be non-zero exactly where label_unsafe is True")
        _check_single_valued(arrays["drive_id"], arrays["testbed_id"], "drive", "testbed")
        _check_single_valued(arrays["testbed_id"], arrays["difficulty"], "testbed", "difficulty")
        for name, arr in arrays.items():
            object.__setattr__(self, name, arr)

    # ------------------------------------------------------------------ views
    def __len__(self) -> int:
        return int(self.label_unsafe.shape[0])

    @property
    def n_unsafe(self) -> int:
        """Number of samples labelled unsafe at t."""
        return int(self.label_unsafe.sum())

    @property
    def n_safe(self) -> int:
        """Number of samples labelled safe at t."""
        return len(self) - self.n_unsafe

    @property
    def safe_transition(self) -> np.ndarray:
        """(N,) bool: both t and t+1 safe (the samples of the CBF loss term)."""
        return ~self.label_unsafe & ~self.next_unsafe

    def arrays(self) -> dict[str, np.ndarray]:
        """The schema arrays by name (read-only views)."""
        return {name: getattr(self, name) for name in FIELDS}

    def subset(self, index: Any) -> TransitionDataset:
        """A new dataset with the samples selected by ``index`` (int array or bool mask)."""
        idx = np.asarray(index)
        if idx.dtype.kind == "b":
            if idx.shape != (len(self),):
                raise InputError(f"a boolean index must have shape ({len(self)},), got {idx.shape}")
        elif idx.dtype.kind in "iu":
            if idx.ndim != 1:
                raise InputError(f"an integer index must be 1-D, got shape {idx.shape}")
            if idx.size and (idx.min() < -len(self) or idx.max() >= len(self)):
                raise InputError(f"index out of range for a dataset of {len(self)} samples")
        else:
            raise InputError(f"index must be integers or booleans, got dtype {idx.dtype}")
        return TransitionDataset(**{name: arr[idx] for name, arr in self.arrays().items()}, metadata=self.metadata)

    # --------------------------------------------------------------- file I/O
    def save(self, path: str | os.PathLike) -> Path:
        """Write the dataset to ``path`` (``.npz`` is appended if missing), atomically.

        Returns
        -------
        Path
            The file written.
        """
        path = Path(path)
        if path.suffix != ".npz":
            path = path.with_name(path.name + ".npz")
        meta = np.array(json.dumps(self.metadata.to_dict(), sort_keys=True, allow_nan=False))
        with open_atomic(path) as fh:
            # typed as Any so mypy does not match the arrays against savez's allow_pickle flag
            named: dict[str, Any] = {"metadata": meta, **self.arrays()}
            np.savez_compressed(fh, **named)
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> TransitionDataset:
        """Read and validate a file written by :meth:`save`.

        Raises
        ------
        FileFormatError
            The file is missing, unreadable, truncated, corrupted, of another
            schema version, or any array is missing, extra, of the wrong dtype
            or shape, or fails validation.
        """
        path = Path(path)
        try:
            members = read_npz(path, "dataset file")
        except FileFormatError:
            raise
        except (FileNotFoundError, IsADirectoryError, PermissionError) as exc:
            raise FileFormatError(f"cannot read dataset file {path}: {exc}") from exc
        except NPZ_READ_ERRORS as exc:
            raise FileFormatError(
                f"dataset file {path} is corrupted or truncated: {type(exc).__name__}: {exc}"
            ) from exc
        expected = set(FIELDS) | {"metadata"}
        missing = sorted(expected - set(members))
        extra = sorted(set(members) - expected)
        if missing or extra:
            raise FileFormatError(f"dataset file {path}: missing arrays {missing}, unknown arrays {extra}")
        meta_arr = members["metadata"]
        if meta_arr.dtype.kind != "U" or meta_arr.shape != ():
            raise FileFormatError(f"dataset file {path}: 'metadata' must be a 0-d string array")
        try:
            meta_json = json.loads(str(meta_arr[()]))
        except ValueError as exc:
            raise FileFormatError(f"dataset file {path}: metadata is not valid JSON: {exc}") from exc
        try:
            metadata = DatasetMetadata.from_dict(meta_json)
        except FileFormatError as exc:
            raise FileFormatError(f"dataset file {path}: {exc}") from exc
        for name, spec in FIELDS.items():
            if members[name].dtype != np.dtype(spec.dtype):
                raise FileFormatError(
                    f"dataset file {path}: array {name!r} has dtype {members[name].dtype}, expected {spec.dtype}"
                )
        try:
            return cls(**{name: members[name] for name in FIELDS}, metadata=metadata)
        except (InputError, ConfigError) as exc:
            raise FileFormatError(f"dataset file {path} does not validate: {exc}") from exc


def _check_single_valued(keys: np.ndarray, values: np.ndarray, key_name: str, value_name: str) -> None:
    if keys.size == 0:
        return
    pairs = np.unique(np.stack([keys.astype(np.int64), values.astype(np.int64)], axis=1), axis=0)
    if len(np.unique(pairs[:, 0])) != len(pairs):
        bad = pairs[np.r_[False, pairs[1:, 0] == pairs[:-1, 0]], 0][0]
        raise InputError(f"{key_name} {int(bad)} has more than one {value_name}; each {key_name} must have exactly one")


# ------------------------------------------------------------------ operations
def split_by_testbed(
    dataset: TransitionDataset,
    holdout: float = 0.2,
    *,
    seed: int | np.random.Generator | None = None,
    stratify: bool = True,
) -> tuple[TransitionDataset, TransitionDataset]:
    """Split into (train, held-out) by whole testbeds, never by sample.

    Testbeds are drawn in random order into the held-out set until it holds at
    least ``holdout`` of the samples — within each difficulty when ``stratify``
    (so every difficulty with ≥ 2 testbeds is represented in both parts).
    At least one testbed is held out and at least one kept for training in
    every group that has two or more.

    Parameters
    ----------
    dataset : TransitionDataset
    holdout : float
        Target held-out fraction of the samples, in (0, 1).
    seed : int or numpy.random.Generator, optional
    stratify : bool
        Split each difficulty separately.

    Returns
    -------
    (TransitionDataset, TransitionDataset)
        Train and held-out parts; their testbed ids are disjoint.

    Raises
    ------
    ConfigError
        ``holdout`` outside (0, 1), or fewer than two testbeds overall.
    """
    if isinstance(holdout, bool) or not isinstance(holdout, (int, float)) or not 0.0 < holdout < 1.0:
        raise ConfigError(f"holdout must be a fraction in (0, 1), got {holdout!r}")
    rng = np.random.default_rng(seed)
    testbeds, first, counts = np.unique(dataset.testbed_id, return_index=True, return_counts=True)
    if len(testbeds) < 2:
        raise ConfigError(f"a split by testbed needs at least 2 testbeds, the dataset has {len(testbeds)}")
    difficulty_of = dataset.difficulty[first]  # one difficulty per testbed (validated by TransitionDataset)
    groups = np.unique(difficulty_of) if stratify else np.array([0])
    held: list[int] = []
    for g in groups:
        in_group = (difficulty_of == g) if stratify else np.ones(len(testbeds), dtype=bool)
        ids, cnt = testbeds[in_group], counts[in_group]
        if len(ids) < 2:
            name = dataset.metadata.difficulty_names[int(g)]
            warnings.warn(
                f"split_by_testbed: difficulty {name!r} has only {len(ids)} testbed; it goes to training only",
                stacklevel=2,
            )
            continue
        order = rng.permutation(len(ids))
        total, taken = cnt.sum(), 0
        for k, j in enumerate(order):
            if taken >= holdout * total or k == len(ids) - 1:
                break
            held.append(int(ids[j]))
            taken += int(cnt[j])
    if not held:
        raise ConfigError("split_by_testbed: no difficulty has two testbeds; use stratify=False")
    is_held = np.isin(dataset.testbed_id, np.array(held, dtype=np.int64))
    return dataset.subset(~is_held), dataset.subset(is_held)


BALANCE_STRATA: tuple[str, ...] = ("difficulty", "testbed_id")
"""Fields :func:`balance` can stratify by (``by=``)."""


def balance(
    dataset: TransitionDataset, *, seed: int | np.random.Generator | None = None, by: str | None = None
) -> TransitionDataset:
    """Subsample the majority class so safe and unsafe samples (by ``label_unsafe``) are equal in number.

    Parameters
    ----------
    dataset : TransitionDataset
    seed : int or Generator, optional
    by : {None, "difficulty", "testbed_id"}
        None: one draw over the whole set. A field name: balance inside each
        value of that field (each difficulty, each testbed) and keep the
        union, so no stratum's safe samples stand in for another's. Why it
        matters: nearly every unsafe sample comes from medium and high
        terrain while most safe samples come from low terrain; a global draw
        then teaches "rough terrain is unsafe" (on medium/high terrain the
        network sees about three unsafe samples per safe one). Strata with
        one class only contribute nothing.

    The kept samples stay in their original order.

    Raises
    ------
    InputError
        One of the classes is empty (in every stratum, with ``by``), or ``by`` is unknown.
    """
    rng = np.random.default_rng(seed)
    if by is None:
        groups = [np.arange(len(dataset))]
    elif by in BALANCE_STRATA:
        values = np.asarray(getattr(dataset, by))
        groups = [np.flatnonzero(values == v) for v in np.unique(values)]
    else:
        raise InputError(f"balance: by must be None or one of {BALANCE_STRATA}, got {by!r}")
    keep = []
    for idx in groups:
        lab = np.asarray(dataset.label_unsafe)[idx]
        unsafe, safe = idx[lab], idx[~lab]
        n = min(len(unsafe), len(safe))
        if n:
            keep += [rng.choice(unsafe, n, replace=False), rng.choice(safe, n, replace=False)]
    if not keep:
        n_u = int(np.asarray(dataset.label_unsafe).sum())
        raise InputError(
            f"cannot balance a dataset with {len(dataset) - n_u} safe and {n_u} unsafe samples"
            + (f" (no {by} has both)" if by is not None else "")
        )
    return dataset.subset(np.sort(np.concatenate(keep)))


def concat(datasets: Iterable[TransitionDataset], *, offset_drive_ids: bool = True) -> TransitionDataset:
    """Join datasets recorded with the same patch, timing, difficulty codes and criteria.

    Testbed ids are kept: the same id must mean the same terrain in every
    part. Drive ids are offset so that the parts' drives stay distinct (unless
    ``offset_drive_ids=False``). Seeds and creation info of the parts are
    kept as lists under ``"parts"``.

    Raises
    ------
    InputError
        No dataset given, or the parts' metadata differ in patch shape,
        resolution, control_dt, difficulty names, criteria or patch_extra.
    """
    parts: Sequence[TransitionDataset] = list(datasets)
    if not parts:
        raise InputError("concat needs at least one dataset")
    first = parts[0].metadata
    for k, ds in enumerate(parts[1:], start=1):
        m = ds.metadata
        for name in ("patch_shape", "patch_resolution", "control_dt", "difficulty_names", "criteria", "patch_extra"):
            if getattr(m, name) != getattr(first, name):
                raise InputError(
                    f"concat: dataset {k} has {name}={getattr(m, name)!r}, dataset 0 has {getattr(first, name)!r}"
                )
    arrays = {name: [getattr(ds, name) for ds in parts] for name in FIELDS}
    if offset_drive_ids:
        offset, shifted = 0, []
        for ds in parts:
            shifted.append(ds.drive_id + offset)
            if len(ds):
                offset = int(shifted[-1].max()) + 1
        arrays["drive_id"] = shifted
    if len(parts) == 1:
        metadata = first
    else:
        metadata = replace(
            first,
            seeds={"parts": [ds.metadata.seeds for ds in parts]},
            creation={"parts": [ds.metadata.creation for ds in parts]},
        )
    return TransitionDataset(**{name: np.concatenate(a, axis=0) for name, a in arrays.items()}, metadata=metadata)
