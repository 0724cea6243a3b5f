"""CPU probe: how many torch ops a multi-task PPO update dispatches (plain PPO, PCGrad or CAGrad),
and where: the task Jacobian, PCGrad's weights, the surgery shift (``loss/surgery_shift``, added in
session 77); CAGrad's host solve is timed.

On a GPU the multi-task update is largely launch-bound (many small kernels a mini-batch), so its
time follows the number of ops the host dispatches, beside the four task gradients' own compute. This profiles one update of the MTL task (20
mini-batches) at a few CPU envs after one warm-up iteration and counts, per mini-batch, the ops
dispatched (aten ops called from Python or by the autograd engine, not from inside another aten op;
views and allocations, which launch no kernel, counted apart) in the whole update and in each marked part.

    python results/cpu/update_dispatch/command.py OUT.json [NUM_ENVS [SURGERY]]   (none, pcgrad, cagrad)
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

if len(sys.argv) not in (2, 3, 4) or (len(sys.argv) == 4 and sys.argv[3] not in P.SURGERIES):
    sys.exit(f"usage: python results/cpu/update_dispatch/command.py OUT.json [NUM_ENVS [SURGERY]]; SURGERY: {P.SURGERIES}")
out = sys.argv[1]
num_envs = int(sys.argv[2]) if len(sys.argv) > 2 else 16
surgery = sys.argv[3] if len(sys.argv) > 3 else "pcgrad"
VIEWS = {"aten::view", "aten::as_strided", "aten::t", "aten::transpose", "aten::expand", "aten::slice",
         "aten::select", "aten::unsqueeze", "aten::squeeze", "aten::permute", "aten::reshape", "aten::alias",
         "aten::detach", "aten::lift_fresh", "aten::_unsafe_view", "aten::empty", "aten::empty_strided",
         "aten::resolve_conj", "aten::resolve_neg", "aten::unbind", "aten::split", "aten::chunk",
         "aten::result_type", "aten::flatten", "aten::view_as", "aten::narrow",
         "aten::diagonal", "aten::squeeze_", "aten::unsqueeze_", "aten::numpy_T"}  # fmt: skip
# (aten::to and aten::contiguous may copy, so they count as ops that launch)

PARTS = ("_flat_jacobian", "pcgrad_weights", "surgery_shift")  # marked, their ops counted
solve_s: list[float] = []


def marked(name, fn):
    def wrapper(*args, **kwargs):
        with record_function(name):
            return fn(*args, **kwargs)

    return wrapper


def timed(fn):
    def wrapper(*args, **kwargs):
        t = time.perf_counter()
        result = fn(*args, **kwargs)
        solve_s.append(time.perf_counter() - t)
        return result

    return wrapper


for name in PARTS:
    setattr(P, name, marked(name, getattr(P, name)))
P.cagrad_weights = timed(P.cagrad_weights)  # numpy on the host: no aten op, its seconds instead


def rollout(env, alg, obs, steps):
    with torch.inference_mode():
        for _ in range(steps):
            obs, rew, dones, extras = env.step(alg.act(obs))
            alg.process_env_step(obs, rew, dones, extras)
        alg.compute_returns(obs)
    return obs


with contextlib.closing(Go2Env("MTL", num_envs, "cpu", 0)) as env:
    cfg = ppo_cfg(load_task("MTL"), pcgrad=surgery == "pcgrad", cagrad=surgery == "cagrad")
    alg = PPO.construct_algorithm(env.get_observations(), env, copy.deepcopy(cfg), env.device)
    obs = rollout(env, alg, env.get_observations(), cfg["num_steps_per_env"])
    alg.update()  # warm-up
    obs = rollout(env, alg, obs, cfg["num_steps_per_env"])
    solve_s.clear()
    t0 = time.perf_counter()
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        alg.update()
    wall = time.perf_counter() - t0

events = prof.events()


def ancestors(e):
    """e and the events it ran inside, innermost first."""
    while e is not None:
        yield e
        e = e.cpu_parent


def inside(e, name: str) -> bool:
    return any(a.name == name for a in ancestors(e))


dispatched = [e for e in events if e.name.startswith("aten::")
              and not any(a.name.startswith("aten::") for a in ancestors(e.cpu_parent))]  # fmt: skip
batches = cfg["algorithm"]["num_learning_epochs"] * cfg["algorithm"]["num_mini_batches"]


def per_batch(n: int) -> float:
    return round(n / batches, 1)


parts = {}
for name in PARTS:
    ops = [e for e in dispatched if inside(e, name)]
    if ops:
        calls = sum(1 for e in events if e.name == name)
        parts[name] = {"calls_per_mini_batch": per_batch(calls), "ops_per_mini_batch": per_batch(len(ops)),
                       "share_of_update_ops": round(len(ops) / len(dispatched), 4)}  # fmt: skip
report = {
    "surgery": surgery, "algorithm": type(alg).__name__, "num_envs": num_envs, "mini_batches": batches,
    "update_wall_s_profiled": round(wall, 2),
    "ops_per_mini_batch": per_batch(len(dispatched)),
    "non_view_ops_per_mini_batch": per_batch(sum(e.name not in VIEWS for e in dispatched)),
    "parts": parts,
    "cagrad_solve_ms_per_mini_batch": round(1000 * sum(solve_s) / batches, 2) if solve_s else None,
}  # fmt: skip
atomic_write_text(out, json.dumps(report, indent=1) + "\n")
print(json.dumps(report, indent=1))
