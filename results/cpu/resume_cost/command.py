"""CPU check: what a resume cost a run, read from its own per-iteration log.

Around each chunk start of the run (``chunks.jsonl``), the mean per window of the per-env latest
success rates (``sr_latest/<task>``), the curriculum's mean level and the schedule's shares, over
the window before the resume, the warm-up after it (one episode length, when only falls can finish)
and the following windows of the same length. No simulation: the numbers are the log's.

    python results/cpu/resume_cost/command.py docs/training/MTL-distill-uncapped_s0 OUT.json
"""

import json
import sys
from pathlib import Path

import numpy as np

from newton_go2.util import atomic_write_text, read_chunks, read_jsonl

if len(sys.argv) != 3:
    sys.exit("usage: python results/cpu/resume_cost/command.py RUN_FOLDER OUT.json")
run, out = Path(sys.argv[1]), Path(sys.argv[2])
rows = {r["iteration"]: r for r in read_jsonl(run / "progress.jsonl")}
if not rows or not (run / "config.json").is_file():
    sys.exit(f"no progress log and config.json under {run}")
config = json.loads((run / "config.json").read_text())
warmup = config["schedule"]["warmup"]  # one episode length in iterations, as training set it
keys = sorted({k for r in rows.values() for k in r if k.startswith(("sr_latest/", "auto/share/"))})
keys.append("terrain_level")
resumes = [c["first_iteration"] for c in read_chunks(run)][1:]
last = max(rows)
report = {"run": str(run), "warmup_iterations": warmup, "resumes": []}
for start in resumes:
    edges = [start - warmup, start] + [start + k * warmup for k in range(1, 6)]
    windows = []
    for a, b in zip(edges, edges[1:]):
        if a > last:
            break
        seg = [rows[i] for i in range(a, min(b, last + 1)) if i in rows]
        windows.append({"iterations": [a, min(b, last + 1) - 1],
                        **{k: round(float(np.mean([r[k] for r in seg if r.get(k) is not None])), 3) for k in keys}})
    report["resumes"].append({"first_iteration": start, "windows": windows})
    print(f"resume at {start} (warm-up {warmup} iterations)")
    print("  iterations  " + "  ".join(k.split("/")[-1] + ("*" if k.startswith("auto") else "") for k in keys))
    for w in windows:
        print(f"  {w['iterations'][0]:4d}-{w['iterations'][1]:4d}  " + "  ".join(f"{w[k]:.3f}" for k in keys))
print("(* = the schedule's share of that terrain type)")
atomic_write_text(out, json.dumps(report, indent=1))
