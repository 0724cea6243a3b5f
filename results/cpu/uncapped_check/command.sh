#!/usr/bin/env bash
# CPU check before the GPU runs of issue 7: the distilled student with the auto schedule's per-task
# level caps (row MTL-distill) against the same without caps (row MTL-distill-uncapped), same seed,
# envs, teachers (the shipped seed-0 specialists) and budget; then each evaluated on stairs and gaps.
# Usage: bash results/cpu/uncapped_check/command.sh OUT [ITERATIONS] [EPISODES]   (about 15 min)
set -euo pipefail
out=${1:?OUT folder}; its=${2:-200}; eps=${3:-64}
teachers=$(for t in A2 B1 B2 C2; do printf '%s=newton_go2/pretrained/%s_s0.pt,' $t $t; done); teachers=${teachers%,}
for schedule in auto auto-uncapped; do
  /usr/bin/time -f "$schedule train wall %e s" python3 -m newton_go2 train --task MTL --num-envs 64 \
    --max-iterations "$its" --schedule $schedule --distill-from "$teachers" --device cpu --seed 0 \
    --log-root "$out/logs" --run-name "$schedule" --quiet
done
for schedule in auto auto-uncapped; do
  for task in B2 C2; do
    python3 -m newton_go2 eval --checkpoint "$out/logs/MTL/$schedule" --policy-name "$schedule" --task $task \
      --episodes "$eps" --num-envs "$eps" --device cpu --out "$out/eval" --quiet
  done
done
python3 - "$out" <<'PY'
import json, sys
from pathlib import Path
out = Path(sys.argv[1])
for s in ("auto", "auto-uncapped"):
    rows = [json.loads(l) for l in (out / "logs/MTL" / s / "progress.jsonl").read_text().splitlines()]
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
