"""The transition dataset: schema validation, .npz round trip, robust loading, split / balance / concat."""

from __future__ import annotations

import io
import json
import zipfile

import numpy as np
import pytest

from safefilter.data.dataset import (
    FIELDS,
    REASON_FLAGS,
    DIFFICULTY_NAMES,
    DatasetMetadata,
    TransitionDataset,
    balance,
    concat,
    split_by_testbed,
)
from safefilter.errors import ConfigError, FileFormatError, InputError

SMALL = DatasetMetadata(
    patch_shape=(10, 4),
    patch_resolution=0.008,
    control_dt=0.05,
    criteria={"pitch_thresh_rad": 0.5, "roll_thresh_rad": 0.6, "lookahead_s": 0.5},
    seeds={"collect": 7},
    creation={"by": "test"},
)


def make_arrays(
    n_testbeds: int = 6, per_drive: int = 5, drives_per_testbed: int = 2, *, seed: int = 0, rows=10, cols=4
):
    """Consistent arrays: testbed k has difficulty k % 3; drive ids unique; ~1/3 unsafe."""
    rng = np.random.default_rng(seed)
    n = n_testbeds * drives_per_testbed * per_drive
    testbed = np.repeat(np.arange(n_testbeds), drives_per_testbed * per_drive)
    drive = np.repeat(np.arange(n_testbeds * drives_per_testbed), per_drive)
    patch = rng.normal(0, 0.05, (n, rows, cols)).astype(np.float32)
    patch[rng.random(patch.shape) < 0.1] = np.nan
    unsafe = rng.random(n) < 1 / 3
    return dict(
        patch_t=patch,
        u_t=rng.normal(size=(n, 2)).astype(np.float32),
        patch_next=np.roll(patch, -1, axis=0),
        u_next=rng.normal(size=(n, 2)).astype(np.float32),
        state_t=rng.normal(size=(n, 6)),
        state_next=rng.normal(size=(n, 6)),
        label_unsafe=unsafe,
        next_unsafe=rng.random(n) < 1 / 3,
        unsafe_reason=np.where(unsafe, REASON_FLAGS["pitch"] | REASON_FLAGS["immobilized"], 0).astype(np.uint8),
        testbed_id=testbed,
        drive_id=drive,
        step=np.tile(np.arange(per_drive), n_testbeds * drives_per_testbed),
        difficulty=(testbed % 3).astype(np.int8),
    )


def make_dataset(**kw) -> TransitionDataset:
    return TransitionDataset(**make_arrays(**kw), metadata=SMALL)


def assert_same(a: TransitionDataset, b: TransitionDataset) -> None:
    assert a.metadata == b.metadata
    for name in FIELDS:
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and x.shape == y.shape, name
        assert np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), name


# ------------------------------------------------------------ construction
def test_construction_coerces_and_freezes():
    arrays = make_arrays()
    arrays["u_t"] = arrays["u_t"].astype(np.float64)
    arrays["label_unsafe"] = arrays["label_unsafe"].astype(np.int32)
    ds = TransitionDataset(**arrays, metadata=SMALL)
    assert ds.u_t.dtype == np.float32 and ds.label_unsafe.dtype == bool
    assert len(ds) == 60 and ds.n_safe + ds.n_unsafe == 60
    assert not ds.patch_t.flags.writeable
    assert np.array_equal(ds.safe_transition, ~ds.label_unsafe & ~ds.next_unsafe)
    arrays["patch_t"][0, 0, 0] = 99.0  # the dataset holds a copy
    assert ds.patch_t[0, 0, 0] != 99.0


@pytest.mark.parametrize(
    "change,match",
    [
        (lambda a: a.update(patch_t=a["patch_t"][:, :, :3]), "patch_t must have shape"),
        (lambda a: a.update(u_next=a["u_next"][:-1]), "u_next must have shape"),
        (lambda a: a["u_t"].__setitem__((0, 0), np.nan), "u_t contains non-finite"),
        (lambda a: a["state_next"].__setitem__((3, 2), np.inf), "state_next contains non-finite"),
        (lambda a: a["patch_next"].__setitem__((1, 1, 1), np.inf), "±inf"),
        (lambda a: a.update(unsafe_reason=np.zeros_like(a["unsafe_reason"])), "unsafe_reason must be non-zero"),
        (lambda a: a["unsafe_reason"].__setitem__(np.argmax(a["label_unsafe"]), 64), "outside REASON_FLAGS"),
        (lambda a: a["difficulty"].__setitem__(0, len(DIFFICULTY_NAMES)), "difficulty codes"),
        (lambda a: a["testbed_id"].__setitem__(0, -1), "testbed_id must be"),
        (lambda a: a["testbed_id"].__setitem__(0, 5), "drive 0 has more than one testbed"),
        (lambda a: a.update(label_unsafe=np.full(60, 2)), "boolean"),
        (lambda a: a.update(step=a["step"].astype(float)), "integer"),
    ],
)
def test_construction_rejects_bad_arrays(change, match):
    arrays = make_arrays()
    change(arrays)
    with pytest.raises(InputError, match=match):
        TransitionDataset(**arrays, metadata=SMALL)


def test_metadata_validation():
    with pytest.raises(ConfigError):
        DatasetMetadata(patch_shape=(100,))
    with pytest.raises(ConfigError):
        DatasetMetadata(control_dt=0.0)
    with pytest.raises(ConfigError):
        DatasetMetadata(criteria={"x": float("nan")})
    with pytest.raises(ConfigError):
        DatasetMetadata(seeds={"rng": object()})
    with pytest.raises(ConfigError):
        DatasetMetadata(difficulty_names=("low", "low"))


# ------------------------------------------------------------------ file I/O
def test_save_load_round_trip(tmp_path):
    ds = make_dataset()
    path = ds.save(tmp_path / "drives")
    assert path.name == "drives.npz"
    back = TransitionDataset.load(path)
    assert_same(ds, back)
    assert np.isnan(back.patch_t).any()
    # the metadata is a JSON string array, readable without pickle
    with np.load(path, allow_pickle=False) as z:
        meta = json.loads(str(z["metadata"]))
    assert meta["schema_version"] == 1 and meta["criteria"]["pitch_thresh_rad"] == 0.5


def test_empty_dataset_round_trip(tmp_path):
    ds = make_dataset().subset(np.zeros(60, dtype=bool))
    assert len(ds) == 0
    assert len(TransitionDataset.load(ds.save(tmp_path / "empty.npz"))) == 0


def _write_npz(path, arrays, metadata):
    np.savez_compressed(path, metadata=np.array(json.dumps(metadata)), **arrays)


def _file_cases(tmp_path):
    ds = make_dataset()
    arrays = {k: np.asarray(v) for k, v in ds.arrays().items()}
    meta = ds.metadata.to_dict()
    yield "schema version 2 is not supported", arrays, {**meta, "schema_version": 2}
    yield "not a safefilter transition dataset", arrays, {**meta, "format": "something"}
    yield "missing keys", arrays, {k: v for k, v in meta.items() if k != "criteria"}
    yield "missing arrays \\['step'\\]", {k: v for k, v in arrays.items() if k != "step"}, meta
    yield "unknown arrays \\['velocity'\\]", {**arrays, "velocity": np.zeros(60)}, meta
    yield "dtype float64, expected float32", {**arrays, "patch_t": arrays["patch_t"].astype(np.float64)}, meta
    yield "does not validate.*patch_next must have shape", {**arrays, "patch_next": arrays["patch_next"][:, :9]}, meta
    bad_u = arrays["u_t"].copy()
    bad_u[5, 1] = np.nan
    yield "does not validate.*u_t contains non-finite", {**arrays, "u_t": bad_u}, meta
    yield "object arrays are refused", {**arrays, "drive_id": np.array([None] * 60, dtype=object)}, meta


@pytest.mark.parametrize("case", range(9))
def test_mismatched_files_raise_file_format_error(tmp_path, case):
    match, arrays, meta = list(_file_cases(tmp_path))[case]
    path = tmp_path / "bad.npz"
    _write_npz(path, arrays, meta)
    with pytest.raises(FileFormatError, match=match):
        TransitionDataset.load(path)


def test_unreadable_files_raise_file_format_error(tmp_path):
    with pytest.raises(FileFormatError, match="cannot read"):
        TransitionDataset.load(tmp_path / "missing.npz")
    (tmp_path / "text.npz").write_text("hello")
    with pytest.raises(FileFormatError, match="corrupted"):
        TransitionDataset.load(tmp_path / "text.npz")
    with zipfile.ZipFile(tmp_path / "other.npz", "w") as zf:
        zf.writestr("readme.txt", "not an array")
    with pytest.raises(FileFormatError, match="unexpected member"):
        TransitionDataset.load(tmp_path / "other.npz")
    path = tmp_path / "badjson.npz"
    np.savez_compressed(path, metadata=np.array("{not json"), **make_dataset().arrays())
    with pytest.raises(FileFormatError, match="not valid JSON"):
        TransitionDataset.load(path)


def test_truncated_files_raise_file_format_error(tmp_path):
    data = make_dataset().save(tmp_path / "ds.npz").read_bytes()
    for cut in np.linspace(0, len(data) - 1, 25).astype(int):
        (tmp_path / "cut.npz").write_bytes(data[:cut])
        with pytest.raises(FileFormatError):
            TransitionDataset.load(tmp_path / "cut.npz")


def test_fuzzed_files_raise_file_format_error_or_load_identically(tmp_path):
    ds = make_dataset(n_testbeds=2, drives_per_testbed=1, per_drive=3)
    data = ds.save(tmp_path / "ds.npz").read_bytes()
    rng = np.random.default_rng(1)
    path = tmp_path / "fuzz.npz"
    errors = 0
    for _ in range(150):
        corrupted = bytearray(data)
        for pos in rng.integers(0, len(data), size=int(rng.integers(1, 4))):
            corrupted[pos] ^= int(rng.integers(1, 256))
        path.write_bytes(bytes(corrupted))
        try:
            back = TransitionDataset.load(path)
        except FileFormatError:
            errors += 1
        else:  # the corruption hit a harmless byte (a timestamp, ...): the data must be intact
            assert_same(ds, back)
    assert errors > 100


def test_loading_never_unpickles(tmp_path):
    # an .npy member holding a pickled object array is refused before any unpickling
    buf = io.BytesIO()
    np.save(buf, np.array([{"evil": 1}], dtype=object), allow_pickle=True)
    path = tmp_path / "pickle.npz"
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("metadata.npy", buf.getvalue())
    with pytest.raises(FileFormatError, match="object arrays are refused"):
        TransitionDataset.load(path)


# ------------------------------------------------------------- operations
def test_split_by_testbed_is_disjoint_complete_and_seeded():
    ds = make_dataset(n_testbeds=12)
    train, val = split_by_testbed(ds, 0.25, seed=3)
    tr, va = set(train.testbed_id.tolist()), set(val.testbed_id.tolist())
    assert tr and va and not (tr & va)
    assert tr | va == set(ds.testbed_id.tolist())
    assert len(train) + len(val) == len(ds)
    assert set(val.difficulty.tolist()) == {0, 1, 2}  # stratified: every difficulty held out
    assert len(val) >= 0.25 * len(ds)
    again_train, again_val = split_by_testbed(ds, 0.25, seed=3)
    assert np.array_equal(again_val.testbed_id, val.testbed_id)
    other = {tuple(sorted(set(split_by_testbed(ds, 0.25, seed=s)[1].testbed_id.tolist()))) for s in range(8)}
    assert len(other) > 1


def test_split_keeps_each_group_in_training_and_warns_for_singletons():
    ds = make_dataset(n_testbeds=4)  # difficulties 0, 1, 2, 0: only "low" has two testbeds
    with pytest.warns(UserWarning, match="only 1 testbed"):
        train, val = split_by_testbed(ds, 0.9, seed=0)
    assert set(val.testbed_id.tolist()) in ({0}, {3})
    assert {0, 3} & set(train.testbed_id.tolist())
    with pytest.raises(ConfigError, match="at least 2 testbeds"):
        split_by_testbed(ds.subset(ds.testbed_id == 1), 0.2, seed=0)
    with pytest.raises(ConfigError, match="holdout"):
        split_by_testbed(ds, 1.0, seed=0)
    _, val = split_by_testbed(ds, 0.2, seed=0, stratify=False)
    assert len(set(val.testbed_id.tolist())) >= 1


def test_balance_gives_equal_classes_in_original_order():
    ds = make_dataset(n_testbeds=10)
    assert ds.n_safe != ds.n_unsafe
    bal = balance(ds, seed=0)
    assert bal.n_safe == bal.n_unsafe == min(ds.n_safe, ds.n_unsafe)
    # every unsafe sample (the minority) is kept, and order is preserved
    key = lambda d: list(zip(d.drive_id.tolist(), d.step.tolist()))  # noqa: E731
    assert key(bal) == sorted(key(bal))
    assert set(key(bal.subset(bal.label_unsafe))) == set(key(ds.subset(ds.label_unsafe)))
    with pytest.raises(InputError, match="cannot balance"):
        balance(ds.subset(~ds.label_unsafe), seed=0)


@pytest.mark.parametrize("by", ["difficulty", "testbed_id"])
def test_balance_within_strata(by):
    ds = make_dataset(n_testbeds=10)
    bal = balance(ds, seed=0, by=by)
    values = np.asarray(getattr(ds, by))
    expect = 0
    for v in np.unique(values):
        part, got = ds.subset(values == v), bal.subset(np.asarray(getattr(bal, by)) == v)
        n = min(part.n_safe, part.n_unsafe)
        assert got.n_safe == got.n_unsafe == n  # balanced inside every stratum
        expect += 2 * n
    assert len(bal) == expect
    assert balance(ds, seed=3, by=None).n_unsafe == balance(ds, seed=3).n_unsafe
    with pytest.raises(InputError, match="by must be"):
        balance(ds, seed=0, by="colour")
    with pytest.raises(InputError, match="no difficulty has both"):
        balance(ds.subset(~ds.label_unsafe), seed=0, by="difficulty")


def test_concat_offsets_drive_ids_and_checks_metadata():
    a, b = make_dataset(n_testbeds=2), make_dataset(n_testbeds=3, seed=1)
    both = concat([a, b])
    assert len(both) == len(a) + len(b)
    assert len(np.unique(both.drive_id)) == len(np.unique(a.drive_id)) + len(np.unique(b.drive_id))
    assert both.metadata.seeds == {"parts": [a.metadata.seeds, b.metadata.seeds]}
    assert np.array_equal(both.patch_t[len(a) :], b.patch_t, equal_nan=True)
    other = TransitionDataset(
        **make_arrays(n_testbeds=1), metadata=DatasetMetadata(patch_shape=(10, 4), control_dt=0.1)
    )
    with pytest.raises(InputError, match="control_dt"):
        concat([a, other])
    with pytest.raises(InputError, match="at least one"):
        concat([])


def test_subset_validates_index():
    ds = make_dataset()
    assert len(ds.subset(np.array([0, 5, 7]))) == 3
    with pytest.raises(InputError):
        ds.subset(np.array([0, 60]))
    with pytest.raises(InputError):
        ds.subset(np.ones(3, dtype=bool))
