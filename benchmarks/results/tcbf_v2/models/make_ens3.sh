#!/bin/bash
# Session 13: the three-seed ensemble tcbf_v2_ens3 of the shipped model (seed 0), tcbf_v2_wd5_seed1s0 and
# tcbf_v2_wd5_seed2 (seeds 1 and 2 on the shipped split), calibrated to false-safe <= 0.05 on their selection
# testbeds, scored on their held-out ones. Writes benchmarks/results/tcbf_v2/models/tcbf_v2_ens3.*.
set -euo pipefail
. .venv/bin/activate
mkdir -p runs/nat5
for i in 0 1 2 3 4; do ln -sf "$PWD/datasets/tcbf_v2/train_natural/chunk_00000$i.npz" runs/nat5/; done
m=benchmarks/results/tcbf_v2/models
safefilter ensemble $m/tcbf_v2_wd5.json $m/tcbf_v2_wd5_seed1s0.json $m/tcbf_v2_wd5_seed2.json \
    --data datasets/tcbf_v2/train_rocks runs/nat5 --out $m/tcbf_v2_ens3.json --calibrate-false-safe 0.05 \
    --baseline-model safefilter/models/tcbf_default.json
