"""Replay a distilled student from its full training checkpoint: the training env rebuilt and
every env's episode restored (``restore_episodes``, as a resumed run goes on), the auto schedule's
terrain shares and caps of that checkpoint, observation noise on; the student acts, nothing
learns. Each policy step's outcomes are read with the env's own training statistics, once an
iteration (24 steps), per task: the rates `sr/<task>` and `sr_latest/<task>` of the training log.

Why (RESULTS.md, the distilled student's seeds 1 and 2): MTL-distill-uncapped_s1 logged 0.90 on
its gap envs at the end of training, and reads 0.36-0.40 in the protocol and in a fresh training
env. Replayed as it acted in training (actions sampled with its std) and with its mean action,
does it keep 0.90 when it goes on from its own saved states?

    python results/cpu/student_replay/command.py CHECKPOINT OUT.json [DEVICE] [ITERATIONS]

CHECKPOINT: a run's model_<it>.pt with its saved episodes, e.g. the seed-1 student's, parked in
git history (`git show 5be1214:logs/MTL/MTL-distill-uncapped_s1/model_999.pt > model_999.pt`;
4096 envs: a GPU's work). DEVICE: cpu (default) or cuda:0. ITERATIONS: 42 by default (one episode
length).
"""

import json
import sys
import time

import torch

from newton_go2 import tasks as T
from newton_go2.env.go2_env import Go2Env
from newton_go2.evaluate.evaluator import load_eval_policy

STEPS_PER_ITERATION = 24  # the PPO and distillation rollout length
path, out_path = sys.argv[1], sys.argv[2]
device = sys.argv[3] if len(sys.argv) > 3 else "cpu"
iterations = int(sys.argv[4]) if len(sys.argv) > 4 else 42
infos = torch.load(path, map_location="cpu", weights_only=False)["infos"]  # restore_episodes reads host arrays
if "episodes" not in infos or "auto_schedule" not in infos:
    raise SystemExit(f"{path}: no saved episodes or auto schedule to go on from")
out = {"checkpoint": path, "device": device, "num_envs": infos["num_envs"], "iterations": iterations,
       "shares": infos["auto_schedule"]["shares"], "caps": infos["auto_schedule"]["caps"], "modes": {}}  # fmt: skip
for mode in ("sampled", "mean"):
    t0 = time.perf_counter()
    policy = load_eval_policy(path, device)
    std = torch.exp(policy.actor.distribution.log_std_param) if mode == "sampled" else None  # its training std
    env = Go2Env(T.load_task(infos["task"]), infos["num_envs"], device, infos["seed"])
    env.set_sampling(infos["auto_schedule"]["shares"], infos["auto_schedule"]["caps"])
    env.restore_curriculum(infos["env_state"])
    env.restore_episodes(infos["episodes"])
    torch.manual_seed(0)
    obs, log_rows = env.get_observations(), []
    with torch.inference_mode():
        for it in range(iterations):
            for _ in range(STEPS_PER_ITERATION):
                action = policy(obs)
                obs, _, _, extras = env.step(action if std is None else action + std * torch.randn_like(action))
            log = extras.get("log") or env.pop_log()  # the env pops its own log every log_interval steps
            log_rows.append({k.split("/", 1)[1]: v for k, v in log.items() if k.startswith("Task/")
                             and k.endswith(("/success_rate", "/latest_success_rate", "/episodes"))})  # fmt: skip
    env.close()
    out["modes"][mode] = {"per_iteration": log_rows, "last": log_rows[-1], "wall_s": round(time.perf_counter() - t0, 1)}
    print(mode, {k: round(v, 3) for k, v in log_rows[-1].items()}, flush=True)
with open(out_path, "w") as f:
    json.dump(out, f, indent=1)
