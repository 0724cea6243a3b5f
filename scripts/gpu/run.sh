#!/usr/bin/env bash
# Run ON THE GPU MACHINE through the device tool. Here first: `bash scripts/gpu/prepare.sh`, which
# restores from git history what a new checkout lacks (`history.sh restore`: unfinished runs under
# logs/, the kernel cache) and cuts the GPU stack, the pure-Python extras and the kernel
# cache into parts .gpu/s01.. sized to travel beside the tree (64 MiB a call) and prints the calls:
#   carry [".gpu/s01"]  command: bash scripts/gpu/stage.sh .gpu/s01       (and so on, one call a part)
# The last part's call unpacks everything and restores the kernel cache (a fresh machine otherwise
# compiles every kernel on first use: 150-230 s seen, counted as device time; `warm` does that
# compile on purpose). Train in a call of its own (three staging calls that also trained were lost
# mid-call in sessions 5-6; a lost staging call costs seconds, a lost training call its whole chunk):
#   carry [<run folders, logs/<task>/<run>, 7-19 MB each: as many as fit the 64 MiB beside the tree>]   command: bash scripts/gpu/run.sh STEP
# Steps keep each call to a few minutes (a machine can be taken back mid-call, and then nothing of
# the call comes back) and copy what matters to $OUT (at most 8 files of 16 MiB come back).
# Keep a training chunk to about 240 s and send the next one at once: a call on a warm machine
# costs about 5 s beside its command (session 14: held_s 889.6 -> 895.0 over a staging call),
# while a take-back loses all of one (session 14 lost a 440 s chunk and 470 s of budget).
# Rows (A1 A2 B1 B2 C2 MTL MTL-auto ...) are trained as scripts/rows.sh says.
# The machine's copied .git may be older than its files: prefix a call with NG2_GIT_SHA=<HEAD here>
# (`git rev-parse HEAD`) so each run's chunks.jsonl names the commit the files came from.
set -uo pipefail
source /tmp/site/env.sh
export PYTHONPATH=$PWD:$PWD/.gpu/extra:${PYTHONPATH:-}
OUT=${OUT:-/tmp/out}; mkdir -p "$OUT"
DEV=${NG2_DEVICE:-cuda:0}
source scripts/rows.sh
ng2() { python3 -m newton_go2 "$@"; }
cache_dir() { python3 -c "import warp as wp; wp.config.quiet=True; wp.init(); print(wp.config.kernel_cache_dir)" | tail -1; }

split_over_limit() {  # FILE: over 15 MiB, into FILE.part-aa, -ab, ... (fetch.sh joins them)
  [ "$(stat -c %s "$1")" -le $((15 * 1024 * 1024)) ] && return
  split -b 15M "$1" "$1.part-" && rm "$1" && echo "$(basename "$1") is over 15 MiB: sent as $(ls "$1".part-* | wc -l) parts"
}

train_one() {  # ROW SEED SECONDS [NOTE]: one resumable chunk; the run folder comes back as $OUT/run_<ROW>_s<SEED>.tgz
  local row=$1 seed=$2 secs=$3 note=${4:-} run where last t0 t1 stamp events
  row_extend "$row" "$seed" || return 2  # a -long row's first chunk: its folder from the finished base run
  row_train_args "$row" "$seed" || return 2
  run="logs/$task/${row}_s$seed"
  if [ -f "$run/config.json" ]; then
    where=(--resume "$run")
    row_resume_args  # the run folder knows its envs and its start
  else
    where=(--run-name "${row}_s$seed" --seed "$seed")
  fi
  [ -n "$note" ] && args+=(--note "$note")  # kept in the run's chunks.jsonl
  # shellcheck disable=SC2086  # NG2_TRAIN_ARGS / NG2_EVAL_ARGS: extra options, word-split on purpose (CPU dry runs)
  t0=$(date +%s); stamp=$(mktemp)  # the tensorboard files this chunk writes are newer than it
  ng2 train --task "$task" --device "$DEV" --save-interval 50 --time-limit "$secs" "${where[@]}" "${args[@]}" \
    ${NG2_TRAIN_ARGS:-} 2>&1 | grep --line-buffered -v "^\s\|Model\|^)\|^-\|Resolved" > "/tmp/train_${row}_s$seed.log"
  t1=$(date +%s)
  cat "/tmp/train_${row}_s$seed.log" >> "$run/train.log"
  grep "^env ready" "/tmp/train_${row}_s$seed.log"
  tail -2 "/tmp/train_${row}_s$seed.log"
  last=$(ls "$run"/model_*.pt | sort -V | tail -1)  # only the newest checkpoint travels (7-14 MB each)
  # only this chunk's tensorboard files: an earlier chunk's came back with its own call (session 72: a
  # third chunk on one machine carried all three, 17.6 MB, and $OUT returns no file over 16 MiB)
  mapfile -t events < <(find "$run" -maxdepth 1 -name 'events.*' -newer "$stamp")
  tar czf "$OUT/run_${row}_s$seed.tgz" "$run"/*.json "$run"/*.jsonl "$run/train.log" "$last" "${events[@]}"
  rm -f "$stamp"
  split_over_limit "$OUT/run_${row}_s$seed.tgz"
  # a call's wall beyond --time-limit: the process (imports, exit) outside train()'s own clock, and the tar
  echo "chunk ${row}_s$seed: train process $((t1 - t0)) s (time limit $secs s), tar $(($(date +%s) - t1)) s"
}

eval_pair() {  # CHECKPOINT SPEC TASK: one evaluation (1024 episodes) in the background, into
  # $OUT/results_<run>_<task>; at most NG2_EVAL_JOBS (8) at once: their env set-ups (CPU) run side by
  # side and their rollouts share the card, instead of the tasks in a row per run
  local key="${2/:/_s}_$3"
  while [ "$(jobs -rp | wc -l)" -ge "${NG2_EVAL_JOBS:-8}" ]; do wait -n; done
  ng2 eval --checkpoint "$1" --policy-name "${2%%:*}" --task "$3" --episodes 1024 --device "$DEV" \
    --out "$OUT/results_$key" --quiet ${NG2_EVAL_ARGS:-} > "/tmp/eval_$key.out" 2>&1 &
}

eval_tasks() {  # ROW:SEED...: each run on all five tasks
  local spec run task
  for spec in "$@"; do
    run=$(row_run_dir "${spec%%:*}" "${spec##*:}") || return 2
    for task in A1 A2 B1 B2 C2; do eval_pair "$run" "$spec" "$task"; done
  done
  wait
}

eval_collect() {  # every $OUT/results_<run>_<task> into $OUT/results.tgz
  local d key
  mkdir -p "$OUT/results"
  for d in "$OUT"/results_*/; do
    key=$(basename "$d"); key=${key#results_}
    grep -i "error" "/tmp/eval_$key.out" | tail -3
    cat "$d/timings.jsonl" >> "$OUT/results/timings.jsonl" 2>/dev/null  # wall-clock per pair
    cp -r "$d"*/ "$OUT/results/" && rm -rf "$d"
  done
  python3 - "$OUT/results" <<'PY'  # one line per policy: its success rate on each task
import json, sys
from pathlib import Path
for d in sorted(p for p in Path(sys.argv[1]).iterdir() if p.is_dir()):
    sr = {f.stem: json.loads(f.read_text())["summary"]["SR"] for f in sorted(d.glob("*.json"))}
    print(f"{d.name}: SR " + "  ".join(f"{t} {v:.3f}" for t, v in sr.items()))
PY
  tar czf "$OUT/results.tgz" -C "$OUT" results && rm -rf "$OUT/results" && tar tzf "$OUT/results.tgz"
}

eval_many() { eval_tasks "$@" && eval_collect; }  # ROW:SEED...: $OUT/results.tgz
eval_held_out() {  # NAME:SEED...: shipped checkpoints (newton_go2/pretrained/NAME_sSEED.pt, which travel with
  # the tree) on the held-out terrains (NG2_EVAL_TASKS, default C1 H1 H2 H3), into $OUT/held_out.tgz
  # (fetch.sh files it under results/gpu-held-out/, apart from the benchmark's results/gpu/)
  local spec ckpt task
  for spec in "$@"; do
    ckpt="newton_go2/pretrained/${spec/:/_s}.pt"
    # (slim.sh out holds the MTL*.pt weights back: `bash scripts/gpu/slim.sh carry PATH` before the call)
    [ -f "$ckpt" ] || { echo "no shipped checkpoint $ckpt (held back by slim.sh out? slim.sh carry $ckpt)"; return 2; }
    for task in ${NG2_EVAL_TASKS:-C1 H1 H2 H3}; do eval_pair "$ckpt" "$spec" "$task"; done
  done
  wait
  eval_collect && mv "$OUT/results.tgz" "$OUT/held_out.tgz"
}
wants_eval() {  # ROW:SEED: its run reached its last iteration and NG2_NO_EVAL is unset
  local run
  [ -z "${NG2_NO_EVAL:-}" ] && run=$(row_run_dir "${1%%:*}" "${1##*:}") && run_finished "$run"
}
check_runs() { [ "$1" -le 6 ] || { echo "at most 6 runs per call (8 files of 16 MiB come back)"; exit 2; }; }
check_out_files() {  # split tarballs count one file a part
  local n; n=$(find "$OUT" -maxdepth 1 -type f | wc -l)
  [ "$n" -le 8 ] || echo "WARNING: $n files under \$OUT, only 8 come back: fetch the rest in a call of its own"
}

warm() { ng2 bench env --num-envs 64 --full-step --device "$DEV" --steps 5 --warmup 2 | tail -1; }

export_cache() {  # the kernel cache as <= 6 parts of 15 MB in $OUT (fetch.sh files it in .gpu/kcache,
  # history.sh park-unfinished parks it in git history; prepare.sh packs it with the stack)
  local cache n
  cache=$(cache_dir)
  tar cf - -C "$(dirname "$cache")" "$(basename "$cache")" | xz -T0 -6 | split -b 15M - "$OUT/kcache.tar.xz.part-"
  ls -la "$OUT"; n=$(ls "$OUT"/kcache.tar.xz.part-* | wc -l); all=$(ls "$OUT" | wc -l)
  # at most 8 files come back: a cache that does not fit beside the runs stays behind whole
  if [ "$n" -gt 6 ] || [ "$all" -gt 8 ]; then rm -f "$OUT"/kcache.tar.xz.part-*; echo "kernel cache: $n parts do not fit beside $((all - n)) files"; fi
}

step=${1:?step: warm | kcache-check | export-cache | restore-cache | bench | bench-plane | bench-train | bench-compile | train ROW SEED [SECONDS] | train-many SECONDS ROW:SEED... | train-seq SECONDS ROW:SEED... | eval ROW SEED | eval-many ROW:SEED... | eval-held-out NAME:SEED...}
case "$step" in
  warm)   # compile every kernel once (small sizes), so later calls time and train, not compile
    warm ;;
  kcache-check)  # `warm` with the cubins counted before and after: 0 new ones = the packed cache served
    # every env kernel (the staging call's own work, so that a training chunk loses no compile time)
    # Any new ones: the machine's whole cache comes back in this call (parked with the runs; the next
    # prepare.sh packs it), not in a training chunk, which a take-back can lose (session 35 lost one so).
    cache=$(cache_dir); n0=$(find "$cache" -name '*.cubin' | wc -l); t0=$(date +%s)
    warm
    n1=$(find "$cache" -name '*.cubin' | wc -l)
    echo "cubins before $n0 after $n1, warm $(($(date +%s) - t0)) s" | tee "$OUT/kcache_check.txt"
    if [ "$n1" -gt "$n0" ]; then export_cache; fi ;;
  export-cache)  # bring the kernel cache back so a fresh machine can skip compiling
    export_cache ;;
  restore-cache)
    cache=$(cache_dir)
    mkdir -p "$(dirname "$cache")" && cat "${NG2_KCACHE:-.gpu/kcache}"/kcache.tar.xz.part-* | xz -d | tar xf - -C "$(dirname "$cache")" && echo "kernel cache restored: $cache" ;;
  bench)   # the mixed terrain with the height scan, then the full multi-task step beside physics alone, then training
    ng2 bench env --num-envs 4096 --terrain mixed --device "$DEV" --json "$OUT/env_mixed_scan.json"
    ng2 bench env --num-envs 4096 --full-step --device "$DEV" --json "$OUT/env_mixed_full.json"
    ng2 bench train --num-envs 4096 --task MTL --device "$DEV" --iterations 10 --json "$OUT/train_mtl.json" ;;
  bench-plane)
    ng2 bench env --num-envs 1024,4096,16384 --device "$DEV" --json "$OUT/env_plane.json" ;;
  bench-compile)  # PPO with and without torch.compile (B1, then MTL), same machine, same call
    ng2 bench train --num-envs 1024 --task B1 --device "$DEV" --iterations 10 --json "$OUT/train_b1.json"
    ng2 bench train --num-envs 1024 --task B1 --device "$DEV" --iterations 10 --warmup 3 --torch-compile default \
      --json "$OUT/train_b1_compiled.json"
    # the multi-task row (4096 envs), whose PPO update is 0.11 of its 0.33 s an iteration (train_mtl_h100.json)
    ng2 bench train --num-envs 4096 --task MTL --device "$DEV" --iterations 10 --json "$OUT/train_mtl.json"
    ng2 bench train --num-envs 4096 --task MTL --device "$DEV" --iterations 10 --warmup 3 --torch-compile default \
      --json "$OUT/train_mtl_compiled.json" ;;
  bench-dist)  # [RANKS]: B1 training throughput at each rank count, one process a GPU (multi-GPU kinds; issue 9)
    ng2 bench dist --gpus "${2:-1,2}" --task B1 --num-envs 1024 --device cuda --json "$OUT/train_dist.json" ;;
  bench-surgery)  # the multi-task update plain, with PCGrad and with CAGrad (issue 7's rows), same machine, same call
    for s in none pcgrad cagrad; do
      ng2 bench train --num-envs 4096 --task MTL --device "$DEV" --iterations 10 --surgery "$s" --json "$OUT/train_mtl_$s.json"
    done ;;
  bench-train)
    ng2 bench train --num-envs 4096 --task MTL --device "$DEV" --iterations 10 --json "$OUT/train_mtl.json" ;;
  train)  # ROW SEED [SECONDS]: one resumable chunk (carry the run folder to continue it; C2: the A2 run too)
    train_one "${2:?row}" "${3:-0}" "${4:-420}" ;;
  train-many)  # SECONDS ROW:SEED...: concurrent chunks on the one GPU (at 1024 envs one run leaves it
    # mostly idle: 3 runs at once gave 1.37x the steps/s of one, H100, session 4). No MPS daemon: the
    # machine's GPU settings are left as they are. A run that reaches its last iteration is evaluated
    # in the same call (NG2_NO_EVAL=1 skips that), which saves a call of staging and transfers, and at
    # once, beside the runs still training (session 60: C2_s2 finished 380 s before the other two, and
    # its evaluation after them added about 80 s to the call).
    # A run whose last iterations fit in a tenth of SECONDS more finishes instead of stopping, so a
    # call may train up to 1.1 x SECONDS before its evaluations: leave that in its timeout.
    secs=${2:?seconds}; shift 2
    check_runs "$#"
    note="one of $# runs sharing the GPU (train-many: $*)"
    pids=()
    rm -rf "$OUT"/results_*/
    for spec in "$@"; do
      {
        train_one "${spec%%:*}" "${spec##*:}" "$secs" "$note"
        if wants_eval "$spec"; then
          echo "finished: evaluating at once ($(date +%T))"; eval_tasks "$spec"; echo "evaluated ($(date +%T))"
        fi
      } > "/tmp/many_${spec/:/_s}.out" 2>&1 &
      pids+=($!)
    done
    # the card's memory in use every 5 s while they train: how many runs of a size fit one card
    if command -v nvidia-smi > /dev/null; then
      while :; do nvidia-smi --query-gpu=memory.used,memory.total --format=csv,noheader,nounits; sleep 5; done > /tmp/card_memory.csv 2>&1 &
      sampler=$!
    fi
    wait "${pids[@]}"
    if [ -n "${sampler:-}" ]; then
      kill "$sampler" 2> /dev/null
      sort -t, -k1 -n /tmp/card_memory.csv | tail -1 | awk -F', *' -v n="$#" '{print "card memory in use, peak over the chunks: " $1 " of " $2 " MiB (" n " runs; nvidia-smi every 5 s)"}'
    fi
    for spec in "$@"; do echo "== $spec"; cat "/tmp/many_${spec/:/_s}.out"; done
    if ls -d "$OUT"/results_*/ > /dev/null 2>&1; then echo "== evaluations"; eval_collect; fi
    # NG2_EXPORT_CACHE=1: the kernel cache comes back with the runs (kernels a row compiled beyond
    # those of `warm`, which kcache-check already sends back)
    if [ -n "${NG2_EXPORT_CACHE:-}" ]; then export_cache; fi
    check_out_files ;;
  train-seq)  # SECONDS ROW:SEED...: one run after another, each alone on the card, within SECONDS of
    # training in all (on an H200 a run without the terrain classifier trains no slower alone than
    # two together: `python scripts/gpu/rates.py`). Each run gets the seconds left less its start-up
    # (about 30 s); a finished run is evaluated beside the next one's training (NG2_NO_EVAL=1 skips
    # that) and that chunk's note says so. Timeout: 1.1 x SECONDS + 40 a run, + 80 with evaluations.
    secs=${2:?seconds}; shift 2
    check_runs "$#"
    t_end=$(($(date +%s) + secs)); evals=()
    rm -rf "$OUT"/results_*/
    for spec in "$@"; do
      left=$((t_end - $(date +%s) - 30))
      [ "$left" -ge 60 ] || { echo "== $spec: not started ($left s would be left to train)"; continue; }
      note="alone on the GPU (train-seq: $*)"
      for pid in "${evals[@]}"; do kill -0 "$pid" 2> /dev/null && note="alone on the GPU but for an evaluation beside it (train-seq: $*)"; done
      echo "== $spec: $left s ($(date +%T))"
      train_one "${spec%%:*}" "${spec##*:}" "$left" "$note"
      if wants_eval "$spec"; then
        echo "finished: evaluating beside what trains next ($(date +%T))"
        eval_tasks "$spec" > "/tmp/seq_eval_${spec/:/_s}.out" 2>&1 &
        evals+=($!)
      fi
    done
    [ "${#evals[@]}" -gt 0 ] && { wait "${evals[@]}"; echo "== evaluations ($(date +%T))"; eval_collect; }
    check_out_files ;;
  eval)   # ROW SEED: the row's run on all five tasks, 1024 episodes each
    eval_many "${2:?row}:${3:-0}" ;;
  eval-many)  # ROW:SEED...: evaluations side by side, all into one results folder
    shift; eval_many "$@" ;;
  eval-held-out)  # NAME:SEED...: shipped policies on C1 H1 H2 H3 (NG2_EVAL_TASKS to change), held_out.tgz
    shift; eval_held_out "$@" ;;
  *) echo "unknown step $step"; exit 2 ;;
esac
