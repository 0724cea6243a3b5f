#!/usr/bin/env bash
# How big this session's submission is against the workplace's caps: the diffs of its commits
# added up (256 MiB; a file added and later removed counts twice, so every park of a 7 MB
# checkpoint costs about 17 MB as text) and the commits packed (512 MiB). Over either, the whole
# submission is refused (session 51 lost all of its work so). The diffs are read as git writes
# them with --binary (base85 for binary files), the upper reading of "as text".
#   bash scripts/submission_size.sh [BASE]   (BASE: the last commit that landed, where this session
#       began: a stop submits only the commits after it. With no BASE, the oldest entry of HEAD's
#       reflog, which is that commit only in a new checkout; a checkout kept across sessions reads
#       from further back, an upper bound.)
# Exit 0 under 75 % of both caps, 1 above (a warning: little room is left), 2 over a cap.
# (NG2_CAP_DIFFS_MIB, NG2_CAP_PACK_MIB: other caps, for the tests.)
set -euo pipefail
cd "$(git rev-parse --show-toplevel)"
base=${1:-$(git reflog --format=%H HEAD | tail -1)}
git rev-parse -q --verify "$base^{commit}" > /dev/null || { echo "BASE $base is not a commit" >&2; exit 2; }
n=$(git rev-list --count "$base..HEAD")
diffs=$(git log -p --binary --format= "$base..HEAD" | wc -c)
pack=$(git rev-list --objects "$base..HEAD" | git pack-objects --stdout -q 2> /dev/null | wc -c)
mib() { awk -v b="$1" 'BEGIN {printf "%.1f", b / 1048576}'; }
cap_diffs_mib=${NG2_CAP_DIFFS_MIB:-256} cap_pack_mib=${NG2_CAP_PACK_MIB:-512}
cap_diffs=$((cap_diffs_mib * 1048576)) cap_pack=$((cap_pack_mib * 1048576))
echo "since ${base:0:12}: $n commits; diffs $(mib "$diffs") of $cap_diffs_mib MiB, packed $(mib "$pack") of $cap_pack_mib MiB"
if [ "$diffs" -gt "$cap_diffs" ] || [ "$pack" -gt "$cap_pack" ]; then
  echo "over a cap: this submission would be refused whole (squash parks of the same run, or park less)" >&2; exit 2
fi
if [ $((diffs * 4)) -gt $((cap_diffs * 3)) ] || [ $((pack * 4)) -gt $((cap_pack * 3)) ]; then
  echo "above 75 % of a cap: park nothing more this session" >&2; exit 1
fi
