#!/bin/bash
# The closed-loop gate of a candidate T-CBF model, planner tcbf, training-split testbeds only: the shipping
# gate's 34 (run_candidate.sh's: medium/high offset 104 x8, rocks offset 100 x4, natural offset 100 x2; the
# shipped model's records on them are s9_wd5_*) and the 18 natural testbeds of run_natural_more.sh.
# Usage: gate.sh MODEL.json SESSION TAG -> records $OUT/SESSION_TAG_{more,rocks,natural} and
# $OUT/SESSION_natural_more_TAG (OUT defaults to this folder). Resumable. Run from the repository root.
set -euo pipefail
. .venv/bin/activate
m=$1 session=$2 tag=$3
out=${OUT:-benchmarks/results/tcbf_v2/closed_loop}
common=(--planners tcbf --tcbf-model "$m" --no-plots --no-progress --workers 2 --split train)
safefilter evaluate "${common[@]}" --testbed-offset 104 --testbeds 8 --difficulties medium,high --out "$out/${session}_${tag}_more"
safefilter evaluate "${common[@]}" --testbed-offset 100 --testbeds 4 --difficulties low,medium,high --out "$out/${session}_${tag}_rocks"
safefilter evaluate "${common[@]}" --testbed-offset 100 --testbeds 2 --difficulties hills,side_slope,ridges --out "$out/${session}_${tag}_natural"
safefilter evaluate "${common[@]}" --testbed-offset 102 --testbeds 6 --difficulties hills,side_slope,ridges --out "$out/${session}_natural_more_${tag}"
