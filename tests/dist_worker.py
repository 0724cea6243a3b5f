"""Run by torchrun from test_distributed.py: train TASK for up to 2 iterations under a time limit that
only rank 1's clock passes, then dump this rank's actor weights, its last iteration and the seeds its
envs were built with; for A1 also a resume to 4 iterations (started at once: train() returns on no
rank before rank 0 wrote the run folder) that a SIGTERM on rank 1 alone stops, and the episode
count of a short random rollout, local and summed over ranks."""

import os
import signal
import sys
import time

import torch

from newton_go2.env.go2_env import Go2Env
from newton_go2.kernels import episode as ke
from newton_go2.train.auto_schedule import AutoSchedule
from newton_go2.train.run import end_distributed, load_checkpoint, train

out, task = sys.argv[1], sys.argv[2]
rank = int(os.environ["RANK"])
multi = task == "MTL"
env_seeds = []  # the seed of every env train() builds on this rank
build, step = Go2Env.__init__, Go2Env.step
Go2Env.__init__ = lambda self, *a, **k: env_seeds.append(a[3] if len(a) > 3 else k["seed"]) or build(self, *a, **k)
quiet = lambda *a, **k: None  # noqa: E731
# rank 1's clock runs a million times fast: its time limit passes in the first iteration, rank 0's
# never; both must stop there (ranks stopping at different iterations no longer match collectives)
clock = time.perf_counter
if rank == 1:
    time.perf_counter = lambda: 1e6 * clock()
result = train(task, 8 if multi else 4, 2, seed=0, device="cpu", log_root=os.path.join(out, "logs"), run_name="dist",
               schedule=AutoSchedule() if multi else None, distributed=True, time_limit_s=3600, echo=quiet)  # fmt: skip
time.perf_counter = clock
dump = {"actor": load_checkpoint(result.checkpoint)["actor_state_dict"], "last_iteration": result.last_iteration}
if not multi:  # a resume (every rank given rank 0's run folder, as by one torchrun line) keeps each rank's seed
    calls = {"n": 0}

    def step_then_signal(self, actions):  # SIGTERM on rank 1 alone, in the rollout of iteration 2
        calls["n"] += 1
        if rank == 1 and calls["n"] == 30:
            signal.raise_signal(signal.SIGTERM)
        return step(self, actions)

    Go2Env.step = step_then_signal
    resumed = train(task, 4, 4, seed=0, device="cpu", resume=os.path.join(out, "logs", task, "dist"), distributed=True,
                    echo=quiet)  # fmt: skip
    Go2Env.step = step
    dump["resumed_last_iteration"] = resumed.last_iteration
Go2Env.__init__ = build
dump["env_seeds"] = env_seeds
if not multi:  # the env's statistics hook with all_reduce, as train() sets it: every rank logs all ranks' episodes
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
torch.save(dump, os.path.join(out, f"rank{rank}.pt"))
end_distributed()
