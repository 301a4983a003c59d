"""Hostile files: no loader executes code, and corrupted DEM files give FileFormatError.

Already covered elsewhere (not repeated): byte-flip fuzzing, truncation, wrong versions and
shapes of dataset files (tests/data/test_dataset.py) and of model files (tests/barriers/tcbf/test_network.py);
DEM files with missing or misshapen arrays and an object-array ``heights`` (tests/terrain/test_dem.py).
Added here: a scan of the package for unpickling calls; pickles whose loading would run
code (a marker file is created if it runs) fed to every loader; byte-flip and truncation
fuzzing of DEM files (.npz and GeoTIFF).
"""

from __future__ import annotations

import hashlib
import io
import json
import logging
import pathlib
import re
import struct
import zipfile

import numpy as np
import pytest
import torch

import safefilter
from safefilter.barriers.tcbf import TCBF, load_model, save_model
from safefilter.data.dataset import TransitionDataset
from safefilter.errors import FileFormatError, SafeFilterError
from safefilter.terrain import HeightMap, load_dem, save_dem

PACKAGE = pathlib.Path(safefilter.__file__).parent


# ------------------------------------------------------------------------ the source
def test_the_package_never_unpickles():
    """No pickle, no torch.load (a pickle), no allow_pickle=True; every np.load says allow_pickle=False."""
    banned = re.compile(r"\bimport pickle\b|\bfrom pickle\b|\bcPickle\b|\bdill\b|\bjoblib\b|\bshelve\b|"
                        r"(?<![\w.])torch\.load\(|allow_pickle\s*=\s*True|pickle\.loads?\(|marshal\.loads?\(")
    offenders, np_loads = [], 0
    for path in sorted(PACKAGE.rglob("*.py")):
        text = path.read_text()
        for i, line in enumerate(text.splitlines(), 1):
            code = line.split("#")[0]
            if banned.search(code):
                offenders.append(f"{path.relative_to(PACKAGE)}:{i}: {line.strip()}")
            if re.search(r"\bnp\.load\(|\bnumpy\.load\(", code):
                np_loads += 1
                if "allow_pickle=False" not in code:
                    offenders.append(f"{path.relative_to(PACKAGE)}:{i}: np.load without allow_pickle=False")
    assert not offenders, "\n".join(offenders)
    assert np_loads >= 1  # the scan does see the DEM reader's np.load


# ------------------------------------------------------------------------ pickles that would run code
def _evil_npy(marker: pathlib.Path) -> bytes:
    """An .npy object array whose unpickling creates ``marker``."""

    class Touch:
        def __reduce__(self):
            return (pathlib.Path.touch, (marker,))

    buf = io.BytesIO()
    np.save(buf, np.array([Touch()], dtype=object), allow_pickle=True)
    return buf.getvalue()


def _npy(a) -> bytes:
    buf = io.BytesIO()
    np.save(buf, np.asarray(a))
    return buf.getvalue()


def test_the_payload_really_runs_when_unpickled(tmp_path):
    """The fixture is live: numpy with allow_pickle=True does create the marker."""
    marker = tmp_path / "ran"
    np.load(io.BytesIO(_evil_npy(marker)), allow_pickle=True)
    assert marker.exists()


@pytest.mark.parametrize("member", ["heights", "resolution", "origin", "extra"])
def test_dem_npz_with_a_code_running_pickle(tmp_path, member):
    marker = tmp_path / "ran"
    arrays = {"heights": _npy(np.zeros((4, 4))), "resolution": _npy(0.1), "origin": _npy([0.0, 0.0])}
    arrays[member] = _evil_npy(marker)
    path = tmp_path / "dem.npz"
    with zipfile.ZipFile(path, "w") as zf:
        for name, data in arrays.items():
            zf.writestr(f"{name}.npy", data)
    if member == "extra":  # a member the reader never opens: loads, and nothing ran
        assert load_dem(path).shape == (4, 4)
    else:
        with pytest.raises(FileFormatError):
            load_dem(path)
    assert not marker.exists()


def test_dataset_npz_with_a_code_running_pickle(tmp_path):
    marker = tmp_path / "ran"
    path = tmp_path / "ds.npz"
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("metadata.npy", _evil_npy(marker))
        zf.writestr("patch.npy", _evil_npy(marker))
    with pytest.raises(FileFormatError, match="object arrays are refused"):
        TransitionDataset.load(path)
    assert not marker.exists()


def test_model_weights_that_are_a_torch_pickle_are_refused_without_running(tmp_path):
    """A torch.save file (a pickle) in place of the safetensors weights, with the JSON's sha256
    updated to match, so only the format checks stand between it and the loader."""
    marker = tmp_path / "ran"

    class Touch:
        def __reduce__(self):
            return (pathlib.Path.touch, (marker,))

    files = save_model(TCBF(), tmp_path / "m")
    torch.save({"payload": Touch()}, files.weights)
    doc = json.loads(files.config.read_text())
    doc["weights_sha256"] = hashlib.sha256(files.weights.read_bytes()).hexdigest()
    files.config.write_text(json.dumps(doc))
    with pytest.raises(FileFormatError):
        load_model(files.config)
    assert not marker.exists()
    live = tmp_path / "payload.pt"  # the payload is live: unpickling it runs it
    live.write_bytes(files.weights.read_bytes())
    torch.load(live, weights_only=False)
    assert marker.exists()


# ------------------------------------------------------------------------ DEM fuzzing
def _fuzz(blob: bytes, path: pathlib.Path, load, check, *, n: int, seed: int) -> tuple[int, list[str]]:
    """Flip 1–3 random bytes (and truncate one case in ten) ``n`` times; count format errors
    and collect anything else raised."""
    rng = np.random.default_rng(seed)
    errors, leaks = 0, []
    for i in range(n):
        data = bytearray(blob)
        for pos in rng.integers(0, len(data), size=int(rng.integers(1, 4))):
            data[pos] ^= int(rng.integers(1, 256))
        if i % 10 == 0:
            data = data[: int(rng.integers(0, len(data)))]
        path.write_bytes(bytes(data))
        try:
            out = load(path)
        except FileFormatError:
            errors += 1
        except SafeFilterError as exc:  # e.g. TerrainError from a corrupted but readable resolution
            errors += 1
            assert "resolution" in str(exc) or "origin" in str(exc) or "heights" in str(exc), exc
        except Exception as exc:  # noqa: BLE001 - what the test is looking for
            leaks.append(f"{type(exc).__name__}: {str(exc)[:80]}")
        else:
            check(out)
    return errors, leaks




def test_fuzzed_dem_npz_gives_file_format_error_or_the_same_map(tmp_path):
    h = np.random.default_rng(0).uniform(0.0, 0.6, (30, 20))
    h[2, 3] = np.nan
    hm = HeightMap(h, 0.05, (1.0, 2.0))
    blob = save_dem(tmp_path / "dem.npz", hm).read_bytes()

    def same(out):  # a flip in a harmless byte (a timestamp, ...): the data must be intact
        np.testing.assert_array_equal(out.heights, hm.heights)
        assert out.resolution == hm.resolution and out.origin == hm.origin

    errors, leaks = _fuzz(blob, tmp_path / "fuzz.npz", load_dem, same, n=200, seed=1)
    assert not leaks, leaks  # rarer corruptions this seed does not hit: the two tests below
    assert errors > 150


def _npz(path: pathlib.Path, heights_npy: bytes) -> None:
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("heights.npy", heights_npy)
        zf.writestr("resolution.npy", _npy(0.1))


def test_dem_npz_with_a_broken_npy_header(tmp_path):
    header = b"{'descr': '<f8', 'fortran_order': False, 'shape': (3, 3), "  # never closed
    header += b" " * (64 - 10 - len(header) - 1) + b"\n"
    _npz(tmp_path / "hdr.npz", b"\x93NUMPY\x01\x00" + struct.pack("<H", len(header)) + header + np.zeros(9).tobytes())
    with pytest.raises(FileFormatError):
        load_dem(tmp_path / "hdr.npz")


def test_dem_npz_with_an_unsupported_zip_version(tmp_path):
    path = tmp_path / "ver.npz"
    _npz(path, _npy(np.zeros((3, 3))))
    blob = bytearray(path.read_bytes())
    central = blob.index(b"PK\x01\x02")  # first central directory entry
    blob[central + 6] = 0xA1  # "version needed to extract" = 16.1
    path.write_bytes(bytes(blob))
    with pytest.raises(FileFormatError):
        load_dem(path)


def _tifffile():
    """tifffile (the optional ``geo`` extra), or skip the GeoTIFF test that needs it (a module-level
    importorskip here would skip every test of the module, the pickle and npz ones too)."""
    return pytest.importorskip("tifffile")


def _tif(path: pathlib.Path, h: np.ndarray) -> bytes:
    _tifffile().imwrite(path, h.astype(np.float32), extratags=[(33550, "d", 3, (0.05, 0.05, 0.0), True)])
    return path.read_bytes()


def test_geotiff_claiming_huge_dimensions(tmp_path):
    blob = bytearray(_tif(tmp_path / "t.tif", np.zeros((4, 4))))
    with _tifffile().TiffFile(io.BytesIO(bytes(blob))) as tf:
        tags = tf.pages[0].tags
        offsets = [tags["ImageWidth"].valueoffset, tags["ImageLength"].valueoffset]
    for off in offsets:  # both LONG values stored in the tag entries
        blob[off:off + 4] = struct.pack("<I", 2**30)
    path = tmp_path / "huge.tif"
    path.write_bytes(bytes(blob))
    with pytest.raises(FileFormatError):
        load_dem(path)


def test_geotiff_with_a_tag_of_the_wrong_type(tmp_path):
    blob = bytearray(_tif(tmp_path / "t.tif", np.random.default_rng(0).uniform(0.0, 0.6, (30, 20))))
    blob[12:14] = struct.pack("<H", 5)  # the first tag (ImageWidth) becomes a RATIONAL
    path = tmp_path / "type.tif"
    path.write_bytes(bytes(blob))
    logging.getLogger("tifffile").setLevel(logging.CRITICAL)
    with pytest.raises(FileFormatError):
        load_dem(path, resolution=0.05)


def test_fuzzed_geotiff_gives_a_library_error_or_a_map(tmp_path):
    """TIFF has no checksum: a flipped pixel byte loads as another (finite or NaN) height, which
    no reader can detect; every other corruption must be a library error."""
    h = np.random.default_rng(0).uniform(0.0, 0.6, (30, 20))
    blob = _tif(tmp_path / "t.tif", h)
    shapes = []
    logging.getLogger("tifffile").setLevel(logging.CRITICAL)  # tifffile logs every bad tag

    def loaded(out):
        assert isinstance(out, HeightMap) and out.heights.ndim == 2 and not np.isinf(out.heights).any()
        shapes.append(out.shape)

    errors, leaks = _fuzz(blob, tmp_path / "fuzz.tif", lambda p: load_dem(p, resolution=0.05), loaded,
                          n=150, seed=2)
    assert not leaks, leaks
    assert errors > 10 and shapes  # both outcomes occur
