"""CPU probe: where PCGrad's task conflicts lie, in the actor or the critic.

MultiTaskPPO projects the concatenated gradient of actor and critic, two networks that share no
parameter. This resumes a copy of a PCGrad run folder for one iteration on the CPU (its own 4096
envs, curriculum and weights) and, for each of the update's mini-batches, splits the four task
gradients into their actor and critic blocks: conflicting pairs in each block's Gram matrix, each
block's share of the gradient's squared norm, and how far PCGrad moves the step (|(w - 1) @ G| /
|1 @ G|) jointly as trained, on the actor block under the joint weights, and with PCGrad run on
the actor block alone. The copy is thrown away; the run folder is not touched.

    python results/cpu/surgery_blocks/command.py logs/MTL/MTL-auto-pcgrad_s1 OUT.json
"""

import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from newton_go2.train import pcgrad as P
from newton_go2.train.auto_schedule import AutoSchedule
from newton_go2.train.run import latest_checkpoint, load_checkpoint, train
from newton_go2.util import atomic_write_text

if len(sys.argv) != 3:
    sys.exit("usage: python results/cpu/surgery_blocks/command.py PCGRAD_RUN_FOLDER OUT.json")
src, out = Path(sys.argv[1]), Path(sys.argv[2])
config = json.loads((src / "config.json").read_text())
if config["ppo"]["algorithm"].get("surgery") != "pcgrad":
    sys.exit(f"{src} is not a PCGrad run")
last = int(load_checkpoint(latest_checkpoint(src))["iter"])

actor_ids: set[int] = set()
records = []
gen = torch.Generator().manual_seed(1)
update, jacobian = P.MultiTaskPPO.update, P._flat_jacobian


def update_probe(self):
    actor_ids.update(id(p) for p in self.actor.parameters())
    return update(self)


def jacobian_probe(losses, params):
    g = jacobian(losses, params)
    d_actor = sum(p.numel() for p in params if id(p) in actor_ids)  # actor parameters come first
    blocks = {"joint": g.double(), "actor": g[:, :d_actor].double(), "critic": g[:, d_actor:].double()}
    grams = {k: v @ v.T for k, v in blocks.items()}
    present = torch.nonzero(grams["joint"].diagonal() > 0).flatten()
    k = len(present)
    orders = P.pcgrad_orders(grams["joint"].shape[0], gen)
    w_joint = P.pcgrad_weights(grams["joint"], orders)
    w_actor = P.pcgrad_weights(grams["actor"], orders)
    off = ~torch.eye(len(w_joint), dtype=torch.bool)
    records.append({
        "tasks_present": k,
        **{f"conflicts_{b}": int((grams[b][off] < 0).sum()) // 2 for b in grams},
        "actor_share_of_sq_norm": float(grams["actor"].trace() / grams["joint"].trace()),
        "shift_joint": float(P.surgery_shift(grams["joint"], w_joint)),
        "shift_actor_under_joint_weights": float(P.surgery_shift(grams["actor"], w_joint)),
        "shift_actor_pcgrad_on_actor": float(P.surgery_shift(grams["actor"], w_actor)),
        "min_cos_actor": float(min((grams["actor"][i, j] / (grams["actor"][i, i] * grams["actor"][j, j]).sqrt())
                                   for i in present for j in present if i < j)) if k > 1 else None,
    })
    return g


P.MultiTaskPPO.update, P._flat_jacobian = update_probe, jacobian_probe
with tempfile.TemporaryDirectory() as tmp:
    run = Path(tmp) / src.name
    shutil.copytree(src, run)
    t0 = time.perf_counter()
    name = config["schedule"]["name"]  # the auto schedules of the ablation rows (resumed from the checkpoint)
    schedule = AutoSchedule(adapt_caps=name == "auto", name=name)
    train(config["task"], None, last + 2, device="cpu", resume=run, pcgrad=True, schedule=schedule, echo=print)
    wall = time.perf_counter() - t0
keys = [k for k in records[0] if k != "tasks_present"]
summary = {k: round(float(np.mean([r[k] for r in records if r[k] is not None])), 4) for k in keys}
report = {"run": str(src), "iteration": last + 1, "num_envs": config["num_envs"], "mini_batches": len(records),
          "wall_s": round(wall, 1), "mean": summary, "mini_batch": records}
atomic_write_text(out, json.dumps(report, indent=1) + "\n")
print(json.dumps({k: report[k] for k in ("run", "iteration", "mini_batches", "wall_s", "mean")}, indent=1))
