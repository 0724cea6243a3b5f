"""CPU check: why does the distilled student of seed 1 (MTL-distill-uncapped_s1) fall so often on
gaps (protocol C2 0.364, 0.47 already on level 0, where seeds 0 and 2 read 1.00) and on flat
forward walking (A1 0.881, 49 of its 89 falls between 3 and 4 s), while it trained to a latest
success of 0.90 on its gap envs?

In the multi-task training mix (task MTL) an env on a gap tile gets C2's commands and rewards and
one on a flat tile A2's (omnidirectional, never standing), but every env spawns with the MTL
spawn yaw, U(-0.2, 0.2) rad (SPEC.md, "Randomisation"), where protocol C2 spawns with U(-pi, pi) and
protocol A1 asks 20 % of its episodes to stand. Each case plays under the protocol
(deterministic, no observation noise, evaluation seed 0), one episode per env, with only the
named change (results/cpu/spawn_yaw checks the yaw for the seed's multi-task policy). The last
cases add what training had and the protocol has not: observation noise, and actions sampled
around the mean with the student's fixed std of 0.1.

    python results/cpu/distill_seed1/command.py OUT.json [NUM_ENVS]
"""

import json
import sys
import time

import torch

from newton_go2.evaluate.aggregate import summary_row
from newton_go2.evaluate.evaluator import evaluate, load_eval_policy

S1, S2 = "newton_go2/pretrained/MTL-distill-uncapped_s1.pt", "newton_go2/pretrained/MTL-distill-uncapped_s2.pt"
NARROW_YAW = {"spawn_yaw_range": 0.2}  # the spawn yaw the multi-task policies trained with
ACTION_STD = 0.1  # the student's action std in training (progress.jsonl.gz: action_std)


class Sampled(torch.nn.Module):
    """The actor's mean plus Gaussian noise of the training std (seeded)."""

    def __init__(self, actor):
        super().__init__()
        self.actor, self.gen = actor, torch.Generator().manual_seed(0)

    def forward(self, obs):
        mean = self.actor(obs)
        return mean + ACTION_STD * torch.randn(mean.shape, generator=self.gen)


CASES = [  # name, checkpoint, task, levels, task config changes[, observation noise[, sampled actions]]
    ("s1 C2 protocol", S1, "C2", [0, 1, 2, 3, 4], None),
    ("s2 C2 protocol", S2, "C2", [0, 1, 2, 3, 4], None),
    ("s1 C2 spawning with the training yaw U(-0.2, 0.2)", S1, "C2", [0, 1, 2, 3, 4], NARROW_YAW),
    ("s2 C2 spawning with the training yaw U(-0.2, 0.2)", S2, "C2", [0, 1, 2, 3, 4], NARROW_YAW),
    ("s1 A1 protocol", S1, "A1", None, None),
    ("s1 A1 without standing commands", S1, "A1", None, {"commands": {"standing_prob": 0.0}}),
    ("s1 C2 with observation noise, as in training", S1, "C2", [0, 1, 2, 3, 4], None, True),
    ("s1 C2 with sampled actions, as in training", S1, "C2", [0, 1, 2, 3, 4], None, False, True),
    ("s1 C2 with both", S1, "C2", [0, 1, 2, 3, 4], None, True, True),
]
num_envs = int(sys.argv[2]) if len(sys.argv) > 2 else 100
out = {"num_envs": num_envs, "cases": []}
for name, path, task, levels, overrides, *training in CASES:
    noise, sampled = (list(training) + [False, False])[:2]
    t0 = time.perf_counter()
    policy = load_eval_policy(path)
    if sampled:
        policy.actor = Sampled(policy.actor)
    r = evaluate(policy, task, episodes=num_envs, num_envs=num_envs, levels=levels, task_cfg_overrides=overrides,
                 obs_noise=noise, checkpoint=path)  # fmt: skip
    row = {"case": name, "checkpoint": path, "task": task, "levels": levels, "overrides": overrides,
           "obs_noise": r["obs_noise"], "sampled_actions": sampled, **summary_row(r), "wall_s": round(time.perf_counter() - t0, 1)}  # fmt: skip
    out["cases"].append(row)
    print(row, flush=True)
with open(sys.argv[1], "w") as f:
    json.dump(out, f, indent=1)
