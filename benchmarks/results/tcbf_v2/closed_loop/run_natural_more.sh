#!/bin/bash
# Session 11: after the Table I v2 natural-terrain set (tcbf 21/30 against tal 28/30, the filter holding
# the robot at a crawl on side slopes), the same comparison on 18 more *training-split* natural testbeds
# (seeds 102-107 of hills, side_slope, ridges; collections drove on 0-23, the shipping gate on 100-101):
# planners tal and tcbf with the shipped models. A baseline for choosing the next model or condition
# without touching the eval testbeds. Resumable; run from the repository root.
set -euo pipefail
. .venv/bin/activate
out=${OUT:-benchmarks/results/tcbf_v2/closed_loop}
safefilter evaluate --split train --testbed-offset 102 --testbeds 6 --difficulties hills,side_slope,ridges \
  --planners tal,tcbf --out "$out/s11_natural_more" --no-plots --no-progress --workers 1
