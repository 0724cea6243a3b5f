"""CPU check, beside command.py: the seed-1 student in the env it trained in. Its training log read
a success rate of 0.91 on its gap envs over its last 100 iterations (`sr/C2`), the protocol 0.364.

The training env (task MTL: the mixed terrain grid, curriculum live, per-tile commands and
success rule), every env moved to a gap tile (``apply_phase``) on levels 0-4 spread (as the
protocol case of command.py), or on 5-9 with the run's own terrain seed (1), near where its gap
envs played at the end (the checkpoint's saved episodes: 277 envs whose latest episode was on a
gap tile, 0.903 of them successful, most on levels 3-9); deterministic actions; one episode per
env (a success needs the full 20 s, so each env's latest finished episode after 1001 steps is
its first). The rate is the env's own training statistic (`Task/C2/latest_success_rate`), the
one `sr_latest/C2` logs.

    python results/cpu/distill_seed1/training_env.py OUT.json [NUM_ENVS]
"""

import json
import sys
import time

import numpy as np
import torch

from newton_go2 import tasks as T
from newton_go2.env.go2_env import Go2Env
from newton_go2.evaluate.evaluator import load_eval_policy

STUDENTS = {"s1": "newton_go2/pretrained/MTL-distill-uncapped_s1.pt", "s2": "newton_go2/pretrained/MTL-distill-uncapped_s2.pt"}
num_envs = int(sys.argv[2]) if len(sys.argv) > 2 else 100
CASES = [("s1", 0, 0), ("s2", 0, 0), ("s1", 5, 1)]  # student, lowest of its 5 levels, terrain seed
out = {"num_envs": num_envs, "cases": []}
for name, low, env_seed in CASES:
    t0, path = time.perf_counter(), STUDENTS[name]
    policy = load_eval_policy(path)
    env = Go2Env(T.MTL, num_envs, "cpu", seed=env_seed, obs_noise=False)
    env.terrain_level.assign(np.resize(np.arange(low, low + 5, dtype=np.int32), num_envs))
    env.apply_phase(terrain_shares={"gap": 1.0}, level_cap=9)  # every env re-spawned on a gap tile
    assert set(env.env_terrain) == {"gap"}
    env.pop_log()
    obs = env.get_observations()
    with torch.inference_mode():
        for _ in range(env.max_episode_length + 1):
            obs, *_ = env.step(policy(obs))
    log = env.pop_log()
    row = {"student": name, "checkpoint": path, "levels": list(range(low, low + 5)), "terrain_seed": env_seed,
           "latest_success_rate": log["Task/C2/latest_success_rate"], "latest_envs": log["Task/C2/latest_envs"],
           "wall_s": round(time.perf_counter() - t0, 1)}  # fmt: skip
    out["cases"].append(row)
    print(row, flush=True)
    env.close()
with open(sys.argv[1], "w") as f:
    json.dump(out, f, indent=1)
