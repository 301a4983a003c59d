"""The benchmark's results file: one JSON record per episode, one line each (JSON Lines).

:func:`append_record` writes a record as soon as its episode finishes (flushed
and synced), so an interrupted run loses nothing it finished;
:func:`load_records` reads them back, skipping a truncated last line. What a
record holds: :mod:`safefilter.eval.runner`; an episode that raised has a record
too, with the event :data:`ERROR_EVENT`. A key can appear more than once (an
errored episode re-run on resume): the last record of a key is the one that counts.
"""

from __future__ import annotations

import json
import logging
import os
from pathlib import Path
from typing import Any

from safefilter.errors import FileFormatError

__all__ = ["TIMING_KEYS", "ERROR_EVENT", "load_records", "append_record", "deterministic_view"]

logger = logging.getLogger(__name__)

TIMING_KEYS: tuple[str, ...] = ("wall_s", "step_ms")
"""Record keys holding wall-clock times: the only ones that differ between reruns of a spec."""

ERROR_EVENT = "error"
"""The ``event`` of the record of an episode that raised (:func:`safefilter.eval.runner.error_record`):
counted in the tables' episodes and as a failure, re-run when a benchmark resumes."""


def deterministic_view(record: dict[str, Any]) -> dict[str, Any]:
    """The record without its wall-time fields (:data:`TIMING_KEYS`): equal across reruns of a spec."""
    return {k: v for k, v in record.items() if k not in TIMING_KEYS}


def load_records(path: str | os.PathLike) -> list[dict[str, Any]]:
    """Records of a JSON Lines results file ([] if it does not exist).

    A truncated last line (a run killed while writing) is skipped with a warning;
    any other malformed line raises :class:`FileFormatError`.
    """
    p = Path(path)
    if not p.exists():
        return []
    if not p.is_file():
        raise FileFormatError(f"results file {p} is not a file")
    lines = p.read_text(encoding="utf-8").splitlines()
    out = []
    for i, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
            if not isinstance(rec, dict) or "key" not in rec:
                raise ValueError("not an episode record (a JSON object with a 'key')")
        except ValueError as exc:
            if i == len(lines) - 1:
                logger.warning("%s: ignoring a malformed last line (interrupted write?): %s", p, exc)
                continue
            raise FileFormatError(f"{p}, line {i + 1}: {exc}") from None
        out.append(rec)
    return out


def append_record(path: str | os.PathLike, record: dict[str, Any]) -> None:
    """Append one record as a JSON line and flush it to disk."""
    p = Path(path)
    needs_newline = p.exists() and p.stat().st_size > 0 and not p.read_bytes().endswith(b"\n")
    with p.open("a", encoding="utf-8") as f:
        if needs_newline:  # a truncated last line stays on its own line
            f.write("\n")
        f.write(json.dumps(record, separators=(",", ":"), allow_nan=False) + "\n")
        f.flush()
        os.fsync(f.fileno())
