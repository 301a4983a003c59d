"""Collect a few scripted drives in the MuJoCo world and train T-CBF on them for a few epochs.

A miniature of the shipped model's recipe (safefilter/models/MODEL_CARD.md), small enough to
finish in well under a minute on one core: the numbers it prints come from a few hundred
samples and say nothing about the shipped model.

Run ``python examples/train_tcbf.py [--out DIR]``.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import torch

from safefilter.barriers.tcbf import TCBFBarrier, TrainConfig, save_model, train_tcbf
from safefilter.data import balance, split_by_testbed
from safefilter.data.collect import CollectConfig, collect


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=None, help="where to save the model (default: a temp folder)")
    args = parser.parse_args()
    torch.set_num_threads(1)

    config = CollectConfig(difficulties=("medium", "high"), testbeds_per_difficulty=2, max_steps=40, hazard_share=1.0)
    result = collect(8, seed=0, config=config, workers=1)
    ds = result.dataset
    print(f"collected {len(ds)} samples ({ds.n_unsafe} unsafe) from {len(result.drives)} drives "
          f"in {result.seconds:.1f} s")

    train, held_out = split_by_testbed(balance(ds, seed=0), 0.25, seed=0, stratify=False)
    fit = train_tcbf(train, held_out, TrainConfig(epochs=4, lr=3e-3, batch_size=32, seed=0, num_threads=1))
    m = fit.metrics
    print(f"held out ({m.n} samples on unseen testbeds): accuracy {m.accuracy:.2f}, "
          f"false-safe rate {m.false_safe_rate:.2f}, CBF condition {m.cbf_satisfied:.2f}")

    out = args.out or Path(tempfile.mkdtemp(prefix="tcbf_example_"))
    files = save_model(fit.model, out / "tcbf_example", metrics=m, provenance={"example": "examples/train_tcbf.py"})
    barrier = TCBFBarrier.from_file(files.config)
    print(f"saved {files.weights}; as a barrier: {barrier!r}")


if __name__ == "__main__":
    main()
