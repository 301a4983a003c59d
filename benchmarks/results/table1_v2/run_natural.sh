#!/bin/bash
# Table I v2, natural terrain: the same six planners and models as run_eval.sh on the natural
# families beside the rock difficulties (hills, side_slope, ridges; eval seeds 10000-10009 of each),
# once, then `safefilter diagnose`. Resumable: rerunning skips the episodes already recorded.
# Run from the repository root with the project's environment active; OUT (default this folder) is
# where the set goes (OUT/natural).
set -euo pipefail
out=${OUT:-benchmarks/results/table1_v2}
echo "== natural $(date -u +%FT%TZ)"
safefilter evaluate --timeout 60 --map local --workers 2 --testbeds 10 --difficulties hills,side_slope,ridges \
  --out "$out/natural" --no-progress
safefilter diagnose "$out/natural"
echo "== done $(date -u +%FT%TZ)"
