#!/bin/bash
# closed loop of a candidate T-CBF model against the shipped one, planner `tcbf` (the T-CBF filter over tal,
# Table I v2's row), on the 34 training-split testbeds of run_model.sh (18) and run_more.sh (16), both models in
# one session of one machine. $1 = candidate model .json, $2 = its tag. Records: runs/closed_loop/cand_<tag>_*
. .venv/bin/activate
for tag in "$2:$1" shipped:safefilter/models/tcbf_default.json; do
  name=${tag%%:*}; model=${tag#*:}
  safefilter evaluate --split train --testbed-offset 100 --testbeds 4 --difficulties low,medium,high --planners tcbf --tcbf-model "$model" --out runs/closed_loop/cand_${name}_rocks --no-plots --no-progress --workers 2
  safefilter evaluate --split train --testbed-offset 100 --testbeds 2 --difficulties hills,side_slope,ridges --planners tcbf --tcbf-model "$model" --out runs/closed_loop/cand_${name}_natural --no-plots --no-progress --workers 2
  safefilter evaluate --split train --testbed-offset 104 --testbeds 8 --difficulties medium,high --planners tcbf --tcbf-model "$model" --out runs/closed_loop/cand_${name}_more --no-plots --no-progress --workers 2
done
