#!/bin/bash
# Session 12 candidate `tcbf_v2_nat40r2`: the shipped model's recipe (tcbf_default = tcbf_v2_wd5, weight
# decay 1e-5) on more natural-terrain branch logs: every rock chunk and all 40 natural chunks (480 drives
# against the shipped model's 60), collected after the Table I v2 natural set showed the barrier
# calling driving at speed unsafe on slopes. Run from the repository root; output in runs/v2nat40r2
# (kept as benchmarks/results/tcbf_v2/models/tcbf_v2_nat40r2.*).
# The rock folder is given twice (every rock sample counts twice: tcbf_v2_nat40 lost medium rock beds
# in the shipping gate while winning on natural ones) and 10 epochs of the 1.65x larger set stand for
# about the optimizer steps of tcbf_v2_nat40's 16. Held-out figures then count each rock sample twice.
set -euo pipefail
. .venv/bin/activate
safefilter train --data datasets/tcbf_v2/train_rocks datasets/tcbf_v2/train_rocks datasets/tcbf_v2/train_natural \
    --out runs/v2nat40r2 --name tcbf_v2_nat40r2 --epochs 10 --seed 0 --lr 1e-3 --weight-decay 1e-5 --c 1.5,1,2 \
    --eps 0.1,0.1,0.05 --val-fraction 0.15 --select val_balanced --balance none --rank-weight 1 --next-weight 1 \
    --calibrate-false-safe 0.05 --baseline-model safefilter/models/tcbf_default.json --threads 1 \
    --model-config '{"conv_channels": [8, 16, 16, 16], "feature_dim": 32, "head_hidden": [32]}'
