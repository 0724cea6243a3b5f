"""CPU check: would a higher auto-schedule target have given the gaps more of the training envs?

Replays ``AutoSchedule.update`` on the per-iteration readings a finished run logged
(``sr_latest/<task>`` of its progress.jsonl.gz), with the run's own schedule settings and its resume
(a warm-up restarts where a chunk began), once with the run's target (the replay must reproduce the
logged shares: max |difference| is printed) and once per other target. Counterfactual on the same
readings: a real run at another target would also change the readings; this shows only how the
weighting alone would have split the envs.

    python results/cpu/schedule_replay/command.py docs/training/MTL-distill-uncapped_s0 OUT.json
"""

import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

from newton_go2 import tasks as T
from newton_go2.train.auto_schedule import AutoSchedule
from newton_go2.util import atomic_write_text, read_chunks, read_jsonl

run, out = Path(sys.argv[1]), Path(sys.argv[2])
rows = read_jsonl(run / "progress.jsonl")
if not rows:
    sys.exit(f"no progress.jsonl or progress.jsonl.gz under {run}")
settings = json.loads((run / "config.json").read_text())["schedule"]
starts = {c["first_iteration"] for c in read_chunks(run)}
types = tuple(T.TASK_OF_TERRAIN)
fields = {f.name for f in dataclasses.fields(AutoSchedule)}


def replay(target: float) -> np.ndarray:
    schedule = AutoSchedule(**{**{k: v for k, v in settings.items() if k in fields}, "target": target})
    schedule.start(types)
    shares = []
    for row in rows:
        if row["iteration"] in starts - {0}:
            schedule.since_start = 0  # a resumed chunk waits out its warm-up, as training did
        log = {}
        for task in T.TASK_OF_TERRAIN.values():
            if row.get(f"sr_latest/{task}") is not None:  # logged only when enough envs had an outcome
                log[f"Task/{task}/latest_envs"] = schedule.min_episodes
                log[f"Task/{task}/latest_success_rate"] = row[f"sr_latest/{task}"]
        now, _ = schedule.update(log)  # one update per logged iteration
        shares.append([now[t] for t in types])
    return np.array(shares)


logged = np.array([[row[f"auto/share/{t}"] for t in types] for row in rows])
result = {"run": str(run), "settings": settings, "terrain_types": list(types), "mean_over": "iterations 300-999",
          "logged_mean_shares": logged[300:].mean(0).round(3).tolist(), "targets": {}}  # fmt: skip
for target in sorted({settings["target"], 0.95, 0.97, 1.0}):
    shares = replay(target)
    entry = {"mean_shares": shares[300:].mean(0).round(3).tolist()}
    if target == settings["target"]:
        entry["max_abs_diff_to_logged"] = float(np.abs(shares - logged).max())
    result["targets"][str(target)] = entry
    print(f"target {target}: mean shares {dict(zip(types, entry['mean_shares']))}"
          + (f"  (replay vs logged: max |diff| {entry['max_abs_diff_to_logged']:.2g})" if "max_abs_diff_to_logged" in entry else ""))  # fmt: skip
atomic_write_text(out, json.dumps(result, indent=1) + "\n")
