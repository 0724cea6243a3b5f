"""CPU check: does an inferring policy act on its classifier's naming of the terrain?

MTL-infer-yaw-long_s2 walks gaps at 0.973 (protocol, GPU) while its classifier names gaps on only
0.688 of the C2 steps, stairs on the rest. Here its classifier's output is replaced by a fixed
naming (p = 1 for one terrain on every step) and the policy is evaluated under the protocol's
settings (deterministic, no observation noise, one episode per env, envs spread over levels 0-9,
evaluation seed 0): as trained, then told the true terrain, each other terrain in turn. If the
success rate hardly moves, the actor reads the terrain from its height scan, not from the naming.

    python results/cpu/classifier_probe/command.py OUT.json [NUM_ENVS] [CHECKPOINT] [TASKS]

`output.json`: 100 envs, newton_go2/pretrained/MTL-infer-yaw-long_s2.pt, C2 and B2 (about 50 s a
rollout on a 2-core CPU); `output_C2_<run>.json` C2 alone for two more runs; `output_MTL-infer_s2.json`
C2, B2 and A1 for MTL-infer_s2 (its classifier names stairs on most of A1's flat steps);
`output_B2_<run>.json` B2 alone for MTL-infer_s0 and MTL-infer_s1.
"""

import argparse
import json
import time
from pathlib import Path

import torch

from newton_go2 import tasks as T
from newton_go2.evaluate.evaluator import evaluate, load_eval_policy
from newton_go2.util import atomic_write_text

cli = argparse.ArgumentParser(description=__doc__.splitlines()[0])
cli.add_argument("out", metavar="OUT.json", type=Path)
cli.add_argument("num_envs", metavar="NUM_ENVS", type=int, nargs="?", default=100)
cli.add_argument("path", metavar="CHECKPOINT", nargs="?", default="newton_go2/pretrained/MTL-infer-yaw-long_s2.pt")
cli.add_argument("tasks", metavar="TASKS", nargs="?", default="C2,B2", type=lambda v: v.split(","))
args = cli.parse_args()


class Names(torch.nn.Module):
    """A classifier that names ``terrain`` on every step (logits 0 but 20 for it: p of about 1)."""

    def __init__(self, terrain: str):
        super().__init__()
        self.index = T.TERRAIN_IDS.index(terrain)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        logits = torch.zeros(*x.shape[:-1], len(T.TERRAIN_IDS), device=x.device)
        logits[..., self.index] = 20.0
        return logits


policy = load_eval_policy(args.path)
trained = policy.actor.classifier
out = {"checkpoint": args.path, "num_envs": args.num_envs, "cases": []}
for task in args.tasks:
    true = T.TERRAIN_OF_TASK[task]
    for told in (None, true, *(t for t in T.TERRAIN_IDS if t != true)):
        policy.actor.classifier = trained if told is None else Names(told)
        start = time.time()
        r = evaluate(policy, task, episodes=args.num_envs, num_envs=args.num_envs)
        case = {"task": task, "told": told or "(its own classifier)", "SR": r["summary"]["SR"], "FR": r["summary"]["FR"],
                "named_true": r["summary"]["terrain_accuracy"], "wall_s": round(time.time() - start, 1)}  # fmt: skip
        print(f"{task} told {case['told']}: SR {case['SR']:.3f}  FR {case['FR']:.3f}  (named {true} on "
              f"{case['named_true']:.3f} of the steps)", flush=True)
        out["cases"].append(case)
written = atomic_write_text(args.out, json.dumps(out, indent=1) + "\n")
print(f"-> {written}")
