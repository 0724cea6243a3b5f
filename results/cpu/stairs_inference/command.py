"""CPU check: does the inferring policy's classifier misread the lowest stairs?

MTL-infer_s0's stairs falls come mostly on levels 0-2 (29 of its 41 on B2, all after 9 s), where
the steps are lowest. B2 under the protocol (deterministic, no observation noise, one episode per
env, evaluation seed 0), once on levels 0-2 and once on levels 5-7, with the share of steps on
which the classifier named each terrain.

    python results/cpu/stairs_inference/command.py OUT.json [NUM_ENVS] [CHECKPOINT]

`output.json`: 90 envs, newton_go2/pretrained/MTL-infer_s0.pt (about 3 min on a 2-core CPU).
"""

import json
import sys
import time

from newton_go2.evaluate.evaluator import evaluate, load_eval_policy

num_envs = int(sys.argv[2]) if len(sys.argv) > 2 else 90
path = sys.argv[3] if len(sys.argv) > 3 else "newton_go2/pretrained/MTL-infer_s0.pt"
policy = load_eval_policy(path)
out = {"checkpoint": path, "task": "B2", "num_envs": num_envs, "cases": []}
for levels in ([0, 1, 2], [5, 6, 7]):
    start = time.time()
    r = evaluate(policy, "B2", episodes=num_envs, num_envs=num_envs, levels=levels)
    case = {"levels": levels, "SR": r["summary"]["SR"], "FR": r["summary"]["FR"],
            "named_share": r["terrain_inference"]["named_share"], "wall_s": round(time.time() - start, 1)}
    print(case, flush=True)
    out["cases"].append(case)
with open(sys.argv[1], "w") as f:
    json.dump(out, f, indent=1)
