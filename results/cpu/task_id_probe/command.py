"""CPU check: does the distilled conditioned student use the task one-hot, or does its height scan
already tell it the terrain? (Issue 7, "no given task id": what a blind student would lose.)

MTL-distill-uncapped_s0 on TASK (default B2 and C2), every env on level LEVEL (default 5), 64
episodes, evaluation seed 0, deterministic actions, no observation noise (the protocol). One rollout
per one-hot given to the student: the true terrain's, each other terrain's, and none (all zeros).
Each step also records the gap between the action under the given one-hot and under the true one on
the same observation (mean over the 12 joints of the squared difference, the distillation label's
unit), averaged over the steps the episodes lived.

    python results/cpu/task_id_probe/command.py OUT.json [TASKS] [LEVEL]
"""

import dataclasses
import json
import sys
import time

import numpy as np
import torch
from tensordict import TensorDict

from newton_go2 import tasks as T
from newton_go2.evaluate.evaluator import evaluate, load_eval_policy
from newton_go2.kernels.terms import obs_dim

STUDENT = "newton_go2/pretrained/MTL-distill-uncapped_s0.pt"
NUM_ENVS = 64  # one episode each
tasks = sys.argv[2].split(",") if len(sys.argv) > 2 else ["B2", "C2"]
level = int(sys.argv[3]) if len(sys.argv) > 3 else 5


class GivenId(torch.nn.Module):
    """The student with its one-hot (the policy group's last columns) replaced by ``given`` (a terrain
    name, or None for zeros); records the squared action gap to the student with the env's own one-hot."""

    def __init__(self, actor, given: str | None, num_envs: int):
        super().__init__()
        self.actor, self.gaps = actor, []
        self.hot = torch.zeros(num_envs, len(T.TERRAIN_IDS))
        if given is not None:
            self.hot[:, T.TERRAIN_IDS.index(given)] = 1.0

    def forward(self, obs):
        x = obs["policy"]
        a_true = self.actor(obs)
        lied = TensorDict({"policy": torch.cat([x[:, : obs_dim(False)], self.hot], 1)}, batch_size=obs.batch_size)
        a = self.actor(lied)
        self.gaps.append(((a - a_true) ** 2).mean(-1).cpu().numpy())
        return a


student = load_eval_policy(STUDENT)
assert student.conditioned and student.obs_dim == obs_dim(True), "the probe needs a conditioned student"
rows = []
for task in tasks:
    for given in (T.TERRAIN_OF_TASK[task], *(t for t in T.TERRAIN_IDS if t != T.TERRAIN_OF_TASK[task]), None):
        t0 = time.perf_counter()
        wrapped = GivenId(student.actor, given, NUM_ENVS)
        r = evaluate(dataclasses.replace(student, actor=wrapped), task, episodes=NUM_ENVS, num_envs=NUM_ENVS,
                     levels=[level], policy_name="MTL-distill-uncapped_s0", checkpoint=STUDENT)  # fmt: skip
        gaps, ep = np.stack(wrapped.gaps), r["episodes"]
        lived = [float(gaps[:steps, env].mean()) for env, steps in zip(ep["env"], ep["steps"])]
        row = {"task": task, "level": level, "given_one_hot": given or "none", "episodes": len(lived),
               "SR": r["summary"]["SR"], "FR": r["summary"]["FR"], "mean_lin_err": r["summary"]["mean_lin_err"],
               "diverged_episodes": r["diverged_episodes"],
               "action_gap_to_true_id": float(np.mean(lived)), "wall_s": round(time.perf_counter() - t0, 1)}  # fmt: skip
        rows.append(row)
        print(json.dumps(row), flush=True)
with open(sys.argv[1], "w") as f:
    json.dump(rows, f, indent=1)
