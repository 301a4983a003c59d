#!/bin/bash
# Session 13: the two-seed ensemble tcbf_v2_ens2 (models/make_ens2.sh: the shipped model and tcbf_v2_wd5_seed2,
# one split) through gate.sh: records s13_ens2_{more,rocks,natural} and s13_natural_more_ens2 (the members'
# records: s9_wd5_* / s12_natural_more_noguard and s13_wd5seed2_* / s13_natural_more_wd5seed2). Resumable.
set -euo pipefail
exec bash benchmarks/results/tcbf_v2/closed_loop/gate.sh benchmarks/results/tcbf_v2/models/tcbf_v2_ens2.json s13 ens2
