#!/bin/bash
# Session 13: the shipped model's own recipe (tcbf_default = tcbf_v2_wd5: its provenance's command) with
# training seed 1 instead of 0, on the data it was trained on (every rock chunk and natural chunks 0-4, the
# 60 natural drives that existed then): how much the closed-loop gate moves with the seed alone, to judge
# the 28/34 vs 26/34 of the session-12 candidates. Output in runs/wd5_seed1
# (kept as benchmarks/results/tcbf_v2/models/tcbf_v2_wd5_seed1.*). Run from the repository root.
set -euo pipefail
. .venv/bin/activate
mkdir -p runs/nat5
for i in 0 1 2 3 4; do ln -sf "$PWD/datasets/tcbf_v2/train_natural/chunk_00000$i.npz" runs/nat5/; done
safefilter train --data datasets/tcbf_v2/train_rocks runs/nat5 \
    --out runs/wd5_seed1 --name tcbf_v2_wd5_seed1 --epochs 16 --seed 1 --lr 1e-3 --weight-decay 1e-5 --c 1.5,1,2 \
    --eps 0.1,0.1,0.05 --val-fraction 0.15 --select val_balanced --balance none --rank-weight 1 --next-weight 1 \
    --calibrate-false-safe 0.05 --baseline-model safefilter/models/tcbf_default.json --threads 1 \
    --model-config '{"conv_channels": [8, 16, 16, 16], "feature_dim": 32, "head_hidden": [32]}'
