#!/bin/bash
# NOTE (2026-12-22): these records were made when planner `tcbf` meant MPPI on the analytic model filtered
# by T-CBF (today `tcbf_analytic`; `tcbf` is now the filter over `tal`). Rerun them as recorded with
# `python benchmarks/reproduce_records.py DIR/episodes.jsonl` (same planner seed and key), or use
# `--planners tcbf_analytic` below for the same configuration under its new name (another planner seed).
# the shipped model with its guard (safefilter/models/tcbf_default.guard.json, loaded by TCBFBarrier.from_file)
# on the 34 training-split testbeds of run_model.sh and run_more.sh
. .venv/bin/activate
bash benchmarks/results/tcbf_v2/closed_loop/run_model.sh safefilter/models/tcbf_default.json v2guard
safefilter evaluate --split train --testbed-offset 104 --testbeds 8 --difficulties medium,high --planners tcbf --tcbf-model safefilter/models/tcbf_default.json --out runs/closed_loop/more_v2guard --no-plots --no-progress --workers 2
