#!/usr/bin/env bash
# Where the study stands: for every row of scripts/rows.sh and seed, the iterations trained (from
# the committed per-iteration log docs/training/<ROW>_s<SEED>/progress.jsonl.gz, or logs/ when only
# that exists here), the cards and chunks it ran in, and which of the five tasks are evaluated
# (results/gpu/<ROW>_s<SEED>/<task>.json), then the device command that moves it on (with the run
# folder to carry, or a reminder to restore it from git history first).
#   bash scripts/status.sh [SEEDS]      (default: 0 1 2)
set -euo pipefail
cd "$(git rev-parse --show-toplevel)"
source scripts/rows.sh
seeds=${1:-0 1 2}
printf "%-21s %-4s %-11s %-28s %-15s %s\n" row seed trained cards evaluated next
for row in $ROWS; do
  for seed in $seeds; do
    # C2 refuses to start while its seed's A2 is half trained; its task and 1500 iterations hold all the same
    row_train_args "$row" "$seed" 2> /dev/null || args=()
    run="${row}_s$seed"
    max=1500 sched=
    for ((i = 0; i < ${#args[@]}; i++)); do
      case "${args[i]}" in --max-iterations) max=${args[i + 1]} ;; --schedule) sched=${args[i + 1]} ;; esac
    done
    case "$sched" in auto*|"") ;; *)  # a phase schedule: its phases' total
      max=$(python3 -c "from newton_go2.train.schedule import load_schedule; print(load_schedule('$sched').total_iterations)") ;;
    esac
    dir=docs/training/$run; [ -f "$dir/config.json" ] || dir=logs/$task/$run  # the committed record, else logs/
    python3 - "$dir" "results/gpu/$run" "$row" "$seed" "$max" "logs/$task/$run" <<'PY'
import json
import sys
from pathlib import Path
from newton_go2.util import iterations_done, run_cards
run, res, row, seed, max_it = Path(sys.argv[1]), Path(sys.argv[2]), sys.argv[3], sys.argv[4], int(sys.argv[5])
local = Path(sys.argv[6])  # the run folder a resume carries to the device
its = iterations_done(run)
cards = " + ".join(c.replace("NVIDIA ", "") for c in run_cards(run)) or "-"
done = [t for t in ("A1", "A2", "B1", "B2", "C2") if (res / f"{t}.json").is_file()]
if its >= max_it and len(done) == 5:
    nxt = "-"
elif its >= max_it:
    nxt = f"run.sh eval {row} {seed}"
else:
    nxt = f"run.sh train {row} {seed}" + (" (after A2)" if row == "C2" and its == 0 and iterations_done(f"docs/training/A2_s{seed}") < 1500 else "")
    if row.startswith("MTL-distill") and its == 0:  # the distilled rows need their teachers
        missing = [t for t in ("A2", "B1", "B2", "C2") if not Path(f"newton_go2/pretrained/{t}_s{seed}.pt").is_file()]
        nxt += f" (after {', '.join(missing)})" if missing else ""
    if row.endswith("-long") and its == 0:  # goes on from its base row's finished run (row_extend)
        base = Path(f"docs/training/{row.removesuffix('-long')}_s{seed}")
        base_done = (base / "config.json").is_file() and iterations_done(base) >= json.loads((base / "config.json").read_text())["max_iterations"]
        nxt += "" if base_done else f" (after {row.removesuffix('-long')})"
    if its > 0:  # a resume needs the run folder: here, or parked in git history
        nxt += f" (carry {local})" if any(local.glob("model_*.pt")) else " (history.sh restore first)"
print(f"{row:21s} {seed:4s} {f'{its}/{max_it}':11s} {cards[:28]:28s} {(','.join(done) or '-'):15s} {nxt}")
PY
  done
done
