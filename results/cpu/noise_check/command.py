"""CPU check: how much of the gap between the distilled student's training-time success on stairs
(about 0.65 at caps 1-4) and its protocol success (0.89-1.00 on levels 0-4) is observation noise?
The student MTL-distill_s0 and its stairs teacher B2_s0 on B2, every env on level 3, 64 episodes,
evaluation seed 0, deterministic actions, observation noise off (the protocol) and on (training's).

    python results/cpu/noise_check/command.py OUT.json
"""

import json
import sys
import time

from newton_go2.evaluate.evaluator import evaluate

rows = []
for name in ("MTL-distill_s0", "B2_s0"):
    for noise in (False, True):
        t0 = time.perf_counter()
        r = evaluate(f"newton_go2/pretrained/{name}.pt", "B2", episodes=64, num_envs=64, levels=[3], obs_noise=noise,
                     policy_name=name)  # fmt: skip
        s = r["summary"]
        rows.append({"policy": name, "obs_noise": noise, "level": 3, "episodes": s["n_episodes"], "SR": s["SR"],
                     "FR": s["FR"], "wall_s": round(time.perf_counter() - t0, 1)})  # fmt: skip
        print(rows[-1], flush=True)
with open(sys.argv[1], "w") as f:
    json.dump(rows, f, indent=1)
