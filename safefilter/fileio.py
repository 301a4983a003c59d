"""Small file helpers shared by the model and dataset files: atomic writes, a pickle-free ``.npz`` reader."""

from __future__ import annotations

import io
import json
import math
import os
import struct
import tempfile
import zipfile
import zlib
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from safefilter.errors import FileFormatError

__all__ = ["write_atomic", "open_atomic", "check_format", "read_npz", "parse_npy", "NPZ_READ_ERRORS"]


@contextmanager
def open_atomic(path: Path) -> Iterator[BinaryIO]:
    """A binary file that replaces ``path`` when the ``with`` block ends without an error.

    It is a temporary file in the same folder, renamed over ``path`` at the end
    (removed on an error), so a reader never sees a half-written file.
    """
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            yield fh
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through :func:`open_atomic`: a reader never sees a half-written file."""
    with open_atomic(path) as fh:
        fh.write(data)


def read_json(path: Path, what: str) -> Any:
    """The JSON document at ``path`` (plain JSON: nothing is executed), or a :class:`FileFormatError`
    naming ``what`` the file is meant to be when it is missing or not JSON."""
    try:
        return json.loads(Path(path).read_bytes().decode("utf-8"))
    except FileNotFoundError as exc:
        raise FileFormatError(f"{what} {path} does not exist") from exc
    except (OSError, UnicodeError, ValueError) as exc:
        raise FileFormatError(f"{what} {path} cannot be read as JSON: {exc}") from exc


def check_format(doc: dict, tag: str, version: int, *, where: str, kind: str) -> None:
    """Check a file description's ``format`` tag and ``schema_version``, else :class:`FileFormatError`.

    ``where`` names the file in the messages (``"model file x.json"``), ``kind``
    what it should be (``"T-CBF model file"``).
    """
    if doc.get("format") != tag:
        raise FileFormatError(f"{where}: not a {kind} (format {doc.get('format')!r}, expected {tag!r})")
    found = doc.get("schema_version")
    if found != version or isinstance(found, bool):
        newer = isinstance(found, int) and not isinstance(found, bool) and found > version
        hint = " (written by a newer safefilter; upgrade)" if newer else ""
        raise FileFormatError(f"{where}: schema version {found!r} is not supported (expected {version}){hint}")


NPZ_READ_ERRORS: tuple[type[BaseException], ...] = (
    zipfile.BadZipFile,
    zipfile.LargeZipFile,
    zlib.error,
    EOFError,
    OSError,
    ValueError,
    KeyError,
    IndexError,
    struct.error,
    OverflowError,
    NotImplementedError,  # unsupported compression method (corrupted header)
    RuntimeError,  # "encrypted" flag set (corrupted header)
    UnicodeError,
    TypeError,
)
"""What :func:`read_npz` may raise on a truncated or corrupted file, besides :class:`FileFormatError`."""


def read_npz(path: Path, what: str = "file") -> dict[str, np.ndarray]:
    """Every ``.npy`` member of an ``.npz``, read fully (so every CRC is checked), without pickle.

    ``what`` names the file in the messages (``"dataset file"``).
    """
    out: dict[str, np.ndarray] = {}
    with zipfile.ZipFile(path) as zf:
        for info in zf.infolist():
            if not info.filename.endswith(".npy"):
                raise FileFormatError(f"{what} {path}: unexpected member {info.filename!r}")
            name = info.filename[: -len(".npy")]
            if name in out:
                raise FileFormatError(f"{what} {path}: duplicate member {info.filename!r}")
            try:
                out[name] = parse_npy(zf.read(info), info.filename)
            except FileFormatError as exc:
                raise FileFormatError(f"{what} {path}: {exc}") from exc
    return out


def parse_npy(data: bytes, member: str) -> np.ndarray:
    """Parse one ``.npy`` blob; refuses object dtypes and a size that does not match the header."""
    buf = io.BytesIO(data)
    version = np.lib.format.read_magic(buf)
    if version == (1, 0):
        shape, fortran, dtype = np.lib.format.read_array_header_1_0(buf)
    elif version == (2, 0):
        shape, fortran, dtype = np.lib.format.read_array_header_2_0(buf)
    else:
        raise FileFormatError(f"member {member}: unsupported .npy version {version}")
    if dtype.hasobject:
        raise FileFormatError(f"member {member}: object arrays are refused (no pickle)")
    count = math.prod(shape)
    offset = buf.tell()
    if len(data) - offset != count * dtype.itemsize:
        raise FileFormatError(
            f"member {member}: header says {count * dtype.itemsize} data bytes, found {len(data) - offset}"
        )
    arr = np.frombuffer(data, dtype=dtype, count=count, offset=offset)
    return arr.reshape(shape[::-1]).T if fortran else arr.reshape(shape)
