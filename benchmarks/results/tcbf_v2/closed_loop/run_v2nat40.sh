#!/bin/bash
# Session 12: the candidate tcbf_v2_nat40 (train_v2nat40.sh, all 40 natural chunks) through gate.sh: records s12_v2nat40_{more,rocks,natural} and s12_natural_more_v2nat40
# (the shipped model's records on the same testbeds: s9_wd5_* and s11_natural_more). Resumable.
set -euo pipefail
exec bash benchmarks/results/tcbf_v2/closed_loop/gate.sh benchmarks/results/tcbf_v2/models/tcbf_v2_nat40.json s12 v2nat40
