#!/bin/bash
# Session 13: the shipped model's recipe (as train_wd5_seed1.sh) with training seed 1 on the shipped model's own
# split (--split-seed 0: the same held-out and selection testbeds as tcbf_default, so its held-out scores compare
# with the model card's directly). Output in runs/wd5_seed1s0 (kept as benchmarks/results/tcbf_v2/models/
# tcbf_v2_wd5_seed1s0.*). Run from the repository root.
set -euo pipefail
. .venv/bin/activate
mkdir -p runs/nat5
for i in 0 1 2 3 4; do ln -sf "$PWD/datasets/tcbf_v2/train_natural/chunk_00000$i.npz" runs/nat5/; done
safefilter train --data datasets/tcbf_v2/train_rocks runs/nat5 \
    --out runs/wd5_seed1s0 --name tcbf_v2_wd5_seed1s0 --epochs 16 --seed 1 --split-seed 0 --lr 1e-3 --weight-decay 1e-5 \
    --c 1.5,1,2 --eps 0.1,0.1,0.05 --val-fraction 0.15 --select val_balanced --balance none --rank-weight 1 \
    --next-weight 1 --calibrate-false-safe 0.05 --baseline-model safefilter/models/tcbf_default.json --threads 1 \
    --model-config '{"conv_channels": [8, 16, 16, 16], "feature_dim": 32, "head_hidden": [32]}'
