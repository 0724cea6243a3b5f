"""Distributed training on the CPU: 2 ranks (gloo) end with identical weights, for a specialist and
for the multi-task policy with the auto schedule; a time limit or a signal on one rank stops every
rank at the same iteration; the env's episode statistics are summed over ranks, so every rank logs
and schedules terrains from the episodes of all ranks."""

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from newton_go2.train.run import load_checkpoint


@pytest.mark.parametrize("task", ["A1", "MTL"])
def test_two_gloo_ranks_end_identical(tmp_path, task):
    worker = Path(__file__).with_name("dist_worker.py")
    env = {**os.environ, "CUDA_VISIBLE_DEVICES": "", "OMP_NUM_THREADS": "1"}
    logs = tmp_path / "torchrun"  # each rank's stdout and stderr in its own file: a failure shows every rank's end
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc-per-node", "2", "--standalone",  # a free port
           "--log-dir", str(logs), "--redirects", "3", str(worker), str(tmp_path), task]  # fmt: skip
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    ends = "".join(f"\n--- {f.relative_to(logs)}\n{f.read_text()[-2000:]}" for f in sorted(logs.rglob("stderr.log")))
    assert proc.returncode == 0, proc.stderr[-2000:] + ends
    r0 = torch.load(tmp_path / "rank0.pt", weights_only=True)
    r1 = torch.load(tmp_path / "rank1.pt", weights_only=True)
    w0, w1 = r0["actor"], r1["actor"]
    assert w0.keys() == w1.keys()
    for key in w0:
        assert torch.equal(w0[key], w1[key]), key
    # ranks ran different worlds (seed + rank), so equal weights after an update mean the gradients
    # were all-reduced; both stopped after iteration 0, where rank 1's clock passed the time limit
    assert r0["last_iteration"] == r1["last_iteration"] == 0
    assert (tmp_path / "logs" / task / "dist" / "model_0.pt").exists()
    # only rank 0 wrote the run folder
    assert sorted(p.name for p in (tmp_path / "logs" / task).iterdir()) == ["dist"]
    # each rank its own worlds (seed + rank), on a resume too
    assert (r0["env_seeds"], r1["env_seeds"]) == (([0, 0], [1, 1]) if task == "A1" else ([0], [1]))
    if task == "A1":  # rank 1's SIGTERM in iteration 2 stopped both ranks there (of 4), rank 0 saved it
        assert r0["resumed_last_iteration"] == r1["resumed_last_iteration"] == 2
        assert load_checkpoint(tmp_path / "logs" / task / "dist")["iter"] == 2
        # the episode statistics are summed over ranks before a log is read
        assert r0["local_episodes"] > 0 and r1["local_episodes"] > 0
        assert r0["episodes"] == r1["episodes"] == r0["local_episodes"] + r1["local_episodes"]
