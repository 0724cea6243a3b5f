"""CPU check, second part: the student as it acts in training (sampled actions, std 0.1 = its
logged action_std, and observation noise on), on B2 at level 3, 64 episodes, evaluation seed 0.

    python results/cpu/noise_check/stochastic.py OUT.json
"""

import dataclasses
import json
import sys

import torch

from newton_go2.evaluate.evaluator import evaluate, load_eval_policy


class SampledActor(torch.nn.Module):
    """The actor's mean plus Gaussian noise of a fixed std, as rsl-rl's student samples in training."""

    def __init__(self, actor, std: float):
        super().__init__()
        self.actor, self.std = actor, std

    def forward(self, obs):
        mean = self.actor(obs)
        return mean + self.std * torch.randn_like(mean)


torch.manual_seed(0)
path = "newton_go2/pretrained/MTL-distill_s0.pt"
policy = load_eval_policy(path, "cpu")
noisy = dataclasses.replace(policy, actor=SampledActor(policy.actor, 0.1))
r = evaluate(noisy, "B2", episodes=64, num_envs=64, levels=[3], obs_noise=True, policy_name="MTL-distill_s0",
             checkpoint=path)  # fmt: skip
row = {"policy": "MTL-distill_s0", "actions": "sampled, std 0.1", "obs_noise": True, "level": 3,
       "episodes": r["summary"]["n_episodes"], "SR": r["summary"]["SR"], "FR": r["summary"]["FR"]}  # fmt: skip
print(row)
with open(sys.argv[1], "w") as f:
    json.dump(row, f, indent=1)
