#!/bin/bash
# NOTE (2026-12-22): these records were made when planner `tcbf` meant MPPI on the analytic model filtered
# by T-CBF (today `tcbf_analytic`; `tcbf` is now the filter over `tal`). Rerun them as recorded with
# `python benchmarks/reproduce_records.py DIR/episodes.jsonl` (same planner seed and key), or use
# `--planners tcbf_analytic` below for the same configuration under its new name (another planner seed).
# a second, larger closed-loop check of the two candidates on fresh training-split testbeds (offset 104).
# runs/v2all/tcbf_v2_all.json is the training output of the model now shipped as tcbf_default (the same
# weights, without the guard file beside it); shipped = the first v2, then tcbf_default, now tcbf_v2_small
. .venv/bin/activate
for tag in v2all:runs/v2all/tcbf_v2_all.json shipped:safefilter/models/tcbf_default.json; do
  name=${tag%%:*}; model=${tag#*:}
  safefilter evaluate --split train --testbed-offset 104 --testbeds 8 --difficulties medium,high --planners tcbf --tcbf-model "$model" --out runs/closed_loop/more_${name} --no-plots --no-progress --workers 2
done
