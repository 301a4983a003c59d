#!/bin/bash
# NOTE (2026-12-22): these records were made when planner `tcbf` meant MPPI on the analytic model filtered
# by T-CBF (today `tcbf_analytic`; `tcbf` is now the filter over `tal`). Rerun them as recorded with
# `python benchmarks/reproduce_records.py DIR/episodes.jsonl` (same planner seed and key), or use
# `--planners tcbf_analytic` below for the same configuration under its new name (another planner seed).
# closed loop of a T-CBF model ($1 = model .json, $2 = tag) on the same training-split testbeds as run_v1.sh
. .venv/bin/activate
safefilter evaluate --split train --testbed-offset 100 --testbeds 4 --difficulties low,medium,high --planners tcbf --tcbf-model "$1" --out runs/closed_loop/$2_rocks --no-plots --no-progress --workers 2
safefilter evaluate --split train --testbed-offset 100 --testbeds 2 --difficulties hills,side_slope,ridges --planners tcbf --tcbf-model "$1" --out runs/closed_loop/$2_natural --no-plots --no-progress --workers 2
