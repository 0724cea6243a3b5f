#!/usr/bin/env bash
# CPU smoke (not protocol numbers): two shipped terrain-inferring policies on the four held-out terrains,
# 20 envs spread over levels 0-9 (2 a level), one episode each, shortened to 4 s (200 policy steps).
# What their classifiers name each unseen ground is in each result's terrain_inference.named_share.
#   bash results/cpu/held_out_smoke/command.sh OUT_DIR
set -euo pipefail
out=${1:?OUT_DIR}
for p in MTL-infer-yaw-long_s0 MTL-infer_s0; do
  newton-go2 eval --checkpoint "newton_go2/pretrained/$p.pt" --policy-name "${p%_s*}" --task C1,H1,H2,H3 \
    --episodes 20 --num-envs 20 --episode-length-s 4 --device cpu --out "$out" --quiet
done
