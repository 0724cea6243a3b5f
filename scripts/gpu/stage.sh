#!/usr/bin/env bash
# Run ON THE GPU MACHINE, one device call per part made by scripts/gpu/prepare.sh:
#   bash scripts/gpu/stage.sh .gpu/sNN        (carry [".gpu/sNN"])
# Keeps each part in /tmp/ng2_stack (the machine keeps /tmp while it stays warm); once all are
# there it unpacks the GPU stack into /tmp/site (../shared/gpu's own stage.sh does that), adds the
# pure-Python extras to it and restores the kernel cache, so later calls need carry only run folders.
set -euo pipefail
part=${1:?a part folder, e.g. .gpu/s01}
if [ -f /tmp/ng2_stack/ready ] && [ -f /tmp/site/env.sh ]; then echo "gpu stack: ready (/tmp/site)"; exit 0; fi
store=/tmp/ng2_stack/$(cat "$part/id")  # a packing's own folder: parts of another prepare.sh never mix in
mkdir -p "$store"
cp -n "$part"/stack.part-* "$store"/
n=$(cat "$part/count"); have=$(ls "$store"/stack.part-* | wc -l)
if [ "$have" -lt "$n" ]; then echo "gpu stack: $have of $n parts staged"; exit 0; fi
cat "$store"/stack.part-* | tar xf - -C "$store"
mkdir -p /tmp/stage && cp -n "$store"/p[123]/*.xz* /tmp/stage/
bash "$store/p1/stage.sh"  # unpacks into /tmp/site and checks the imports
cp -rn "$store"/extra/* /tmp/site/
if [ -d "$store/kcache" ]; then NG2_KCACHE="$store/kcache" bash scripts/gpu/run.sh restore-cache; fi
touch /tmp/ng2_stack/ready
rm -f "$store"/stack.part-*  # the unpacked copies stay; the machine's disk is not the limit
