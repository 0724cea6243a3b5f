"""Distributed training on the CPU: 2 ranks (gloo) x 2 iterations end with identical weights."""

import os
import subprocess
import sys
from pathlib import Path

import torch


def test_two_gloo_ranks_end_identical(tmp_path):
    worker = Path(__file__).with_name("dist_worker.py")
    env = {**os.environ, "CUDA_VISIBLE_DEVICES": "", "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc-per-node", "2", "--master-port", "29517",
           str(worker), str(tmp_path)]  # fmt: skip
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    w0 = torch.load(tmp_path / "actor_rank0.pt", weights_only=True)
    w1 = torch.load(tmp_path / "actor_rank1.pt", weights_only=True)
    assert w0.keys() == w1.keys()
    for key in w0:
        assert torch.equal(w0[key], w1[key]), key
    # ranks ran different worlds (seed + rank), so equal weights after 2 updates mean the gradients
    # were all-reduced; both iterations ran and were saved
    assert (tmp_path / "logs" / "A1" / "dist" / "model_1.pt").exists()
    # only rank 0 wrote the run folder
    assert sorted(p.name for p in (tmp_path / "logs" / "A1").iterdir()) == ["dist"]
