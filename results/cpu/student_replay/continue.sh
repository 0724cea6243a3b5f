#!/usr/bin/env bash
# The last test of the seed-1 student's gaps gap (RESULTS.md): its run resumed from its last
# checkpoint for ITERATIONS more, learning on, in a copy of the run folder (the original stays as
# it is). Compare the copy's progress.jsonl (`sr/C2`, `sr_latest/C2`) with the replay's
# s1_h100_42_iterations.json: if the gap rate holds at about 0.9 here and not in the replay, the
# student walks the gaps only while it is being trained.
#   bash results/cpu/student_replay/continue.sh RUN_DIR COPY_DIR [DEVICE] [ITERATIONS]
# e.g. RUN_DIR logs/MTL/MTL-distill-uncapped_s1 (full checkpoint: `git show
# 5be1214:logs/MTL/MTL-distill-uncapped_s1/model_999.pt`), DEVICE cuda:0 (default cpu), ITERATIONS 42.
set -euo pipefail
run=${1:?RUN_DIR} copy=${2:?COPY_DIR} device=${3:-cpu} n=${4:-42}
source scripts/rows.sh
row_train_args MTL-distill-uncapped 1 && row_resume_args  # the row's schedule and teachers
last=$(ls "$run"/model_*.pt | sed 's/.*model_\([0-9]*\)\.pt$/\1/' | sort -n | tail -1)
rm -rf "$copy" && cp -r "$run" "$copy"
python3 -m newton_go2 train --task "$task" --resume "$copy" "${args[@]}" \
  --max-iterations $((last + 1 + n)) --device "$device"
