#!/bin/bash
# Session 13: the shipped recipe retrained with seed 2 on the shipped split (models/train_wd5_seed2.sh) through gate.sh: records
# s13_wd5seed2_{more,rocks,natural} and s13_natural_more_wd5seed2 (the shipped model's, seed 0: s9_wd5_* and
# s12_natural_more_noguard, both without a guard, as here). Resumable.
set -euo pipefail
exec bash benchmarks/results/tcbf_v2/closed_loop/gate.sh benchmarks/results/tcbf_v2/models/tcbf_v2_wd5_seed2.json s13 wd5seed2
