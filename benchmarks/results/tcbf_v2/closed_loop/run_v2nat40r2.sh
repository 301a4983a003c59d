#!/bin/bash
# Session 12: the candidate tcbf_v2_nat40r2 (train_v2nat40r2.sh: nat40 with medium/high rocks counted twice) on the shipping gate's 34 training-split testbeds
# (run_candidate.sh's: rocks offset 100 x4, natural offset 100 x2, medium/high offset 104 x8), planner tcbf,
# records s12_v2nat40r2_{rocks,natural,more}; the shipped model's records on the same testbeds are s9_wd5_*.
# Also the 18 natural testbeds of run_natural_more.sh: s12_natural_more_v2nat40r2. Resumable.
# (medium/high first: where the candidates before it lost)
set -euo pipefail
. .venv/bin/activate
m=benchmarks/results/tcbf_v2/models/tcbf_v2_nat40r2.json
out=${OUT:-benchmarks/results/tcbf_v2/closed_loop}
common=(--planners tcbf --tcbf-model "$m" --no-plots --no-progress --workers 2 --split train)
safefilter evaluate "${common[@]}" --testbed-offset 104 --testbeds 8 --difficulties medium,high --out "$out/s12_v2nat40r2_more"
safefilter evaluate "${common[@]}" --testbed-offset 100 --testbeds 4 --difficulties low,medium,high --out "$out/s12_v2nat40r2_rocks"
safefilter evaluate "${common[@]}" --testbed-offset 100 --testbeds 2 --difficulties hills,side_slope,ridges --out "$out/s12_v2nat40r2_natural"
safefilter evaluate "${common[@]}" --testbed-offset 102 --testbeds 6 --difficulties hills,side_slope,ridges --out "$out/s12_natural_more_v2nat40r2"
