#!/bin/bash
# Session 13: the three-seed ensemble tcbf_v2_ens3 (models/make_ens3.sh: the shipped model, tcbf_v2_wd5_seed1s0 and _seed2,
# one split) through gate.sh: records s13_ens3_{more,rocks,natural} and s13_natural_more_ens3 (the members'
# records: s9_wd5_* / s12_natural_more_noguard and s13_wd5seed2_* / s13_natural_more_wd5seed2). Resumable.
set -euo pipefail
exec bash benchmarks/results/tcbf_v2/closed_loop/gate.sh benchmarks/results/tcbf_v2/models/tcbf_v2_ens3.json s13 ens3
