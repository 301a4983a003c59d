"""The synchronized run → T-CBF samples in the simulator's schema (the arrays of :class:`~safefilter.data.TransitionDataset`).

Exactly what :func:`safefilter.data.collect.run_drive` does with a simulator drive,
per segment of the run (:mod:`safefilter.bags.sync`):

* labels by :func:`~safefilter.data.labels.label_drive` — the same criteria and
  look-ahead: roll, pitch, tilt from the attitude (IMU or pose), immobilized from
  the pose and the command in effect;
* a sample (t, t+1) for each pair of consecutive instants whose labels are both certain;
* ``patch_t``: the map of instant t at the pose of t, relative to z_t;
  ``patch_next``: the **same map of instant t** at the pose of t+1, relative to z_{t+1}
  (what the filter evaluates at t); NaN where the map is unknown.

What a real log can give (and what it cannot)
---------------------------------------------
A bag holds one drive, the one that happened: no counterfactual branches
(:mod:`safefilter.data.branches`), so its labels are the **logged-drive
(v1-style) labels** — "the command that was held led to an event within the
look-ahead" — not "this command, held from this state, would have". Every
sample is its own state (no command-ranking pairs). The dataset says so in
``metadata.creation["labels"]``, and ``safefilter train`` scores it as its own
source.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import replace

import numpy as np
from tqdm.auto import tqdm

from safefilter.bags.read import BagContents, iter_maps
from safefilter.bags.report import Segment
from safefilter.bags.sync import SyncedRun
from safefilter.data.labels import LabelConfig, label_drive
from safefilter.terrain.patches import PatchSpec, extract_patches

__all__ = ["LOGGED_DRIVE_LABELS", "label_segments", "build_samples"]

LOGGED_DRIVE_LABELS = (
    "logged drive (v1): the one recorded drive labelled by the collection's criteria and look-ahead; "
    "no counterfactual branches, no command-ranking pairs"
)
"""``metadata.creation["labels"]`` of an imported dataset."""


def label_segments(run: SyncedRun, labels: LabelConfig) -> tuple[list[dict[str, np.ndarray]], list[Segment]]:
    """Per segment: its instants, labels and kept sample positions; and the report's :class:`Segment` s."""
    out, segs = [], []
    for s, idx in enumerate(run.segments()):
        times = (run.times_ns[idx] - run.times_ns[idx[0]]) / 1e9
        lab = label_drive(times, run.states[idx], run.u_effect[idx], labels)
        keep = np.flatnonzero(lab.certain[:-1] & lab.certain[1:]) if idx.size > 1 else np.zeros(0, dtype=np.int64)
        out.append({"idx": idx, "keep": keep, "unsafe": lab.unsafe, "reason": lab.reason})
        segs.append(
            Segment(
                drive_id=s,
                start_s=float(run.time_s[idx[0]]),
                end_s=float(run.time_s[idx[-1]]),
                instants=int(idx.size),
                samples=int(keep.size),
                uncertain=int((~lab.certain).sum()),
                unsafe=int(lab.unsafe[keep].sum()),
            )
        )
    return out, segs


def build_samples(
    contents: BagContents,
    run: SyncedRun,
    *,
    patch: PatchSpec,
    labels: LabelConfig,
    testbed_id: int,
    difficulty: int,
    drive_id_offset: int = 0,
    progress: bool = False,
) -> tuple[dict[str, np.ndarray], list[Segment]]:
    """The schema's arrays of a synchronized run (module docstring) and its segments (drive ids offset too)."""
    parts, segs = label_segments(run, labels)
    g_list, p_list, seg_list = [], [], []
    unsafe_t, unsafe_n, reason_t = [], [], []
    for s, part in enumerate(parts):
        keep = part["keep"]
        g_list.append(part["idx"][keep])
        p_list.append(keep)
        seg_list.append(np.full(keep.size, s, dtype=np.int64))
        unsafe_t.append(part["unsafe"][keep])
        unsafe_n.append(part["unsafe"][keep + 1])
        reason_t.append(part["reason"][keep])
    cat = lambda xs, dt: np.concatenate(xs).astype(dt) if xs else np.zeros(0, dtype=dt)  # noqa: E731
    g = cat(g_list, np.int64)  # instant t of each sample (t + 1 is g + 1: segments are consecutive)
    n = g.size
    rows, cols = patch.shape
    patch_t = np.full((n, rows, cols), np.nan, dtype=np.float32)
    patch_next = np.full((n, rows, cols), np.nan, dtype=np.float32)
    by_map: dict[int, list[int]] = defaultdict(list)
    for i, k in enumerate(g.tolist()):
        by_map[int(run.map_ordinal[k])].append(i)
    S = run.states
    bar = tqdm(total=len(by_map), desc="patches", unit="map", disable=not progress)
    try:
        for ordinal, hm in iter_maps(contents, set(by_map)):
            sel = np.array(by_map[ordinal], dtype=np.int64)
            k = g[sel]
            patch_t[sel] = extract_patches(hm, S[k][:, [0, 1, 5]], patch, z_ref=S[k, 2], nan_unknown=True).heights
            k1 = k + 1
            patch_next[sel] = extract_patches(hm, S[k1][:, [0, 1, 5]], patch, z_ref=S[k1, 2], nan_unknown=True).heights
            bar.update(1)
    finally:
        bar.close()
    arrays = {
        "patch_t": patch_t,
        "u_t": run.u_effect[g].astype(np.float32),
        "patch_next": patch_next,
        "u_next": run.u_effect[g + 1].astype(np.float32),
        "state_t": S[g],
        "state_next": S[g + 1],
        "label_unsafe": cat(unsafe_t, bool),
        "next_unsafe": cat(unsafe_n, bool),
        "unsafe_reason": cat(reason_t, np.uint8),
        "testbed_id": np.full(n, int(testbed_id), dtype=np.int64),
        "drive_id": cat(seg_list, np.int64) + int(drive_id_offset),
        "step": cat(p_list, np.int64),
        "difficulty": np.full(n, int(difficulty), dtype=np.int8),
    }
    segs = [replace(sg, drive_id=sg.drive_id + int(drive_id_offset)) for sg in segs]
    return arrays, segs
