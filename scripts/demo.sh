#!/usr/bin/env bash
# The whole pipeline on the default simulated scene: experiment A (configs/paper.yaml)
# and experiment B (configs/paper-rotated.yaml, path images b and f rotated by 180°),
# every method, then the report; when make compare's CSV is there (docs/EXPERIMENT-A.csv),
# the report adds experiment A over the batches from it. Each stage reruns alone; see README.
set -euo pipefail
WS=${1:-workspaces/paper}
VISMEM=${VISMEM:-.venv/bin/vismem}
STUDY=${STUDY:-docs/EXPERIMENT-A.csv}

$VISMEM capture-base -w "$WS" --config configs/paper.yaml --overwrite
$VISMEM build-graph -w "$WS" --config configs/paper.yaml --jobs 2 --overwrite
$VISMEM index -w "$WS" --config configs/paper.yaml --overwrite
$VISMEM plan-path -w "$WS" --config configs/paper.yaml --overwrite
$VISMEM plan-path -w "$WS" --config configs/paper-rotated.yaml --overwrite
$VISMEM servo-sim -w "$WS" --config configs/paper.yaml --method all --overwrite
$VISMEM servo-sim -w "$WS" --config configs/paper-rotated.yaml --method all --overwrite
study=()
if [[ -f "$STUDY" ]]; then study=(--study "$STUDY"); fi
report=$($VISMEM report -w "$WS" --task paper --overwrite "${study[@]}")
echo "report: $report"
