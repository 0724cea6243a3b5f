"""CPU check: on which gap levels does an inferring policy's classifier call gaps something else?

MTL-infer-yaw-long_s2 walks gaps at 0.973 (protocol, GPU) while its classifier names gaps on only
0.688 of the C2 steps (stairs on the rest); seed 0 names them on 0.980. C2 under the protocol
(deterministic, no observation noise, one episode per env, evaluation seed 0), the envs spread over
levels 0-9, with the share of each level's steps on which the classifier named gaps
(``terrain_inference.accuracy_by_level``).

    python results/cpu/gap_inference/command.py OUT.json [NUM_ENVS] [CHECKPOINT ...]

`output.json`: 100 envs (10 a level), the three shipped MTL-infer-yaw-long seeds and
MTL-infer-yaw_s2 (about 1.5 min each on a 2-core CPU).
"""

import argparse
import json
import time
from pathlib import Path

from newton_go2.evaluate.evaluator import evaluate, load_eval_policy
from newton_go2.util import atomic_write_text

SHIPPED = ("MTL-infer-yaw-long_s0", "MTL-infer-yaw-long_s1", "MTL-infer-yaw-long_s2", "MTL-infer-yaw_s2")
cli = argparse.ArgumentParser(description=__doc__.splitlines()[0])
cli.add_argument("out", metavar="OUT.json", type=Path)
cli.add_argument("num_envs", metavar="NUM_ENVS", type=int, nargs="?", default=100)
cli.add_argument("paths", metavar="CHECKPOINT", nargs="*", default=[f"newton_go2/pretrained/{n}.pt" for n in SHIPPED])
args = cli.parse_args()
out = {"task": "C2", "num_envs": args.num_envs, "cases": []}
for path in args.paths:
    start = time.time()
    r = evaluate(load_eval_policy(path), "C2", episodes=args.num_envs, num_envs=args.num_envs)
    inference = r["terrain_inference"]
    case = {"checkpoint": path, "iteration": r["iteration"], "SR": r["summary"]["SR"],
            "named_share": inference["named_share"], "accuracy_by_level": inference["accuracy_by_level"],
            "wall_s": round(time.time() - start, 1)}  # fmt: skip
    print(f"{path}: SR {case['SR']:.3f}, gaps named {case['named_share']['gap']:.3f}; by level "
          + " ".join(f"{v:.2f}" for v in case["accuracy_by_level"].values()), flush=True)
    out["cases"].append(case)
written = atomic_write_text(args.out, json.dumps(out, indent=1) + "\n")
print(f"-> {written}")
