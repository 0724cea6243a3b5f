#!/usr/bin/env bash
# Run HERE (the CPU machine). Some files must outlive this checkout but must not sit in the tree,
# since every tracked file travels to every device call (64 MiB a call, the GPU stack's parts
# included): an unfinished run's newest checkpoint (7 MB) and the kernel cache (2 MB). They are
# kept in git history only: `park` commits them and, in the next commit, drops them from the tree
# again (they stay here in their ignored folders; other staged changes are left as they were; files
# after --keep, a run's record under docs/training, go into the same commit and stay);
# `restore` brings them back in a fresh checkout (logs/ and .gpu/ are not in the tree: session 9
# started in a new checkout and the seed-1 runs' checkpoints, never committed, were gone).
# A park costs the submission twice the file (added, then removed), and a session's diffs are capped
# at 256 MiB: session 51 parked after each of its seven training calls (about 30 checkpoints) and
# its whole submission was refused. So park once per session, after the last device call:
# `park-unfinished` parks every unfinished run's newest checkpoint (and the kernel cache) not parked
# yet, in one commit pair, then prints the session's size (scripts/submission_size.sh).
#   bash scripts/gpu/history.sh park-unfinished [--dry-run]   (after the session's last device call)
#   bash scripts/gpu/history.sh park FILE... [--keep PATH...]   (the mechanism below it)
#   bash scripts/gpu/history.sh restore        (every unfinished run of docs/training back under logs/,
#                                               the newest parked kernel cache back into .gpu/kcache)
#   bash scripts/gpu/history.sh record RUN     (a run folder's record into docs/training/<run>/, what
#                                               restore rebuilds it from: fetch.sh after each chunk)
set -euo pipefail
cd "$(git rev-parse --show-toplevel)"

park() {  # FILE... [--keep PATH...]: FILEs committed then untracked; PATHs committed with them and kept
  local idx msg files=() keep=()
  while [ "$#" -gt 0 ] && [ "$1" != --keep ]; do files+=("$1"); shift; done
  [ "${1:-}" = --keep ] && { shift; keep=("$@"); }
  idx=$(mktemp -u)
  msg="park ${files[*]}: kept in history, not in the tree (scripts/gpu/history.sh restore brings it back)"
  # a private index from HEAD, so nothing else that is staged goes into these two commits
  GIT_INDEX_FILE=$idx git read-tree HEAD
  GIT_INDEX_FILE=$idx git add -f -- "${files[@]}" ${keep[@]+"${keep[@]}"}
  GIT_INDEX_FILE=$idx git commit -q -m "$msg"
  GIT_INDEX_FILE=$idx git rm -q --cached -- "${files[@]}"
  GIT_INDEX_FILE=$idx git commit -q -m "untrack the files parked in $(git rev-parse --short HEAD)"
  rm -f "$idx"
  # the real index takes HEAD's version of what was committed with them (else it would stage a revert)
  [ "${#keep[@]}" -eq 0 ] || git reset -q -- "${keep[@]}"
  echo "parked in $(git rev-parse --short HEAD~1): ${files[*]}${keep[*]:+ (with ${keep[*]})}"
}

parked_already() {  # FILE: true when HEAD's history holds this very content at this path
  local c
  c=$(git log --format=%H --diff-filter=A -1 -- "$1")
  [ -n "$c" ] && [ "$(git rev-parse "$c:$1" 2>/dev/null)" = "$(git hash-object "$1")" ]
}

record() {  # RUN: config, chunks and phases copied; the per-iteration log and train.log gzipped (a fifth
  # and a sixth of their size: every file in the tree travels to each call)
  local run=${1%/} d f
  d="docs/training/$(basename "$run")"
  mkdir -p "$d" && cp "$run/config.json" "$d/"
  gzip -9nc "$run/progress.jsonl" > "$d/progress.jsonl.gz" && rm -f "$d/progress.jsonl"
  [ ! -f "$run/train.log" ] || gzip -9nc "$run/train.log" > "$d/train.log.gz"
  for f in chunks.jsonl phases.json; do [ ! -f "$run/$f" ] || cp "$run/$f" "$d/"; done
}

park_unfinished() {  # [--dry-run]: one park of every unfinished run's newest checkpoint and the kernel cache
  local d ckpt p files=() keep=()
  source scripts/rows.sh
  for d in logs/*/*/; do
    d=${d%/}
    ckpt=$(ls "$d"/model_*.pt 2>/dev/null | sort -V | tail -1 || true)
    [ -n "$ckpt" ] || continue
    run_finished "$d" && continue  # a finished run ships weights-only (fetch.sh exported it)
    if parked_already "$ckpt"; then echo "$ckpt: parked already"; continue; fi
    # a run made here (row_extend's copy) has no record yet, and restore rebuilds a folder from one
    [ -d "docs/training/$(basename "$d")" ] || record "$d"
    files+=("$ckpt"); keep+=("docs/training/$(basename "$d")")
  done
  for p in .gpu/kcache/kcache.tar.xz.part-*; do
    [ -e "$p" ] || continue
    if parked_already "$p"; then echo "$p: parked already"; else files+=("$p"); fi
  done
  if [ "${#files[@]}" -eq 0 ]; then echo "nothing new to park"; return 0; fi
  if [ "${1:-}" = --dry-run ]; then printf 'would park %s\n' "${files[@]}"; return 0; fi
  park "${files[@]}" ${keep[@]+--keep "${keep[@]}"}
  bash scripts/submission_size.sh || true  # a reading, not a gate: the caller decides
}

restore_runs() {
  local d name c path it logged run f
  for d in docs/training/*/; do
    name=$(basename "$d")
    [ -f "$d/config.json" ] || continue
    c=$(git log --format=%H --diff-filter=A -1 -- "logs/*/$name/model_*.pt")
    [ -n "$c" ] || continue
    path=$(git show --name-only --format= "$c" -- "logs/*/$name/model_*.pt" | head -1)
    it=${path##*model_}; it=${it%.pt}
    logged=$(python3 -c "import sys; from newton_go2.util import iterations_done; print(iterations_done(sys.argv[1]))" "$d")
    if [ "$((it + 1))" -ne "$logged" ]; then  # the run went on (or finished) after that checkpoint
      echo "$name: parked checkpoint is iteration $it but docs/training logs $logged iterations: not restored"
      continue
    fi
    run=$(dirname "$path")
    if ls "$run"/model_*.pt > /dev/null 2>&1; then echo "$run: has a checkpoint here, left as it is"; continue; fi
    mkdir -p "$run"
    git show "$c:$path" > "$run/model_$it.pt"
    for f in config.json chunks.jsonl phases.json; do [ -f "$d/$f" ] && cp "$d/$f" "$run/"; done
    for f in progress.jsonl train.log; do [ -f "$d/$f.gz" ] && gzip -dc "$d/$f.gz" > "$run/$f"; done
    echo "$run: restored at iteration $((it + 1)) (parked in ${c:0:7})"
  done
}

restore_kcache() {
  local c f
  c=$(git log --format=%H --diff-filter=A -1 -- ".gpu/kcache/*")
  [ -n "$c" ] || { echo "no kernel cache parked"; return 0; }
  mkdir -p .gpu/kcache && rm -f .gpu/kcache/*
  git show --name-only --format= "$c" -- ".gpu/kcache/*" | while read -r f; do git show "$c:$f" > "$f"; done
  grep -qsx '/.gpu/' .git/info/exclude || echo /.gpu/ >> .git/info/exclude
  echo "kernel cache parked in ${c:0:7} -> .gpu/kcache ($(ls .gpu/kcache | wc -l) parts)"
}

# a park commits: first the records back in the index, if slim.sh took them out for device calls
case "${1:-}" in park|park-unfinished) bash scripts/gpu/slim.sh in ;; esac
case "${1:-}" in
  park) shift; [ "$#" -gt 0 ] || { echo "park needs FILE..." >&2; exit 2; }; park "$@" ;;
  park-unfinished) shift; park_unfinished "$@" ;;
  restore) restore_runs; restore_kcache ;;
  record) [ -f "${2:-}/config.json" ] || { echo "record needs a run folder (with config.json), not '${2:-}'" >&2; exit 2; }
    record "$2" ;;
  *) echo "usage: history.sh park-unfinished [--dry-run] | park FILE... [--keep PATH...] | restore | record RUN" >&2; exit 2 ;;
esac
