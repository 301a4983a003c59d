#!/bin/bash
# a second, larger closed-loop check of the two candidates on fresh training-split testbeds (offset 104).
# runs/v2all/tcbf_v2_all.json is the training output of the model now shipped as tcbf_default (the same
# weights, without the guard file beside it); shipped = the first v2, then tcbf_default, now tcbf_v2_small
. .venv/bin/activate
for tag in v2all:runs/v2all/tcbf_v2_all.json shipped:safefilter/models/tcbf_default.json; do
  name=${tag%%:*}; model=${tag#*:}
  safefilter evaluate --split train --testbed-offset 104 --testbeds 8 --difficulties medium,high --planners tcbf --tcbf-model "$model" --out runs/closed_loop/more_${name} --no-plots --no-progress --workers 2
done
