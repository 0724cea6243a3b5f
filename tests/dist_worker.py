"""Run by torchrun from test_distributed.py: train 2 iterations of TASK, then dump this rank's actor
weights, its last iteration and the seeds its envs were built with; for A1 also a resume to 3
iterations (started at once: train() returns on no rank before rank 0 wrote the run folder) and
the episode count of a short random rollout, local and summed over ranks."""

import os
import sys
import time

import torch

from newton_go2.env.go2_env import Go2Env
from newton_go2.kernels import episode as ke
from newton_go2.train.auto_schedule import AutoSchedule
from newton_go2.train.run import end_distributed, load_checkpoint, train

out, task = sys.argv[1], sys.argv[2]
multi = task == "MTL"
env_seeds = []  # the seed of every env train() builds on this rank
build = Go2Env.__init__
Go2Env.__init__ = lambda self, *a, **k: env_seeds.append(a[3] if len(a) > 3 else k["seed"]) or build(self, *a, **k)
# a time limit that rank 1's clock, run a million times fast, passes at once and rank 0's never: rank 0
# decides for all (ranks stopping at different iterations would no longer match their collectives)
clock = time.perf_counter
if int(os.environ["RANK"]) == 1:
    time.perf_counter = lambda: 1e6 * clock()
result = train(task, 8 if multi else 4, 2, seed=0, device="cpu", log_root=os.path.join(out, "logs"), run_name="dist",
               schedule=AutoSchedule() if multi else None, distributed=True, time_limit_s=3600,
               echo=lambda *a, **k: None)  # fmt: skip
time.perf_counter = clock
dump = {"actor": load_checkpoint(result.checkpoint)["actor_state_dict"], "last_iteration": result.last_iteration}
if not multi:  # a resume (every rank given rank 0's run folder, as by one torchrun line) keeps each rank's seed
    train(task, 4, 3, seed=0, device="cpu", resume=os.path.join(out, "logs", task, "dist"), distributed=True,
          echo=lambda *a, **k: None)  # fmt: skip
Go2Env.__init__ = build
dump["env_seeds"] = env_seeds
if not multi:  # the env's statistics hook with all_reduce, as train() sets it: every rank logs all ranks' episodes
    rank = int(os.environ["RANK"])
    env = Go2Env("A1", 4, "cpu", seed=10 + rank)
    local = {}

    def reduce(stats):
        local["episodes"] = float(stats[:, ke.STAT_EPISODES].sum())
        torch.distributed.all_reduce(stats)

    env.reduce_stats = reduce
    gen = torch.Generator().manual_seed(rank)
    for _ in range(60):  # large random actions: robots fall, episodes end
        env.step(3.0 * torch.randn(4, env.num_actions, generator=gen))
    dump.update(local_episodes=local.get("episodes", 0.0), episodes=env.pop_log().get("Episode/episodes", 0.0))
torch.save(dump, os.path.join(out, f"rank{os.environ['RANK']}.pt"))
end_distributed()
