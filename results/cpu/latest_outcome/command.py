"""CPU check: the auto schedule's success estimate, pooled episodes vs one outcome per env.

The shipped student MTL-distill_s0 acts as in training (observation noise on, actions sampled at
std 0.1) on the MTL env (64 envs, 4 columns x 10 levels, uniform terrain shares, every level cap 4,
curriculum live) for ITERATIONS PPO-length iterations of 24 steps (default 100). Each iteration's log gives the pooled
estimate (``Task/<t>/success_rate`` over the episodes that just finished) and the new one
(``Task/<t>/latest_success_rate``, each env's latest episode). The reference is the per-env mean:
every finished episode is attributed to its env and task, and a task's reference SR is the mean over
its envs of their own success fractions (what the protocol's one-episode-per-env estimates).

    python results/cpu/latest_outcome/command.py OUT.json [ITERATIONS]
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

iterations = int(sys.argv[2]) if len(sys.argv) > 2 else 100
torch.manual_seed(0)
t0 = time.perf_counter()
env = Go2Env(T.MTL, 64, "cpu", seed=0, terrain={"num_rows": 10, "num_cols": 4, "border": 1.0})
env.set_sampling({t: 0.25 for t in T.TERRAIN_IDS}, {T.TASK_OF_TERRAIN[t]: 4 for t in T.TERRAIN_IDS})
policy = load_eval_policy("newton_go2/pretrained/MTL-distill_s0.pt", "cpu")
obs = env.get_observations()
outcomes = defaultdict(list)  # (task, env) -> [1 / 0 per finished episode]
logs = []
for it in range(iterations):
    for _ in range(24):
        with torch.inference_mode():
            mean = policy(obs)
            obs, _, dones, extras = env.step(mean + 0.1 * torch.randn_like(mean))
        done = dones.nonzero().flatten().tolist()
        if done:
            ok, slot = env.latest_success.numpy(), env.latest_slot.numpy()
            for i in done:
                outcomes[(env.task_names[slot[i]], i)].append(int(ok[i]))
    logs.append({"iteration": it, **extras["log"]})
rows = []
for task in env.task_names:
    per_env = [np.mean(v) for (t, _), v in outcomes.items() if t == task]
    n_eps = sum(len(v) for (t, _), v in outcomes.items() if t == task)
    pooled_all = sum(sum(v) for (t, _), v in outcomes.items() if t == task) / max(n_eps, 1)
    late = [r for r in logs if r["iteration"] >= 42]  # after one episode length (the warm-up)
    pooled = [r[f"Task/{task}/success_rate"] for r in late if f"Task/{task}/success_rate" in r]
    latest = [r[f"Task/{task}/latest_success_rate"] for r in late if f"Task/{task}/latest_success_rate" in r]
    rows.append({"task": task, "envs": len(per_env), "episodes": n_eps,
                 "reference_per_env_mean": float(np.mean(per_env)) if per_env else None,
                 "pooled_over_all_episodes": pooled_all,
                 "per_iteration_pooled": {"mean": float(np.mean(pooled)), "std": float(np.std(pooled)),
                                          "iterations_with_episodes": len(pooled)},
                 "per_iteration_latest": {"mean": float(np.mean(latest)), "std": float(np.std(latest)),
                                          "iterations": len(latest)}})  # fmt: skip
    print(rows[-1], flush=True)
out = {"command": f"python results/cpu/latest_outcome/command.py OUT.json {iterations}", "wall_s": round(time.perf_counter() - t0, 1),
       "rows": rows}  # fmt: skip
with open(sys.argv[1], "w") as f:
    json.dump(out, f, indent=1)
print("wall", out["wall_s"], "s")
