#!/bin/bash
# Session 12: the candidate tcbf_v2_nat40r2 (train_v2nat40r2.sh: nat40 with medium/high rocks counted twice) through gate.sh: records s12_v2nat40r2_{more,rocks,natural} and s12_natural_more_v2nat40r2
# (the shipped model's records on the same testbeds: s9_wd5_* and s11_natural_more). Resumable.
set -euo pipefail
exec bash benchmarks/results/tcbf_v2/closed_loop/gate.sh benchmarks/results/tcbf_v2/models/tcbf_v2_nat40r2.json s12 v2nat40r2
