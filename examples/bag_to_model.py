"""From a ROS bag on disk to a trained T-CBF model and a replay plot.

A real robot's bags hold an elevation map (grid_map), odometry, the IMU and the
commands sent. Having none at hand, this script first makes two: it drives two
short scripted runs in the simulator and writes them the way a robot would log
them (one ROS 1 ``.bag``, one ROS 2 bag folder). Then, as you would with your own:

1. import each bag into a T-CBF dataset (``safefilter import-bag``);
2. train T-CBF on the imported runs mixed with a few simulated drives
   (``safefilter train``; the metrics have scores per source);
3. replay the filter with the new model over a recorded run
   (``safefilter replay``): where it would have intervened, and a plot.

The settings are tiny (a few drives, two epochs): it shows the pipeline, not a
model worth using. Run::

    python examples/bag_to_model.py --out out/bag_to_model
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import torch

from safefilter.bags import ImportConfig, ReplayConfig, import_bag, replay_bag, write_bag
from safefilter.bags.sim import record_drive
from safefilter.barriers.tcbf.barrier import TCBFBarrier
from safefilter.cli import main as safefilter
from safefilter.data.collect import CollectConfig, collect, plan_drives
from safefilter.filter import SafetyFilter
from safefilter.sim.localmap import LocalMapConfig

U_MIN, U_MAX = (-0.8, -1.5), (1.0, 1.5)
TINY_MODEL = (
    '{"conv_channels": [4, 8], "conv_kernels": [2, 3], "conv_strides": [2, 4], "feature_dim": 16, "head_hidden": [16]}'
)


def main(argv: list[str] | None = None) -> dict[str, Any]:
    """Run the pipeline; returns the files written, the import reports, the metrics and the replay."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=Path("out/bag_to_model"), help="output folder")
    p.add_argument("--steps", type=int, default=30, help="control steps per drive (default 30)")
    p.add_argument("--epochs", type=int, default=2, help="training epochs (default 2)")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    config = CollectConfig(
        difficulties=("medium", "high"),
        testbeds_per_difficulty=2,
        max_steps=args.steps,
        hazard_share=1.0,
        local_map=LocalMapConfig(size=2.0, resolution=0.008),
    )

    # 0. two "robot" runs, logged as bags (skip this with bags of your own)
    bags = []
    for spec, name, ros in zip(plan_drives(2, seed=7, config=config), ("run_a.bag", "run_b"), ("ros1", "ros2")):
        bag = out / name
        if not bag.exists():
            write_bag(bag, record_drive(spec, config), ros=ros)
        bags.append(bag)

    # 1. import: a bag → a dataset in the simulator's schema, and a report of what was dropped
    datasets, reports = [], []
    for bag in bags:
        result = import_bag(bag, ImportConfig())
        print(result.report.summary())
        datasets.append(result.dataset.save(out / f"{bag.stem}.npz"))
        reports.append(result.report)

    # ... and a few simulated drives to mix in
    sim = collect(4, seed=1, config=config, progress=False).dataset.save(out / "sim.npz")

    # 2. train on both (the CLI: `safefilter train --data sim.npz run_a.npz run_b.npz --out ...`)
    model_dir = out / "model"
    code = safefilter(
        ["train", "--data", str(sim), *map(str, datasets), "--out", str(model_dir), "--epochs", str(args.epochs)]
        + ["--batch-size", "32", "--model-config", TINY_MODEL, "--holdout", "0.3", "--balance", "global"]
        + ["--no-progress"]
    )
    if code != 0:
        raise SystemExit(code)
    model = model_dir / "tcbf.json"
    metrics = json.loads((model_dir / "tcbf.metrics.json").read_text())["metrics"]

    # 3. replay the new model's filter over the first recorded run (the CLI: `safefilter replay run_a.bag --model ...`)
    flt = SafetyFilter([TCBFBarrier.from_file(model)], U_MIN, U_MAX, on_infeasible="brake")
    replay = replay_bag(bags[0], flt, ReplayConfig())
    csv_path = replay.save_csv(out / "replay.csv")
    png = replay.plot(out / "replay.png", title=f"{bags[0].name}: the tiny model's filter over the recorded run")
    s = replay.summary()
    print(
        f"replay of {bags[0].name}: {s['steps']} steps, the filter would have changed {s['interventions']} "
        f"commands; wrote {csv_path} and {png}"
    )
    return {
        "bags": bags,
        "datasets": datasets,
        "reports": reports,
        "model": model,
        "metrics": metrics,
        "replay": replay,
        "plot": png,
    }


if __name__ == "__main__":
    main()
