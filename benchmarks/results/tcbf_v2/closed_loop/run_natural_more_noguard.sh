#!/bin/bash
# Session 12: the shipped weights without the input guard (tcbf_v2_wd5.json: the same weights, no guard file
# beside it) on the 18 natural testbeds of run_natural_more.sh, whose s11_natural_more ran the shipped model
# with its guard (10/18) while the candidates (tcbf_v2_nat*, no guard file) ran without: this separates the
# guard's share from the weights'. Records s12_natural_more_noguard. Resumable.
set -euo pipefail
. .venv/bin/activate
out=${OUT:-benchmarks/results/tcbf_v2/closed_loop}
safefilter evaluate --split train --testbed-offset 102 --testbeds 6 --difficulties hills,side_slope,ridges \
  --planners tcbf --tcbf-model benchmarks/results/tcbf_v2/models/tcbf_v2_wd5.json \
  --out "$out/s12_natural_more_noguard" --no-plots --no-progress --workers ${WORKERS:-1}
