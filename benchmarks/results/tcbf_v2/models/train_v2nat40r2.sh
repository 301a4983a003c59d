#!/bin/bash
# Session 12 candidate `tcbf_v2_nat40r2`: tcbf_v2_nat40's recipe (the shipped model's, on every rock chunk and
# all 40 natural chunks) with the medium and high rock samples counted twice per epoch (--repeat
# medium=2,high=2): tcbf_v2_nat40 lost medium rock beds in the shipping gate while winning on natural ones.
# (Giving the rock folder twice instead ran out of the machine's 24 GiB while building the patches.)
# Run from the repository root; output in runs/v2nat40r2 (kept as benchmarks/results/tcbf_v2/models/
# tcbf_v2_nat40r2.*).
set -euo pipefail
. .venv/bin/activate
safefilter train --data datasets/tcbf_v2/train_rocks datasets/tcbf_v2/train_natural \
    --out runs/v2nat40r2 --name tcbf_v2_nat40r2 --epochs 16 --seed 0 --lr 1e-3 --weight-decay 1e-5 --c 1.5,1,2 \
    --eps 0.1,0.1,0.05 --val-fraction 0.15 --select val_balanced --balance none --rank-weight 1 --next-weight 1 \
    --repeat medium=2,high=2 \
    --calibrate-false-safe 0.05 --baseline-model safefilter/models/tcbf_default.json --threads 1 \
    --model-config '{"conv_channels": [8, 16, 16, 16], "feature_dim": 32, "head_hidden": [32]}'
