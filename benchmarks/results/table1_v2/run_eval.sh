#!/bin/bash
# Table I v2: the six planners of Table I (wmvct, tal, tcbf, tcbf_planner, mppi, rollpitch; the shipped
# tcbf_default T-CBF and dynamics_default forward model) on the three sets of eval testbeds, once:
# set 1 = Table I's seeds 10000-10009, set 2 = 10010-10019, set 3 = 10020-10029 (low, medium, high each),
# then `safefilter diagnose` on each set. Resumable: rerunning skips the episodes already recorded.
# Run from the repository root with the project's environment active; OUT (default this folder) is
# where the sets go.
set -euo pipefail
out=${OUT:-benchmarks/results/table1_v2}
for set in 1 2 3; do
  offset=$(( (set - 1) * 10 ))
  echo "== set $set (testbed offset $offset) $(date -u +%FT%TZ)"
  safefilter evaluate --timeout 60 --map local --workers 2 --testbeds 10 --difficulties low,medium,high \
    --testbed-offset $offset --out "$out/set$set" --no-progress
done
for set in 1 2 3; do
  safefilter diagnose "$out/set$set"
done
echo "== done $(date -u +%FT%TZ)"
