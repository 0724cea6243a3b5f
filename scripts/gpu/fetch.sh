#!/usr/bin/env bash
# Run HERE (the CPU machine) after a device call: file what came back into the checkout.
#   bash scripts/gpu/fetch.sh /work/.device/N        (the call's files_at folder)
# - run_<ROW>_s<SEED>.tgz (or its .part-aa, -ab, ...: joined first): unpacked into logs/ (only the
#   newest checkpoint kept and the tensorboard files moved to logs/.tensorboard/<run>/, so the folder
#   stays small enough to carry back for a resume: 7-19 MB); config.json and chunks.jsonl copied,
#   progress.jsonl and train.log gzipped, to docs/training/<run>/; a finished run is exported
#   weights-only to newton_go2/pretrained (= checkpoints/) under its row's name; an unfinished one
#   stays under logs/ (ignored) for the next chunk, and is parked in git history once, after the
#   session's last device call (`bash scripts/gpu/history.sh park-unfinished`: every park costs the
#   submission twice the checkpoint, and session 51, parking after every call, was refused for size);
# - results.tgz: merged into results/gpu/ (timings.jsonl appended to); after either, results/gpu/report is rebuilt from all GPU
#   evaluations and runs (learning curves), and with it RESULTS.md's ablation block;
# - held_out.tgz (`run.sh eval-held-out`): merged into results/gpu-held-out/, its own report rebuilt;
# - kcache.tar.xz.part-*: into .gpu/kcache/ for restore-cache (parked with the runs); bench JSON is listed, not moved.
set -euo pipefail
cd "$(git rev-parse --show-toplevel)"
src=${1:?the files_at folder of a device call}
bash scripts/gpu/slim.sh in  # the records back in the index (if slim.sh took them out), before they change
source scripts/rows.sh
rebuild= unparked=()
joined=$(mktemp -d)  # a run tarball over 15 MiB came in parts (run.sh split_over_limit): joined here
for p in "$src"/run_*.tgz.part-aa; do
  [ -e "$p" ] || continue
  cat "${p%-aa}"-* > "$joined/$(basename "${p%.part-aa}")"
done
for t in "$src"/run_*.tgz "$joined"/run_*.tgz; do
  [ -e "$t" ] || continue
  rebuild=1  # new learning curves
  run=$(dirname "$(tar tzf "$t" | grep /config.json | head -1)")
  # a chunk continues the local folder (same first line of chunks.jsonl: the first call's date); a
  # fresh run of the same name must not overwrite the record and checkpoint of the one kept here
  incoming=$(tar tzf "$t" | sed -n 's/.*model_\([0-9]*\)\.pt$/\1/p' | sort -n | tail -1)
  # (|| true: a run fetched for the first time has no folder here, and pipefail would end the script)
  here=$(ls "$run"/model_*.pt 2>/dev/null | sed 's/.*model_\([0-9]*\)\.pt$/\1/' | sort -n | tail -1 || true)
  # the committed record counts too: a fresh checkout has docs/training but no logs/
  first_here=$(head -1 "$run/chunks.jsonl" 2>/dev/null || head -1 "docs/training/$(basename "$run")/chunks.jsonl" 2>/dev/null || true)
  first_in=$(tar xzf "$t" -O "$run/chunks.jsonl" 2>/dev/null | head -1 || true)
  if { [ -n "$first_here" ] && [ -n "$first_in" ] && [ "$first_here" != "$first_in" ]; } ||
     { [ -n "$here" ] && [ -n "$incoming" ] && [ "$incoming" -lt "$here" ]; }; then
    n=$(basename "$run"); old="results/superseded/${n}_$(date +%Y%m%d)"
    echo "$t is another run than $run here (a fresh run of the same name?): move the kept one aside," \
      "then fetch again, e.g.: mkdir -p $old && git mv docs/training/$n $old/training &&" \
      "{ [ ! -d results/gpu/$n ] || git mv results/gpu/$n $old/eval; } &&" \
      "{ [ ! -d $run ] || { mkdir -p logs/.superseded && mv $run logs/.superseded/${n}_$(date +%Y%m%d); }; }" >&2
    exit 2
  fi
  find "$run" -name 'model_*.pt' -delete 2>/dev/null || true
  tar xzf "$t"
  name=$(basename "$run"); row=${name%_s*}
  # tensorboard files stay here (a resume does not need them), so the run folder carries light
  mkdir -p "logs/.tensorboard/$name" && mv "$run"/events.* "logs/.tensorboard/$name/" 2>/dev/null || true
  bash scripts/gpu/history.sh record "$run"  # its record under docs/training/
  # the manifest's command is the row's own (scripts/rows.sh: the one place that says how a row trains)
  seed=${name##*_s}; row_train_args "$row" "$seed"
  command="newton-go2 train --task $task --seed $seed --device cuda:0 ${args[*]}  (row $row of scripts/rows.sh, run in chunks by scripts/gpu/run.sh)"
  python3 - "$run" "$row" "$command" <<'PY'
import json, sys
from pathlib import Path
from newton_go2.evaluate.demo import export_pretrained
from newton_go2.train.run import is_finished, latest_checkpoint, load_checkpoint
run, row, command = Path(sys.argv[1]), sys.argv[2], sys.argv[3]
cfg = json.loads((run / "config.json").read_text())
ckpt = latest_checkpoint(run)
print(f"{run}: iteration {load_checkpoint(ckpt)['iter'] + 1}/{cfg['max_iterations']} ({ckpt.name})")
if is_finished(run):
    print("  finished: exported", export_pretrained(run, row, "newton_go2/pretrained", command=command))
PY
  run_finished "$run" || unparked+=("$run")
done
rm -rf "$joined"
if [ -e "$src/results.tgz" ]; then
  tmp=$(mktemp -d); tar xzf "$src/results.tgz" -C "$tmp"
  mkdir -p results/gpu; cp -r "$tmp"/results/*/ results/gpu/
  [ -f "$tmp/results/timings.jsonl" ] && cat "$tmp/results/timings.jsonl" >> results/gpu/timings.jsonl
  rm -rf "$tmp"
  rebuild=1
fi
if [ -e "$src/held_out.tgz" ]; then  # shipped policies on the held-out terrains: a folder and report apart
  tmp=$(mktemp -d); tar xzf "$src/held_out.tgz" -C "$tmp"
  mkdir -p results/gpu-held-out; cp -r "$tmp"/results/*/ results/gpu-held-out/
  [ -f "$tmp/results/timings.jsonl" ] && cat "$tmp/results/timings.jsonl" >> results/gpu-held-out/timings.jsonl
  rm -rf "$tmp"
  python3 -m newton_go2 report results/gpu-held-out --out results/gpu-held-out/report
fi
if [ -n "$rebuild" ] && [ -d results/gpu ]; then  # the report from every GPU evaluation and run
  runs=(); for d in docs/training/*/; do
    python3 -c "import sys; from newton_go2.util import run_gpus; sys.exit(0 if run_gpus(sys.argv[1]) else 1)" "$d" && runs+=(--runs "$d")
  done
  md=(); [ ! -f RESULTS.md ] || md=(--results-md RESULTS.md)  # its ablation block too (a scratch repo has none)
  python3 -m newton_go2 report results/gpu --out results/gpu/report "${md[@]}" "${runs[@]}"
fi
for p in "$src"/kcache.tar.xz.part-*; do
  [ -e "$p" ] || continue
  mkdir -p .gpu/kcache && rm -f .gpu/kcache/* && cp "$src"/kcache.tar.xz.part-* .gpu/kcache/ && echo "kernel cache -> .gpu/kcache"
  break
done
ls "$src"/*.json 2>/dev/null | grep -v summary.json | sed 's/^/bench JSON (name it by card, then move into benchmarks\/): /' || true
# the reminder last, where it is read: logs/ is not in the tree, and a new checkout starts without it
[ "${#unparked[@]}" -eq 0 ] || echo "unfinished, under logs/ only: ${unparked[*]}; after the session's" \
  "last device call: bash scripts/gpu/history.sh park-unfinished (one park for the session)"
