"""Distributed training on the CPU: 2 ranks (gloo) end with identical weights, for a specialist and for
the multi-task policy with the auto schedule; `bench dist` times 1 and 2 ranks; a time limit or a
signal on one rank stops every rank at the same iteration; the env's episode statistics are summed
over ranks, so every rank logs and schedules terrains from the episodes of all ranks."""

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


def test_bench_dist_times_each_rank_count_against_one_rank(tmp_path):
    """`newton-go2 bench dist` runs torchrun at each rank count (gloo on the CPU here) and reports
    throughput and the scaling efficiency against one rank; asking for more GPUs than there are is a
    one-line refusal."""
    import json

    from click.testing import CliRunner

    from newton_go2.cli import main

    out = tmp_path / "dist.json"
    args = ["bench", "dist", "--gpus", "1,2", "--task", "A1", "--num-envs", "4", "--iterations", "1", "--warmup", "1",
            "--device", "cpu", "--json", str(out)]  # fmt: skip
    result = CliRunner().invoke(main, args, env={"OMP_NUM_THREADS": "1"})
    assert result.exit_code == 0, result.output
    rows = json.loads(out.read_text())["results"]
    assert [r["ranks"] for r in rows] == [1, 2] and all(r["env_steps_per_s"] > 0 for r in rows)
    one, two = rows
    assert one["scaling_efficiency"] == 1.0
    assert two["scaling_efficiency"] == pytest.approx(two["env_steps_per_s"] / (2 * one["env_steps_per_s"]))
    assert two["env_steps_per_s"] == pytest.approx(24 * 4 * 2 / two["s_per_iteration"])
    refused = CliRunner().invoke(main, ["bench", "dist", "--gpus", f"1,{torch.cuda.device_count() + 1}", "--device", "cuda"])
    assert refused.exit_code == 2 and ("GPUs; this machine has" in refused.output  # too few GPUs, or none at all:
                                       or "device 'cuda' is not available here" in refused.output)
