#!/bin/bash
# Session 11: the candidate tcbf_v2_nat (train_v2nat.sh) through gate.sh: records s11_v2nat_{more,rocks,natural} and s11_natural_more_v2nat
# (the shipped model's records on the same testbeds: s9_wd5_* and s11_natural_more). Resumable.
set -euo pipefail
exec bash benchmarks/results/tcbf_v2/closed_loop/gate.sh benchmarks/results/tcbf_v2/models/tcbf_v2_nat.json s11 v2nat
