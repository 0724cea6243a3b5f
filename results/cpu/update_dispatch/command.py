"""CPU probe: how many torch ops PCGrad's update dispatches, and how many of them the surgery
shift (``loss/surgery_shift``, added in session 77) adds.

On a GPU the multi-task update is launch-bound (many small kernels a mini-batch), so its time
follows the number of ops the host dispatches. This profiles one ``MultiTaskPPO.update`` of the
MTL task (PCGrad, 20 mini-batches) at a few CPU envs after one warm-up iteration and counts, per
mini-batch, the ops dispatched (aten ops called from Python or by the autograd engine, not from
inside another aten op; view-like ones, which launch no kernel, counted apart) in the whole update
and inside ``surgery_shift``.

    python results/cpu/update_dispatch/command.py OUT.json [NUM_ENVS]
"""

import contextlib
import copy
import json
import sys
import time

import torch
from rsl_rl.algorithms import PPO
from torch.profiler import ProfilerActivity, profile, record_function

from newton_go2.env.go2_env import Go2Env
from newton_go2.tasks import load_task
from newton_go2.train import pcgrad as P
from newton_go2.train.config import ppo_cfg
from newton_go2.util import atomic_write_text

if len(sys.argv) not in (2, 3):
    sys.exit("usage: python results/cpu/update_dispatch/command.py OUT.json [NUM_ENVS]")
out, num_envs = sys.argv[1], int(sys.argv[2]) if len(sys.argv) == 3 else 16
VIEWS = {"aten::view", "aten::as_strided", "aten::t", "aten::transpose", "aten::expand", "aten::slice",
         "aten::select", "aten::unsqueeze", "aten::squeeze", "aten::permute", "aten::reshape", "aten::alias",
         "aten::detach", "aten::lift_fresh", "aten::_unsafe_view", "aten::empty", "aten::empty_strided",
         "aten::resolve_conj", "aten::resolve_neg", "aten::unbind", "aten::split", "aten::chunk",
         "aten::result_type", "aten::flatten", "aten::view_as", "aten::narrow",
         "aten::diagonal", "aten::squeeze_", "aten::unsqueeze_", "aten::numpy_T"}  # fmt: skip
# (aten::to and aten::contiguous may copy, so they count as ops that launch)

shift = P.surgery_shift


def shift_marked(gram, weights):
    with record_function("surgery_shift"):
        return shift(gram, weights)


P.surgery_shift = shift_marked


def rollout(env, alg, obs, steps):
    with torch.inference_mode():
        for _ in range(steps):
            obs, rew, dones, extras = env.step(alg.act(obs))
            alg.process_env_step(obs, rew, dones, extras)
        alg.compute_returns(obs)
    return obs


with contextlib.closing(Go2Env("MTL", num_envs, "cpu", 0)) as env:
    cfg = ppo_cfg(load_task("MTL"), pcgrad=True)
    alg = PPO.construct_algorithm(env.get_observations(), env, copy.deepcopy(cfg), env.device)
    obs = rollout(env, alg, env.get_observations(), cfg["num_steps_per_env"])
    alg.update()  # warm-up
    obs = rollout(env, alg, obs, cfg["num_steps_per_env"])
    t0 = time.perf_counter()
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        alg.update()
    wall = time.perf_counter() - t0

events = prof.events()


def aten_ancestor(e) -> bool:
    e = e.cpu_parent
    while e is not None:
        if e.name.startswith("aten::"):
            return True
        e = e.cpu_parent
    return False


def inside(e, name: str) -> bool:
    while e is not None:
        if e.name == name:
            return True
        e = e.cpu_parent
    return False


dispatched = [e for e in events if e.name.startswith("aten::") and not aten_ancestor(e)]
kernels = [e for e in dispatched if e.name not in VIEWS]
batches = cfg["algorithm"]["num_learning_epochs"] * cfg["algorithm"]["num_mini_batches"]
calls = sum(1 for e in events if e.name == "surgery_shift")
in_shift = [e for e in dispatched if inside(e, "surgery_shift")]
by_name: dict[str, int] = {}
for e in in_shift:
    by_name[e.name] = by_name.get(e.name, 0) + 1
report = {
    "num_envs": num_envs, "mini_batches": batches, "shift_calls": calls, "update_wall_s_profiled": round(wall, 2),
    "ops_per_mini_batch": round(len(dispatched) / batches, 1),
    "non_view_ops_per_mini_batch": round(len(kernels) / batches, 1),
    "shift_ops_per_call": round(len(in_shift) / max(calls, 1), 1),
    "shift_non_view_ops_per_call": round(sum(e.name not in VIEWS for e in in_shift) / max(calls, 1), 1),
    "shift_share_of_update_ops": round(len(in_shift) / len(dispatched), 4),
    "shift_ops": dict(sorted(by_name.items())),
}  # fmt: skip
atomic_write_text(out, json.dumps(report, indent=1) + "\n")
print(json.dumps(report, indent=1))
