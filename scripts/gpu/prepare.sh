#!/usr/bin/env bash
# Run HERE (the CPU machine) once per checkout, and again whenever the tree has grown, before the
# staging calls (after `bash scripts/gpu/slim.sh out`, which leaves the study's records behind).
# Packs what a bare GPU machine needs into as few device calls as fit:
# the GPU stack of ../shared/gpu (p1-p3: warp, newton, mujoco, usd-core, rsl-rl, ...), the
# pure-Python packages it lacks (newton-usd-schemas, pyvers, cloudpickle) and the kernel cache
# (.gpu/kcache, if any: it first runs `scripts/gpu/history.sh restore`, which also brings back the
# unfinished runs' folders under logs/ for the training calls to carry) go into one
# tar stream, cut into parts .gpu/s01, .gpu/s02, ... each as large as a call can carry beside
# the tree (every call carries the whole tree: 64 MiB in all). It prints the calls to make.
#   bash scripts/gpu/prepare.sh [MARGIN_MIB]     (default margin 3 MiB, for files that change meanwhile)
set -euo pipefail
cd "$(git rev-parse --show-toplevel)"
margin_mib=${1:-3}
grep -qsx '/.gpu/' .git/info/exclude || echo /.gpu/ >> .git/info/exclude
bash scripts/gpu/history.sh restore  # a new checkout: unfinished runs and the kernel cache from git history
shared=$(cd ../shared/gpu && pwd)
mkdir -p .gpu/extra
for pkg in newton_usd_schemas pyvers cloudpickle; do
  src=$(python3 -c "import $pkg, os; print(os.path.dirname($pkg.__file__))")
  rm -rf ".gpu/extra/$pkg" && cp -r "$src" .gpu/extra/
done
tree=$(bash scripts/gpu/slim.sh tree-bytes)  # what travels with every call (slim.sh leaves the records behind)
part=$((64 * 1024 * 1024 - tree - margin_mib * 1024 * 1024))
[ "$part" -gt $((8 * 1024 * 1024)) ] || { echo "the tree ($tree bytes) leaves under 8 MiB a call for the stack" >&2; exit 2; }
rm -rf .gpu/s[0-9]* .gpu/stack.part-*
extra=(extra); [ -d .gpu/kcache ] && ls .gpu/kcache/kcache.tar.xz.part-* > /dev/null 2>&1 && extra+=(kcache)
tar cf - --exclude=__pycache__ -C "$shared" p1 p2 p3 -C "$PWD/.gpu" "${extra[@]}" | split -b "$part" -d -a 2 - .gpu/stack.part-
n=$(ls .gpu/stack.part-* | wc -l)
id=$(cat .gpu/stack.part-* | sha256sum | cut -c1-12)  # parts of one packing only are joined there
i=0
for p in .gpu/stack.part-*; do
  i=$((i + 1)); d=$(printf ".gpu/s%02d" "$i")
  mkdir -p "$d" && mv "$p" "$d/" && echo "$n" > "$d/count" && echo "$id" > "$d/id"
done
echo "tree $((tree / 1024 / 1024)) MiB; stack + ${extra[*]} in $n parts of at most $((part / 1024 / 1024)) MiB"
# the records (results, logs, figures, multi-task weights) need not travel: slim.sh out leaves them
# here, and larger parts (fewer staging calls) and more carried runs fit; prepare again after it
st=$(bash scripts/gpu/slim.sh status)
case "$st" in "slim: in"*) st="$st: bash scripts/gpu/slim.sh out, then prepare again (fetch.sh puts them back: fetch after the last call)" ;; esac
echo "$st"
for ((i = 1; i <= n; i++)); do
  d=$(printf ".gpu/s%02d" "$i")
  echo "call $i: carry [\"$d\"]  command: bash scripts/gpu/stage.sh $d$([ "$i" = "$n" ] && echo ' && bash scripts/gpu/run.sh kcache-check')"
done
sha=$(git rev-parse --short=12 HEAD)
# the packed cache served every kernel in session 58: the last staging call can train at once, its
# cache coming back beside the runs (NG2_EXPORT_CACHE), which saves a call of start-up and transfers
echo "  or train in call $n: bash scripts/gpu/stage.sh $(printf ".gpu/s%02d" "$n") && NG2_EXPORT_CACHE=1 NG2_GIT_SHA=$sha" \
  "bash scripts/gpu/run.sh train-many 240 ROW:SEED ...   (carrying the runs listed 'with call $n' below)"
# a take-back loses a whole call: short training chunks, sent back to back while the machine is warm
echo "then, one call per chunk: NG2_GIT_SHA=$sha bash scripts/gpu/run.sh train-many 240 ROW:SEED ..."
# on an H200 a run without the terrain classifier trains as fast alone as two together (scripts/gpu/rates.py)
echo "  or runs one after another, each alone: NG2_GIT_SHA=$sha bash scripts/gpu/run.sh train-seq 500 ROW:SEED ..."
# a fresh machine has no run folders: the first chunk that resumes a run carries it (at most 8 paths a call)
source scripts/rows.sh
runs=()
for d in logs/*/*/; do
  d=${d%/}; ls "$d"/model_*.pt > /dev/null 2>&1 && ! run_finished "$d" && runs+=("$d")
done
if [ "${#runs[@]}" -gt 0 ]; then
  echo "  unfinished runs here ($(du -scm "${runs[@]}" | tail -1 | cut -f1) MiB beside the tree): on a fresh machine" \
    "the first chunk of each carries its folder; they fit the calls so (beside the tree):"
  # largest first, each call filled in turn: the last staging call has what its part leaves, later calls a whole part
  room=$((part - $(du -sb "$(printf ".gpu/s%02d" "$n")" | cut -f1))); group=(); where="with call $n"
  while read -r size d; do
    if [ "$size" -gt "$room" ] || [ "${#group[@]}" -ge 7 ]; then
      [ "${#group[@]}" -gt 0 ] && echo "    $where: [$(printf '"%s", ' "${group[@]}" | sed 's/, $//')]"
      group=(); room=$part; where="a later call"
    fi
    group+=("$d"); room=$((room - size))
  done < <(du -sb "${runs[@]}" | sort -rn)
  echo "    $where: [$(printf '"%s", ' "${group[@]}" | sed 's/, $//')]"
fi
