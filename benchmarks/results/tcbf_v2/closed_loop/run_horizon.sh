#!/bin/bash
# tcbf_horizon (tcbf_analytic with the 3-period T-CBF condition, the one-step filter behind it) on the 34
# training-split testbeds of run_model.sh and run_more.sh, with the model files of the s6_v2all runs (no guard)
. .venv/bin/activate
M=runs/v2all/tcbf_v2_all.json
safefilter evaluate --split train --testbed-offset 100 --testbeds 4 --difficulties low,medium,high --planners tcbf_horizon --tcbf-model $M --out runs/closed_loop/horizon_rocks --no-plots --no-progress --workers 2
safefilter evaluate --split train --testbed-offset 100 --testbeds 2 --difficulties hills,side_slope,ridges --planners tcbf_horizon --tcbf-model $M --out runs/closed_loop/horizon_natural --no-plots --no-progress --workers 2
safefilter evaluate --split train --testbed-offset 104 --testbeds 8 --difficulties medium,high --planners tcbf_horizon --tcbf-model $M --out runs/closed_loop/more_horizon --no-plots --no-progress --workers 2
