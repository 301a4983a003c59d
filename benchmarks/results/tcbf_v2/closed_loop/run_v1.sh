#!/bin/bash
# NOTE (2026-12-22): these records were made when planner `tcbf` meant MPPI on the analytic model filtered
# by T-CBF (today `tcbf_analytic`; `tcbf` is now the filter over `tal`). Rerun them as recorded with
# `python benchmarks/reproduce_records.py DIR/episodes.jsonl` (same planner seed and key), or use
# `--planners tcbf_analytic` below for the same configuration under its new name (another planner seed).
# closed loop of the v1 (shipped) model on training-split testbeds no collection drove on (offset 100)
. .venv/bin/activate
safefilter evaluate --split train --testbed-offset 100 --testbeds 4 --difficulties low,medium,high --planners mppi,tcbf --out runs/closed_loop/v1_rocks --no-plots --no-progress --workers 1
safefilter evaluate --split train --testbed-offset 100 --testbeds 2 --difficulties hills,side_slope,ridges --planners mppi,tcbf --out runs/closed_loop/v1_natural --no-plots --no-progress --workers 1
