"""CPU check: what does the auto schedule read on gaps just after it raises their level cap?

In every auto-schedule run the gap cap climbs in a saw-tooth: it rises one level when the success
reading is above the target (0.9), the reading then drops to 0.2-0.6 and one or two cap changes
later the cap is two levels lower (`docs/training/MTL-infer_s0`, `MTL-auto_s0`,
`MTL-infer-yaw_s*`: `auto/cap/C2`, `sr_latest/C2`). Is the drop the policy failing on the new
level, or the reading? A success needs a whole episode (20 s, 42 iterations) on the new level
while a fall shows within seconds, so for a while after a rise the latest outcomes of the envs
moved up are mostly falls.

A checkpoint (frozen; observation noise on, actions sampled at its own learned std, as in training)
plays its own training env (64 envs on the training terrain, the curriculum live from level 9 for
every env, so every env starts at the cap as most do in training) with all terrain share on gaps:
HOLD iterations of 24 steps at gap cap CAP, then the cap one higher for AFTER iterations. Each
iteration's `Task/C2/latest_success_rate` (what the schedule reads) is logged beside the success of
the episodes by the level they started on (the reference), and the reading is run through the
schedule's fast average (factor 0.7) to show what it judges at the two cap changes after the rise
(42 and 84 iterations later; it lowers the cap below 0.6).

    python results/cpu/cap_step/command.py OUT.json [CAP] [HOLD] [AFTER] [CHECKPOINT]

CHECKPOINT defaults to newton_go2/pretrained/MTL-infer_s0.pt (`infer_s0_cap2to3.json`);
`infer_yaw_s0_1335_cap2to3.json` is logs/MTL-infer-yaw/MTL-infer-yaw_s0/model_1335.pt, parked in
git history ed7d915 (`bash scripts/gpu/history.sh restore` brings it back).
"""

import json
import sys
import time
from collections import defaultdict

import numpy as np
import torch

from newton_go2 import tasks as T
from newton_go2.env.go2_env import Go2Env
from newton_go2.evaluate.evaluator import load_eval_policy
from newton_go2.train.auto_schedule import AutoSchedule

cap = int(sys.argv[2]) if len(sys.argv) > 2 else 2
hold = int(sys.argv[3]) if len(sys.argv) > 3 else 100
after = int(sys.argv[4]) if len(sys.argv) > 4 else 130
path = sys.argv[5] if len(sys.argv) > 5 else "newton_go2/pretrained/MTL-infer_s0.pt"
torch.manual_seed(0)
t0 = time.perf_counter()
policy = load_eval_policy(path, "cpu")
std = policy.actor.state_dict()["distribution.log_std_param"].exp()  # the exploration noise of training
# the policy's own training env and terrain (a small border walks robots off the grid)
env = Go2Env(T.load_task(policy.task), 64, "cpu", seed=0)
env.terrain_level.assign(np.full(env.num_envs, 9, np.int32))
shares = {t: float(t == "gap") for t in T.TERRAIN_IDS}
env.set_sampling(shares, {"C2": cap})
obs = env.get_observations()
by_level = defaultdict(list)  # (phase, start level) -> [1 / 0 per finished gap episode]
timeline = []
for it in range(hold + after):
    phase = "hold" if it < hold else "after"
    if it == hold:
        env.set_sampling(shares, {"C2": cap + 1})
    for _ in range(24):
        start = env.start_level.numpy().copy()  # the level each running episode began on
        with torch.inference_mode():
            mean = policy(obs)
            obs, _, dones, extras = env.step(mean + std * torch.randn_like(mean))
        done = dones.nonzero().flatten().tolist()
        if done:
            ok, slot = env.latest_success.numpy(), env.latest_slot.numpy()
            for i in done:
                if env.task_names[slot[i]] == "C2":
                    by_level[(phase, int(start[i]))].append(int(ok[i]))
    log = extras["log"]
    timeline.append({"iteration": it, "cap": cap + (it >= hold), "latest_success_rate": log.get("Task/C2/latest_success_rate"),
                     "latest_envs": log.get("Task/C2/latest_envs"), "played_level": log["Curriculum/played_level"]})  # fmt: skip

fast = AutoSchedule().fast
sr_fast, judged = None, {}
for row in timeline:
    sr = row["latest_success_rate"]
    if sr is not None:
        sr_fast = sr if sr_fast is None else fast * sr_fast + (1 - fast) * sr
    row["sr_fast"] = sr_fast
    since = row["iteration"] - hold
    if since in (0, 42, 84):
        judged[f"{since} iterations after the rise"] = sr_fast
reference = {f"{phase}, start level {lvl}": {"episodes": len(v), "success": float(np.mean(v))}
             for (phase, lvl), v in sorted(by_level.items())}  # fmt: skip
out = {"command": f"python results/cpu/cap_step/command.py OUT.json {cap} {hold} {after} {path}", "checkpoint": path,
       "task": policy.task, "iteration": policy.iteration,
       "cap_before": cap, "cap_after": cap + 1, "reference_by_start_level": reference, "sr_fast_at_judgements": judged,
       "wall_s": round(time.perf_counter() - t0, 1), "timeline": timeline}  # fmt: skip
print(json.dumps({k: v for k, v in out.items() if k != "timeline"}, indent=1))
print(" ".join(f"{r['iteration']}:{r['cap']}/{(r['latest_success_rate'] or 0):.2f}/{(r['sr_fast'] or 0):.2f}"
               for r in timeline[hold - 10 :: 5]))  # fmt: skip
with open(sys.argv[1], "w") as f:
    json.dump(out, f, indent=1)
