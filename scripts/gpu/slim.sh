#!/usr/bin/env bash
# Run HERE (the CPU machine). Every device call carries the whole tree (tracked files and untracked
# ones git does not ignore; 64 MiB a call with what it carries), and the study's records grow with
# every finished run (evaluation JSON, training logs, figures, weights) though no device command
# reads them. `out` leaves them behind: they leave the index (staying on disk, untouched) and
# .git/info/exclude ignores them, so they are neither tracked nor untracked-unignored. It keeps the
# code and the specialists' weights (C2 and the distilled rows start from them). Nothing is deleted
# or committed; `in` puts the index back, and fetch.sh and history.sh run it first. While out, a
# pre-commit hook refuses commits, which would record the records' removal.
#   bash scripts/gpu/slim.sh out | in | status | tree-bytes | carry PATH...
# `carry PATH...` (while out): those records travel after all, back in the index (e.g. the shipped
# MTL*.pt weights that `run.sh eval-held-out` reads); `in` restores the rest as before.
set -euo pipefail
cd "$(git rev-parse --show-toplevel)"
RECORDS=(results docs RESULTS.md 'newton_go2/pretrained/MTL*.pt')  # git pathspecs (globs)
MARK=.gpu/slim.list  # the files taken out (.gpu/ is ignored)
BEGIN='# slim.sh out: the records stay here (bash scripts/gpu/slim.sh in)' END='# slim.sh end'
exclude=$(git rev-parse --git-path info/exclude)
hook=$(git rev-parse --git-path hooks)/pre-commit
mib() { awk '{s += $1} END {printf "%.1f", s / 1048576}'; }
# the bytes of what travels: tracked files and untracked ones git does not ignore (prepare.sh sizes
# its parts by it; || true: a tracked file deleted here does not travel, and stat's complaint must
# not end the script)
tree_bytes() { { git ls-files -z --cached --others --exclude-standard | xargs -0 stat -c %s 2>/dev/null || true; } | awk '{s += $1} END {print s + 0}'; }
tree_mib() { tree_bytes | mib; }
case "${1:-status}" in
  out)
    if [ -f "$MARK" ]; then echo "slim: out already ($(wc -l < "$MARK") files held back)"; exit 0; fi
    changed=$(git status --porcelain -- "${RECORDS[@]}")
    if [ -n "$changed" ]; then
      echo "slim: the records have uncommitted changes; commit them first:" >&2; echo "$changed" >&2; exit 2
    fi
    grep -qsx '/.gpu/' "$exclude" || echo /.gpu/ >> "$exclude"  # the mark stays out of the tree too
    before=$(tree_mib)
    mkdir -p .gpu && git ls-files -- "${RECORDS[@]}" > "$MARK"
    git ls-files -z -- "${RECORDS[@]}" | xargs -0 -r git rm -q --cached --
    { echo "$BEGIN"; for p in "${RECORDS[@]}"; do echo "/$p"; done; echo "$END"; } >> "$exclude"
    if [ ! -e "$hook" ]; then  # installed once, harmless while in
      mkdir -p "$(dirname "$hook")"
      printf '#!/bin/sh\n[ ! -f %s ] || { echo "slim.sh out is on: run bash scripts/gpu/slim.sh in first" >&2; exit 1; }\n' \
        "$MARK" > "$hook" && chmod +x "$hook"
    fi
    echo "slim: $(wc -l < "$MARK") record files held back; the tree that travels: $before -> $(tree_mib) MiB" ;;
  in)
    # acts only while out (the mark, or the exclude block of a checkout that lost .gpu/): the index
    # from HEAD for the record paths, and any record missing on disk from HEAD
    if [ -f "$MARK" ] || grep -qsxF "$BEGIN" "$exclude"; then
      sed -i "\|^$BEGIN\$|,\|^$END\$|d" "$exclude"
      git reset -q HEAD -- "${RECORDS[@]}"
      missing=$(git ls-files --deleted -- "${RECORDS[@]}")
      [ -z "$missing" ] || { echo "$missing" | tr '\n' '\0' | xargs -0 git checkout HEAD --; }
      echo "slim: in ($(git ls-files -- "${RECORDS[@]}" | wc -l) record files tracked; tree $(tree_mib) MiB)"
      rm -f "$MARK"
    fi ;;
  status)
    if [ -f "$MARK" ]; then echo "slim: out ($(wc -l < "$MARK") files held back; tree $(tree_mib) MiB)"
    else echo "slim: in (tree $(tree_mib) MiB; out would hold back $(git ls-files -z -- "${RECORDS[@]}" | xargs -0 stat -c %s | mib) MiB)"; fi ;;
  carry)
    shift; [ -f "$MARK" ] || { echo "slim: in already, everything travels" >&2; exit 0; }
    for p in "$@"; do
      git cat-file -e "HEAD:$p" 2>/dev/null || { echo "slim: $p is not a committed file" >&2; exit 2; }
      git reset -q HEAD -- "$p"
    done
    echo "slim: $# held-back files travel again (tree $(tree_mib) MiB)" ;;
  tree-bytes) tree_bytes ;;
  *) echo "usage: slim.sh out | in | status | tree-bytes | carry PATH... (got '$1')" >&2; exit 2 ;;
esac
