#!/usr/bin/env bash
# The whole pipeline on the default simulated scene (configs/paper.yaml), then the
# paper's experiment B (configs/paper-rotated.yaml). Each stage reruns alone.
set -euo pipefail
WS=${1:-workspaces/paper}
VISMEM=${VISMEM:-.venv/bin/vismem}
CFG=configs/paper.yaml
has() { $VISMEM --help | grep -q " $1 "; }

$VISMEM capture-base -w "$WS" --config "$CFG" --overwrite
if has build-graph; then $VISMEM build-graph -w "$WS" --config "$CFG" --jobs 2 --overwrite; fi
if has index; then $VISMEM index -w "$WS" --config "$CFG" --overwrite; fi
if has plan-path; then
  $VISMEM plan-path -w "$WS" --config "$CFG" --overwrite
  $VISMEM plan-path -w "$WS" --config configs/paper-rotated.yaml --overwrite
fi
if has servo-sim; then
  $VISMEM servo-sim -w "$WS" --config "$CFG" --method all --overwrite
  $VISMEM servo-sim -w "$WS" --config configs/paper-rotated.yaml --method all --overwrite
fi
if has report; then
  $VISMEM report -w "$WS" --task paper
fi
