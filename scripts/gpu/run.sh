#!/usr/bin/env bash
# Run ON THE GPU MACHINE through the device tool, after staging p1, p2, p3 (see shared/gpu/README.md):
#   carry [".gpu/p3", ".gpu/extra"]  command: bash .gpu/p3/stage.sh && bash scripts/gpu/run.sh STEP
# A fresh machine compiles every kernel on first use (190-230 s seen, counted as device time):
# the first session call should be `warm && export-cache`; later sessions unpack the parts into
# .gpu/kcache here and run `restore-cache` (carry [".gpu/kcache"]) instead of `warm`.
# Later calls while warm: carry [".gpu/extra", <run folders to resume>], command: bash scripts/gpu/run.sh STEP
# Steps keep each call to a few minutes (a machine can be taken back mid-call) and copy what
# matters to $OUT. The first call on a fresh machine compiles Warp kernels for 1-3 minutes: run `warm`.
set -uo pipefail
source /tmp/site/env.sh
export PYTHONPATH=$PWD:$PWD/.gpu/extra:${PYTHONPATH:-}
OUT=${OUT:-/tmp/out}; mkdir -p "$OUT"
ng2() { python3 -m newton_go2 "$@"; }
step=${1:?step: warm | export-cache | restore-cache | bench | bench-plane | bench-train | train TASK SEED [SECONDS] | eval RUN}
case "$step" in
  warm)   # compile every kernel once (small sizes), so later calls time and train, not compile
    ng2 bench env --num-envs 64 --full-step --device cuda:0 --steps 5 --warmup 2 | tail -1 ;;
  export-cache)  # bring the kernel cache back (<= 6 parts of 15 MB) so a fresh machine can skip compiling:
    # carry [".gpu/kcache"], then `bash scripts/gpu/run.sh restore-cache`
    cache=$(python3 -c "import warp as wp; wp.config.quiet=True; wp.init(); print(wp.config.kernel_cache_dir)" | tail -1)
    tar cf - -C "$(dirname "$cache")" "$(basename "$cache")" | xz -T0 -6 | split -b 15M - "$OUT/kcache.tar.xz.part-"
    ls -la "$OUT"; n=$(ls "$OUT"/kcache.tar.xz.part-* | wc -l); [ "$n" -le 6 ] || rm -f "$OUT"/kcache.tar.xz.part-* ;;
  restore-cache)
    cache=$(python3 -c "import warp as wp; wp.config.quiet=True; wp.init(); print(wp.config.kernel_cache_dir)" | tail -1)
    mkdir -p "$(dirname "$cache")" && cat .gpu/kcache/kcache.tar.xz.part-* | xz -d | tar xf - -C "$(dirname "$cache")" && echo "kernel cache restored: $cache" ;;
  bench)   # the mixed terrain with the height scan, then the full multi-task step beside physics alone
    ng2 bench env --num-envs 4096 --terrain mixed --device cuda:0 --json "$OUT/env_mixed_scan.json"
    ng2 bench env --num-envs 4096 --full-step --device cuda:0 --json "$OUT/env_mixed_full.json"
    ng2 bench train --num-envs 4096 --task MTL --device cuda:0 --iterations 10 --json "$OUT/train_mtl.json" ;;
  bench-plane)
    ng2 bench env --num-envs 1024,4096,16384 --device cuda:0 --json "$OUT/env_plane.json" ;;
  bench-train)
    ng2 bench train --num-envs 4096 --task MTL --device cuda:0 --iterations 10 --json "$OUT/train_mtl.json" ;;
  train)  # resumable chunk: TASK SEED [SECONDS]; the run folder comes back as a tarball
    task=${2:?task}; seed=${3:-0}; secs=${4:-420}; run=logs/$task/${task}_s$seed
    if [ -f "$run/config.json" ]; then args=(--resume "$run"); else args=(--run-name "${task}_s$seed" --seed "$seed"); fi
    ng2 train --task "$task" --device cuda:0 --save-interval 50 --time-limit "$secs" "${args[@]}" 2>&1 \
      | grep -v "^\s\|Model\|^)\|^-\|Resolved" | tee "$OUT/train_${task}_s$seed.log" | tail -5
    last=$(ls "$run"/model_*.pt | sort -V | tail -1)  # only the newest checkpoint travels (7 MB each)
    tar czf "$OUT/run_${task}_s$seed.tgz" "$run"/*.json "$run/progress.jsonl" "$last" "$run"/events.* ;;
  eval)   # RUN folder: all five tasks, 1024 episodes each
    ng2 eval --checkpoint "${2:?run folder}" --task A1,A2,B1,B2,C2 --episodes 1024 --device cuda:0 --out "$OUT/results"
    tar czf "$OUT/results.tgz" -C "$OUT" results ;;
  *) echo "unknown step $step"; exit 2 ;;
esac
