#!/bin/bash
# tal and tcbf (the T-CBF filter over tal) on the training-split testbeds of run_model.sh
. .venv/bin/activate
safefilter evaluate --split train --testbed-offset 100 --testbeds 4 --difficulties low,medium,high --planners tal,tcbf,mppi --out runs/closed_loop/tal_rocks --no-plots --no-progress --workers 2
safefilter evaluate --split train --testbed-offset 100 --testbeds 2 --difficulties hills,side_slope,ridges --planners tal,tcbf,mppi --out runs/closed_loop/tal_natural --no-plots --no-progress --workers 2
