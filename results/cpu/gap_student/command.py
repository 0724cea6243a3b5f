"""CPU check: where does the distilled student fall on gaps, and how far is it from its teacher
there? (Issue 7: MTL-distill-uncapped_s0 reads C2 0.899 against the C2 specialists' 0.966.)

Plays MTL-distill-uncapped_s0 on C2 with the evaluation protocol (deterministic actions, no
observation noise, levels 0-9 spread over the envs, one episode each, evaluation seed 0) and at
every step also asks its C2 teacher (C2_s0, the 235 observations without the one-hot) for its
action on the same observation. Per episode: the mean squared action gap student-teacher (over the
12 joints, the distillation loss's unit) over its life, its first 0.5 s, each 0.5 s of its last 2 s
and the life before them, and when it ended.

    python results/cpu/gap_student/command.py OUT.json [NUM_ENVS]
"""

import dataclasses
import json
import sys
import time

import numpy as np
import torch
from tensordict import TensorDict

from newton_go2.evaluate.evaluator import evaluate, load_eval_policy
from newton_go2.kernels.terms import obs_dim

STUDENT = "newton_go2/pretrained/MTL-distill-uncapped_s0.pt"
TEACHER = "newton_go2/pretrained/C2_s0.pt"  # the student's C2 teacher (rows.sh: teachers of its seed)
num_envs = int(sys.argv[2]) if len(sys.argv) > 2 else 200
LAST_S = 0.5


class BesideTeacher(torch.nn.Module):
    """The student as it acts, recording each step's squared action gap to the teacher."""

    def __init__(self, student, teacher):
        super().__init__()
        self.student, self.teacher, self.gaps = student, teacher, []

    def forward(self, obs):
        a = self.student(obs)
        x = obs["policy"][:, : obs_dim(False)]  # the one-hot is the policy group's last columns
        a_t = self.teacher(TensorDict({"policy": x}, batch_size=obs.batch_size))
        self.gaps.append(((a - a_t) ** 2).mean(-1).cpu().numpy())
        return a


student, teacher = load_eval_policy(STUDENT), load_eval_policy(TEACHER)
assert student.conditioned and not teacher.conditioned and teacher.obs_dim == obs_dim(False)
t0 = time.perf_counter()
wrapped = BesideTeacher(student.actor, teacher.actor)
r = evaluate(dataclasses.replace(student, actor=wrapped), "C2", episodes=num_envs, num_envs=num_envs,
             policy_name="MTL-distill-uncapped_s0", checkpoint=STUDENT)  # fmt: skip
gaps, ep = np.stack(wrapped.gaps), r["episodes"]
dt = 0.02
last = int(round(LAST_S / dt))
rows = []
for env, steps, failed, success, level, alive in zip(ep["env"], ep["steps"], ep["failed"], ep["success"], ep["level"],
                                                     ep["alive_time_s"]):  # fmt: skip
    g = gaps[:steps, env]
    rows.append({"env": int(env), "level": int(level), "failed": bool(failed), "success": bool(success),
                 "alive_time_s": float(alive), "gap_life": float(g.mean()), "gap_first_0.5s": float(g[:last].mean()),
                 "gap_last_0.5s": float(g[-last:].mean()),
                 # the 0.5 s windows of the last 2 s, oldest first, and the life before them
                 "gap_windows_last_2s": [float(g[max(len(g) - k * last, 0): len(g) - (k - 1) * last].mean())
                                         if len(g) > (k - 1) * last else None for k in (4, 3, 2, 1)],
                 "gap_before_last_2s": float(g[: -4 * last].mean()) if len(g) > 4 * last else None})


def mean(xs):
    return float(np.mean(xs)) if xs else None


fell = [x for x in rows if x["failed"]]
summary = {
    "student": STUDENT, "teacher": TEACHER, "task": "C2", "episodes": len(rows), "SR": r["summary"]["SR"],
    "FR": r["summary"]["FR"], "falls": len(fell), "falls_in_first_5_s": sum(x["alive_time_s"] < 5 for x in fell),
    "gap_life_mean": {"fell": mean([x["gap_life"] for x in fell]),
                      "did_not_fall": mean([x["gap_life"] for x in rows if not x["failed"]])},
    "gap_last_0.5s_before_the_fall": mean([x["gap_last_0.5s"] for x in fell]),
    "gap_first_0.5s_mean": {"fell": mean([x["gap_first_0.5s"] for x in fell]),
                            "did_not_fall": mean([x["gap_first_0.5s"] for x in rows if not x["failed"]])},
    "falls_gap_windows_last_2s": [mean([x["gap_windows_last_2s"][k] for x in fell if x["gap_windows_last_2s"][k] is not None])
                                  for k in range(4)],
    "falls_gap_before_last_2s": mean([x["gap_before_last_2s"] for x in fell if x["gap_before_last_2s"] is not None]),
    "falls_by_level": np.bincount([x["level"] for x in fell], minlength=10).tolist(),
    "wall_s": round(time.perf_counter() - t0, 1),
}  # fmt: skip
with open(sys.argv[1], "w") as f:
    json.dump({"summary": summary, "episodes": rows}, f, indent=1)
print(json.dumps(summary, indent=1))
