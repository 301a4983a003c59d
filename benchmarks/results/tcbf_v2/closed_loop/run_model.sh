#!/bin/bash
# closed loop of a T-CBF model ($1 = model .json, $2 = tag) on the same training-split testbeds as run_v1.sh
. .venv/bin/activate
safefilter evaluate --split train --testbed-offset 100 --testbeds 4 --difficulties low,medium,high --planners tcbf --tcbf-model "$1" --out runs/closed_loop/$2_rocks --no-plots --no-progress --workers 2
safefilter evaluate --split train --testbed-offset 100 --testbeds 2 --difficulties hills,side_slope,ridges --planners tcbf --tcbf-model "$1" --out runs/closed_loop/$2_natural --no-plots --no-progress --workers 2
