#!/bin/bash
# closed loop of the v1 (shipped) model on training-split testbeds no collection drove on (offset 100)
. .venv/bin/activate
safefilter evaluate --split train --testbed-offset 100 --testbeds 4 --difficulties low,medium,high --planners mppi,tcbf --out runs/closed_loop/v1_rocks --no-plots --no-progress --workers 1
safefilter evaluate --split train --testbed-offset 100 --testbeds 2 --difficulties hills,side_slope,ridges --planners mppi,tcbf --out runs/closed_loop/v1_natural --no-plots --no-progress --workers 1
