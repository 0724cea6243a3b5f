# Sourced by scripts/study.sh and scripts/gpu/run.sh: the one place that says how each row of the
# benchmark is trained. row_train_args ROW SEED sets `task` and the array `args` (train options for a
# fresh run; on --resume the run folder's own settings win).
# ROW: A1 A2 B1 B2 C2 (specialists; B2 anneals its weights by its config; C2 starts from the A2 run
# of the same seed), MTL (the seed's phase schedule, caps bounding every episode's level),
# MTL-maxinit (the same phases as the seed's code ran them: fresh levels at each phase, no cap but
# the step-up's on stairs), MTL-yaw (the seed's phases, each env spawning with its tile's task's yaw,
# as the protocol evaluates that task), MTL-auto, MTL-auto-pcgrad, MTL-auto-cagrad,
# MTL-blind, MTL-infer, MTL-infer-yaw (MTL-infer spawning as MTL-yaw does), MTL-distill,
# MTL-distill-uncapped, MTL-distill-blind (beyond the seed; the distilled rows after A2, B1, B2 and
# C2 of their seed; -uncapped: no per-task level caps, each env's curriculum alone; -blind: as
# -uncapped with a student that reads the 235 observations, no one-hot).
# MTL-infer-yaw-long: MTL-infer-yaw's run of the same seed trained on to 4600 iterations, for issue
# 7's goal (45 min on one H100: 38 min alone at the 2.0 iterations a second seen in session 64). Its
# folder starts as a copy of that finished run (row_extend): the auto schedule and PPO's adaptive
# learning rate never read the total, so the 2300 iterations copied are the first half of the run.
ROWS="A1 A2 B1 B2 C2 MTL MTL-maxinit MTL-yaw MTL-auto MTL-auto-pcgrad MTL-auto-cagrad MTL-blind MTL-infer MTL-infer-yaw MTL-infer-yaw-long MTL-distill MTL-distill-uncapped MTL-distill-blind"
row_train_args() {
  local row=$1 seed=$2
  case "$row" in
    A1|A2|B1|B2) task=$row; args=(--num-envs 1024 --max-iterations 1500) ;;
    C2) task=C2  # from the A2 run folder of the seed once it has finished, or else its shipped actor
        local a2="logs/A2/A2_s$seed"
        if [ ! -d "$a2" ]; then a2="newton_go2/pretrained/A2_s$seed.pt"
        elif [ ! -f "logs/C2/C2_s$seed/config.json" ] && ! run_finished "$a2"; then  # (a C2 under way resumes its own folder)
          # a half-trained A2 (seed 1's chunks are kept as run folders) must not become C2's start
          echo "C2 starts from A2_s$seed, which has not finished ($a2): train A2 $seed first" >&2; return 2
        fi
        args=(--num-envs 1024 --max-iterations 1500 --init-from "$a2") ;;
    MTL) task=MTL; args=(--schedule seed_mtl) ;;
    MTL-maxinit) task=MTL; args=(--schedule seed_mtl_maxinit) ;;
    MTL-yaw) task=MTL-yaw; args=(--schedule seed_mtl) ;;
    MTL-auto) task=MTL; args=(--schedule auto --max-iterations 2300) ;;
    MTL-auto-pcgrad) task=MTL; args=(--schedule auto --pcgrad --max-iterations 2300) ;;
    MTL-auto-cagrad) task=MTL; args=(--schedule auto --cagrad --max-iterations 2300) ;;
    MTL-blind|MTL-infer|MTL-infer-yaw) task=$row; args=(--schedule auto --max-iterations 2300) ;;
    MTL-infer-yaw-long) task=MTL-infer-yaw; args=(--schedule auto --max-iterations 4600) ;;
    MTL-distill|MTL-distill-uncapped|MTL-distill-blind) task=MTL  # teachers: the shipped weights-only specialists
        local t teachers=() schedule=auto
        [ "$row" = MTL-distill ] || schedule=auto-uncapped
        [ "$row" = MTL-distill-blind ] && task=MTL-blind
        for t in A2 B1 B2 C2; do teachers+=("$t=newton_go2/pretrained/${t}_s$seed.pt"); done
        args=(--schedule "$schedule" --max-iterations 1000 --distill-from "$(IFS=,; echo "${teachers[*]}")") ;;
    *) echo "unknown row $row; rows: $ROWS" >&2; return 2 ;;
  esac
}
# row_resume_args: drop from `args` what a run folder keeps itself (--num-envs, --init-from), for a
# resume: its envs are the run's, and its start may since have moved (C2: a shipped A2 for a folder)
row_resume_args() {
  local i kept=()
  for ((i = 0; i < ${#args[@]}; i++)); do
    case "${args[i]}" in --num-envs|--init-from) i=$((i + 1)) ;; *) kept+=("${args[i]}") ;; esac
  done
  args=("${kept[@]}")
}
# run_finished RUN: true when the run folder's newest checkpoint is its last iteration
run_finished() {
  python3 -c "import sys; from newton_go2.train.run import is_finished; sys.exit(0 if is_finished(sys.argv[1]) else 1)" "$1"
}
# row_extend ROW SEED: a -long row's run folder, the first time, from its base row's finished run of
# the seed: config and logs copied, with the newest checkpoint (optimizer, curriculum and schedule
# state), and the target raised to the row's, so a resume trains on from there. Other rows: nothing.
row_extend() {
  local row=$1 seed=$2 base dst target i
  case "$row" in *-long) ;; *) return 0 ;; esac
  row_train_args "$row" "$seed" || return 2
  for ((i = 0; i < ${#args[@]}; i++)); do [ "${args[i]}" != --max-iterations ] || target=${args[i + 1]}; done
  dst="logs/$task/${row}_s$seed" base="logs/$task/${row%-long}_s$seed"
  [ ! -f "$dst/config.json" ] || return 0
  if [ ! -f "$base/config.json" ] || ! run_finished "$base"; then
    echo "$row goes on from ${row%-long}_s$seed, which has not finished ($base): train ${row%-long} $seed first" >&2
    return 2
  fi
  mkdir -p "$dst" && cp "$base"/*.json "$base"/*.jsonl "$(ls "$base"/model_*.pt | sort -V | tail -1)" "$dst"/ &&
    { [ ! -f "$base/train.log" ] || cp "$base/train.log" "$dst"/; } &&
    python3 - "$dst/config.json" "$target" <<'PY' && echo "$dst: a copy of $base, to train on to $target iterations"
import json, sys
from newton_go2.util import atomic_write_json
atomic_write_json(sys.argv[1], {**json.loads(open(sys.argv[1]).read()), "max_iterations": int(sys.argv[2])})
PY
}
# row_run_dir ROW SEED: the run folder of a row
row_run_dir() { row_train_args "$1" "$2" && echo "logs/$task/${1}_s$2"; }
