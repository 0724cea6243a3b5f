"""CPU check: a run beside the same row of another seed at the same iterations, from their logs.

For each row given, the means over the last WINDOW iterations that both seeds have logged (so a run
still in progress is read against the other seed at the same point, not at its end) of the
training-time readings: mean reward, success rate (the pooled training-time rate: observation noise,
sampled actions), terrain level and episode length. No simulation: the numbers are the logs'
(``docs/training/<row>_s<seed>/progress.jsonl.gz``).

    python results/cpu/seed_pairs/command.py OUT.json [ROWS] [SEED_A SEED_B] [WINDOW]
    python results/cpu/seed_pairs/command.py OUT.json A1,A2,B1,B2 0 1 50
"""

import json
import sys
from pathlib import Path

import numpy as np

from newton_go2.util import atomic_write_text, read_jsonl

if len(sys.argv) < 2:
    sys.exit("usage: python results/cpu/seed_pairs/command.py OUT.json [ROWS] [SEED_A SEED_B] [WINDOW]")
out = Path(sys.argv[1])
rows = (sys.argv[2] if len(sys.argv) > 2 else "A1,A2,B1,B2").split(",")
try:
    seeds = [int(s) for s in sys.argv[3:5]] if len(sys.argv) > 4 else [0, 1]
    window = int(sys.argv[5]) if len(sys.argv) > 5 else 50
except ValueError as err:
    sys.exit(f"seeds and window must be whole numbers ({err})")
keys = ("mean_reward", "success_rate", "terrain_level", "mean_episode_length")


def log(row: str, seed: int) -> dict:
    folder = Path("docs/training") / f"{row}_s{seed}"
    rows = {r["iteration"]: r for r in read_jsonl(folder / "progress.jsonl")}
    if not rows:
        sys.exit(f"no progress.jsonl or progress.jsonl.gz under {folder}")
    return rows


report = {"seeds": seeds, "window": window, "rows": []}
print(f"means over the last {window} iterations both seeds logged")
print("row  seed  iterations  " + "  ".join(keys))
for row in rows:
    logs = [log(row, s) for s in seeds]
    end = min(max(lg) for lg in logs)  # the last iteration both reached
    its = range(max(0, end - window + 1), end + 1)
    entry = {"row": row, "iterations": [its.start, its.stop - 1], "by_seed": {}}
    for seed, lg in zip(seeds, logs):
        means = {k: round(float(np.nanmean([lg[i][k] for i in its if i in lg])), 3) for k in keys}
        entry["by_seed"][seed] = means
        print(f"{row:4s} {seed:4d}  {its.start:4d}-{its.stop - 1:4d}   " + "  ".join(f"{means[k]:.3f}" for k in keys))
    report["rows"].append(entry)
atomic_write_text(out, json.dumps(report, indent=1) + "\n")
