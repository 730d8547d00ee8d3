#!/usr/bin/env bash
# The whole pipeline on the default simulated scene: experiment A (configs/paper.yaml)
# and experiment B (configs/paper-rotated.yaml, path images b and f rotated by 180°),
# every method, then the report. Each stage reruns alone; see README.
set -euo pipefail
WS=${1:-workspaces/paper}
VISMEM=${VISMEM:-.venv/bin/vismem}

$VISMEM capture-base -w "$WS" --config configs/paper.yaml --overwrite
$VISMEM build-graph -w "$WS" --config configs/paper.yaml --jobs 2 --overwrite
$VISMEM index -w "$WS" --config configs/paper.yaml --overwrite
$VISMEM plan-path -w "$WS" --config configs/paper.yaml --overwrite
$VISMEM plan-path -w "$WS" --config configs/paper-rotated.yaml --overwrite
$VISMEM servo-sim -w "$WS" --config configs/paper.yaml --method all --overwrite
$VISMEM servo-sim -w "$WS" --config configs/paper-rotated.yaml --method all --overwrite
report=$($VISMEM report -w "$WS" --task paper --overwrite)
echo "report: $report"
