#!/usr/bin/env bash
# CPU check before the GPU runs of issue 7: the distilled student with the auto schedule's per-task
# level caps (row MTL-distill) against the same without caps (row MTL-distill-uncapped) and without
# caps and without the one-hot (row MTL-distill-blind), same seed, envs, teachers (the shipped seed-0
# specialists) and budget; then each evaluated on stairs and gaps by the protocol.
# Usage: bash results/cpu/uncapped_check/command.sh OUT [ITERATIONS] [EPISODES] [ARMS]
#   ARMS: names out of "auto auto-uncapped blind-uncapped" (default all; about 8 min each)
set -euo pipefail
out=${1:?OUT folder}; its=${2:-200}; eps=${3:-64}; arms=${4:-auto auto-uncapped blind-uncapped}
teachers=$(for t in A2 B1 B2 C2; do printf '%s=newton_go2/pretrained/%s_s0.pt,' $t $t; done); teachers=${teachers%,}
for arm in $arms; do
  case $arm in
    auto) task=MTL schedule=auto ;;
    auto-uncapped) task=MTL schedule=auto-uncapped ;;
    blind-uncapped) task=MTL-blind schedule=auto-uncapped ;;
    *) echo "unknown arm $arm" >&2; exit 2 ;;
  esac
  /usr/bin/time -f "$arm train wall %e s" python3 -m newton_go2 train --task $task --num-envs 64 \
    --max-iterations "$its" --schedule $schedule --distill-from "$teachers" --device cpu --seed 0 \
    --log-root "$out/logs" --run-name "$arm" --quiet
  for t in B2 C2; do
    python3 -m newton_go2 eval --checkpoint "$out/logs/$task/$arm" --policy-name "$arm" --task $t \
      --episodes "$eps" --num-envs "$eps" --device cpu --out "$out/eval" --quiet
  done
done
python3 - "$out" <<'PY'
import json, sys
from pathlib import Path
out = Path(sys.argv[1])
for run in sorted((out / "logs").glob("*/*")):
    s = run.name
    rows = [json.loads(l) for l in (run / "progress.jsonl").read_text().splitlines()]
    last = rows[-50:]
    keys = sorted(k for k in rows[-1] if "level" in k or k.startswith("auto/cap"))
    print(s, "mean of the last 50 iterations:", {k: round(sum(r.get(k, 0) for r in last) / len(last), 2) for k in keys})
    for t in ("B2", "C2"):
        d = json.loads((out / "eval" / f"{s}_s0" / f"{t}.json").read_text())
        by = {}
        for level, ok in zip(d["episodes"]["level"], d["episodes"]["success"]):
            by.setdefault(level, []).append(ok)
        print(f"  {t}: SR {d['summary']['SR']:.3f} over {d['episodes_requested']} episodes; by level "
              + " ".join(f"{lv}:{sum(v) / len(v):.2f}" for lv, v in sorted(by.items())))
PY
