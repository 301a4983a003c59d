#!/bin/bash
# tcbf_slow (tcbf_analytic with the "slow" policy) on the 34 training-split testbeds of run_model.sh and run_more.sh,
# with the model files the s6_v2all_* / s6_more_v2all runs used (the shipped weights, no guard beside them)
. .venv/bin/activate
M=runs/v2all/tcbf_v2_all.json
safefilter evaluate --split train --testbed-offset 100 --testbeds 4 --difficulties low,medium,high --planners tcbf_slow --tcbf-model $M --out runs/closed_loop/slow_rocks --no-plots --no-progress --workers 2
safefilter evaluate --split train --testbed-offset 100 --testbeds 2 --difficulties hills,side_slope,ridges --planners tcbf_slow --tcbf-model $M --out runs/closed_loop/slow_natural --no-plots --no-progress --workers 2
safefilter evaluate --split train --testbed-offset 104 --testbeds 8 --difficulties medium,high --planners tcbf_slow --tcbf-model $M --out runs/closed_loop/more_slow --no-plots --no-progress --workers 2
