"""CPU check: how much of the seed's multi-task policy's loss on gaps comes from the spawn yaw?

Every multi-task env trains with the MTL spawn yaw U(-0.2, 0.2) rad, and an env on a gap tile gets
C2's commands (forward 0.4-0.8 m/s, yaw rate within +-0.2 rad/s, no heading control), so in
training the robot meets the pits nearly square on. Protocol C2 spawns with C2's own yaw,
U(-pi, pi) (SPEC.md, "Randomisation"; the seed's evaluation did the same), so most of its
episodes meet the pits at a slant. Each MTL seed plays C2 under the protocol (deterministic, no
observation noise, levels 0-9 spread over the envs, one episode each, evaluation seed 0) twice:
as is, and spawning with the training yaw.

    python results/cpu/spawn_yaw/command.py OUT.json [NUM_ENVS] [CHECKPOINT ...]

CHECKPOINT: the policies to play (default: the three MTL seeds; `output.json` is that default,
`infer_s0.json` is newton_go2/pretrained/MTL-infer_s0.pt, `auto_s0.json` MTL-auto_s0.pt).
"""

import json
import sys
import time

from newton_go2.evaluate.aggregate import summary_row
from newton_go2.evaluate.evaluator import evaluate, load_eval_policy

SPAWNS = {"protocol, yaw U(-pi, pi)": None, "training yaw U(-0.2, 0.2)": {"spawn_yaw_range": 0.2}}
num_envs = int(sys.argv[2]) if len(sys.argv) > 2 else 200
POLICIES = sys.argv[3:] or [f"newton_go2/pretrained/MTL_s{seed}.pt" for seed in (0, 1, 2)]
out = {"num_envs": num_envs, "task": "C2", "cases": []}
for path in POLICIES:
    policy = load_eval_policy(path)
    for spawn, overrides in SPAWNS.items():
        t0 = time.perf_counter()
        r = evaluate(policy, "C2", episodes=num_envs, num_envs=num_envs, task_cfg_overrides=overrides,
                     checkpoint=path)  # fmt: skip
        row = {"checkpoint": path, "spawn": spawn, **summary_row(r), "wall_s": round(time.perf_counter() - t0, 1)}
        out["cases"].append(row)
        print(row, flush=True)
with open(sys.argv[1], "w") as f:
    json.dump(out, f, indent=1)
