"""CPU check: where on the gaps does the distilled student part from its teacher?

MTL-distill-uncapped_s0 and its gaps teacher C2_s0 on C2, every env on level LEVEL (default 9, where
the protocol has the student at 0.77 and the teacher at 0.95), 64 episodes, evaluation seed 0,
deterministic actions, no observation noise (the protocol). Two rollouts: the student acts, then the
teacher acts; in both, each step records the gap between the two policies' actions on the same
noise-free observation (the mean over the 12 joints of the squared difference: the label
distillation trains on). Per episode: the mean gap over its whole length, and for failed episodes
over the last 0.5 s (25 policy steps) before the fall and over the steps before that.

    python results/cpu/gap_divergence/command.py OUT.json [LEVEL]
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

STUDENT, TEACHER = "newton_go2/pretrained/MTL-distill-uncapped_s0.pt", "newton_go2/pretrained/C2_s0.pt"
LAST = 25  # policy steps before a fall (0.5 s at 50 Hz)
NUM_ENVS = 64  # one episode each
level = int(sys.argv[2]) if len(sys.argv) > 2 else 9


class Shadowed(torch.nn.Module):
    """Acts with the student or the teacher and records, per step and env, the squared gap between
    the two on the same noise-free observation: the critic group's first 235 columns (what the
    teacher reads), with the gaps one-hot appended for the student (its last segment)."""

    def __init__(self, student, teacher, acting: str, num_envs: int):
        super().__init__()
        self.student, self.teacher, self.acting, self.gaps, self.check = student, teacher, acting, [], 0.0
        self.hot = torch.zeros(num_envs, len(T.TERRAIN_IDS))  # the student's task one-hot, built once
        self.hot[:, T.TERRAIN_IDS.index("gap")] = 1.0

    def forward(self, obs):
        plain = obs["critic"][:, : obs_dim(False)]
        a_t = self.teacher(TensorDict({"policy": plain}, batch_size=obs.batch_size))
        a_s = self.student(TensorDict({"policy": torch.cat([plain, self.hot], 1)}, batch_size=obs.batch_size))
        if self.acting == "student":  # the rebuilt input must be what the env gave the student
            self.check = max(self.check, float((self.student(obs) - a_s).abs().max()))
        self.gaps.append(((a_s - a_t) ** 2).mean(-1).cpu().numpy())
        return a_s if self.acting == "student" else a_t


student, teacher = load_eval_policy(STUDENT), load_eval_policy(TEACHER)
rows = []
for acting, name, policy, path in (("student", "MTL-distill-uncapped_s0", student, STUDENT),
                                   ("teacher", "C2_s0", teacher, TEACHER)):  # fmt: skip
    t0 = time.perf_counter()
    wrapped = Shadowed(student.actor, teacher.actor, acting, NUM_ENVS)
    r = evaluate(dataclasses.replace(policy, actor=wrapped), "C2", episodes=NUM_ENVS, num_envs=NUM_ENVS, levels=[level],
                 policy_name=name, checkpoint=path)  # fmt: skip
    gaps = np.stack(wrapped.gaps)  # (steps, envs)
    ep = r["episodes"]
    ok = np.array(ep["success"])
    whole, last, before = [], [], []
    for env, steps, success in zip(ep["env"], ep["steps"], ep["success"]):
        g = gaps[:steps, env]
        whole.append(float(g.mean()))
        if not success:
            last.append(float(g[-LAST:].mean()))
            before.append(float(g[:-LAST].mean()) if steps > LAST else float("nan"))
    whole = np.array(whole)
    row = {"acting": acting, "policy": name, "level": level, "episodes": len(ok), "SR": r["summary"]["SR"],
           "gap_whole_episode_success": float(whole[ok].mean()) if ok.any() else None,
           "gap_whole_episode_failed": float(whole[~ok].mean()) if (~ok).any() else None,
           "gap_last_0.5s_before_fall": float(np.mean(last)) if last else None,
           "gap_before_that_in_failed": float(np.nanmean(before)) if before else None,
           "fall_times_s": sorted(round(t, 2) for t, o in zip(ep["alive_time_s"], ep["success"]) if not o),
           "max_abs_input_check": wrapped.check if acting == "student" else None,
           "wall_s": round(time.perf_counter() - t0, 1)}  # fmt: skip
    rows.append(row)
    print(json.dumps(row), flush=True)
with open(sys.argv[1], "w") as f:
    json.dump(rows, f, indent=1)
