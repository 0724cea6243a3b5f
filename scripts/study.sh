#!/usr/bin/env bash
# Reproduce one row of the benchmark on a GPU machine: train (resumable: rerun the same line after
# an interruption and it continues) then evaluate on all five tasks with the protocol.
#   bash scripts/study.sh ROW SEED [DEVICE]
# ROW: A1 A2 B1 B2 C2 (specialists; C2 starts from the A2 run of the same seed), MTL (the seed's
# phase schedule) and the rows beyond the seed that scripts/rows.sh lists (MTL-distill from the
# shipped specialists of its seed; MTL-infer-yaw-long going on from the finished MTL-infer-yaw run).
# Writes logs/<task>/<ROW>_s<SEED>/ and results/<ROW>_s<SEED>/<task>.json; then
#   newton-go2 report results/ --out results/report --runs logs/*/*
set -euo pipefail
source "$(dirname "$0")/rows.sh"
row=${1:?row: one of $ROWS}; seed=${2:-0}; device=${3:-cuda:0}
ng2() { python3 -m newton_go2 "$@"; }
row_extend "$row" "$seed"
row_train_args "$row" "$seed"
run="logs/$task/${row}_s$seed"
# a rerun resumes (iteration count, optimiser, schedule position); the run folder keeps its
# --num-envs and --init-from
if [ -f "$run/config.json" ]; then where=(--resume "$run"); row_resume_args; else where=(--run-name "${row}_s$seed" --seed "$seed"); fi
ng2 train --task "$task" --device "$device" "${where[@]}" "${args[@]}"
ng2 eval --checkpoint "$run" --policy-name "$row" --task A1,A2,B1,B2,C2 --episodes 1024 --device "$device" --out results
