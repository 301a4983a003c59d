"""Synthetic T-CBF training data shared by the trainer's and the train command's tests."""

from __future__ import annotations

import numpy as np

from safefilter.data.dataset import REASON_FLAGS, DatasetMetadata, TransitionDataset


def synthetic(n_testbeds: int = 10, per_testbed: int = 24, *, seed: int = 0, rows: int = 100, cols: int = 40):
    """Flat patches driven forward are safe; a 0.3 m drop in the front half driven forward is unsafe.

    Heights have a few millimetres of noise, a random overall offset and ~3 % unknown cells; the
    cliff's position varies within the front half. Safe samples are followed by safe ones.
    """
    rng = np.random.default_rng(seed)
    n = n_testbeds * per_testbed
    unsafe = np.tile(np.arange(per_testbed) % 2 == 1, n_testbeds)

    def patches() -> np.ndarray:
        p = rng.normal(0.0, 0.004, (n, rows, cols)) + rng.uniform(-0.02, 0.02, (n, 1, 1))
        for i in np.flatnonzero(unsafe):
            edge = int(rng.integers(rows // 2, rows - rows // 10))
            p[i, edge:, :] -= 0.3
        p[rng.random(p.shape) < 0.03] = np.nan
        return p.astype(np.float32)

    def commands() -> np.ndarray:
        return np.stack([rng.uniform(0.3, 1.0, n), rng.uniform(-0.5, 0.5, n)], axis=1).astype(np.float32)

    testbed = np.repeat(np.arange(n_testbeds), per_testbed)
    return TransitionDataset(
        patch_t=patches(),
        u_t=commands(),
        patch_next=patches(),
        u_next=commands(),
        state_t=np.zeros((n, 6)),
        state_next=np.zeros((n, 6)),
        label_unsafe=unsafe,
        next_unsafe=unsafe,
        unsafe_reason=np.where(unsafe, REASON_FLAGS["pitch"], 0).astype(np.uint8),
        testbed_id=testbed,
        drive_id=testbed,
        step=np.tile(np.arange(per_testbed), n_testbeds),
        difficulty=(testbed % 3).astype(np.int8),
        metadata=DatasetMetadata(patch_shape=(rows, cols), seeds={"synthetic": seed}),
    )
