"""Where a dataset's samples come from, and joining datasets of different sources for training.

Sources (:data:`SOURCES`, by ``metadata.creation["source"]``)
-----------------------------------------------------------
=================  ================================  ====================================================
source             made by                           labels
=================  ================================  ====================================================
``sim``            ``safefilter collect``            the logged drive's (v1): the command that was held
                                                     led to an event within the look-ahead
``sim_branches``   ``collect --branches`` logs       counterfactual (v2): each command held from a
                                                     branched state (:mod:`safefilter.data.branches`)
``robot_log``      ``safefilter import-bag``         the logged drive's (v1) — a real bag has one drive
                                                     and no branches (:mod:`safefilter.bags.samples`)
=================  ================================  ====================================================

:func:`join_sources` joins them for ``safefilter train``: like
:func:`~safefilter.data.dataset.concat` (same patch, timing and criteria
required; drive ids offset), and when a robot log is among the parts it also
accepts different difficulty names (the union; codes remapped) and different
``patch_extra`` (kept per part under ``"parts"``: a real map is described
differently from the simulator's). Without a robot log it is exactly ``concat``.
It returns the source of every sample, for per-source metrics.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from safefilter.data.dataset import DatasetMetadata, TransitionDataset, concat
from safefilter.errors import InputError

__all__ = ["SOURCES", "source_of", "join_sources"]

SOURCES: dict[str, str | None] = {"sim": None, "sim_branches": "branch log", "robot_log": "robot log"}
"""Source name → its ``metadata.creation["source"]`` (None: no such entry, a plain collection)."""


def source_of(dataset: TransitionDataset) -> str:
    """The source name (:data:`SOURCES`) of a dataset."""
    tag = dataset.metadata.creation.get("source")
    for name, value in SOURCES.items():
        if value is not None and tag == value:
            return name
    return "sim"


def _harmonized(parts: Sequence[TransitionDataset]) -> list[TransitionDataset]:
    names: list[str] = []
    for ds in parts:
        names += [n for n in ds.metadata.difficulty_names if n not in names]
    extras = [ds.metadata.patch_extra for ds in parts]
    extra = extras[0] if all(e == extras[0] for e in extras) else {"parts": extras}
    out = []
    for ds in parts:
        m: DatasetMetadata = ds.metadata
        lut = np.array([names.index(n) for n in m.difficulty_names], dtype=np.int8)
        arrays = ds.arrays()
        arrays["difficulty"] = lut[np.asarray(ds.difficulty, dtype=np.int64)]
        out.append(TransitionDataset(**arrays, metadata=replace(m, difficulty_names=tuple(names), patch_extra=extra)))
    return out


def join_sources(parts: Sequence[TransitionDataset]) -> tuple[TransitionDataset, np.ndarray]:
    """One dataset of ``parts`` and the source name of each of its samples (module docstring).

    Raises
    ------
    InputError
        No part, or parts that differ in patch shape, resolution, control period or criteria
        (and, without a robot log among them, in difficulty names or patch_extra: as ``concat``).
    """
    parts = list(parts)
    if not parts:
        raise InputError("join_sources needs at least one dataset")
    names = [source_of(ds) for ds in parts]
    per_sample = np.concatenate([np.full(len(ds), n) for ds, n in zip(parts, names)])
    if len(parts) == 1:
        return parts[0], per_sample
    if "robot_log" not in names:
        return concat(parts), per_sample
    return concat(_harmonized(parts)), per_sample
