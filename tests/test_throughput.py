"""The benchmark functions on the CPU at toy sizes: the JSON row they return (timings are not checked)."""

import math

from newton_go2.evaluate import throughput as B


def test_full_step_blocks_cover_every_step():
    assert B._blocks(45, 20) == [20, 20, 5]
    assert B._blocks(200, B.FULL_STEP_BLOCK) == [20] * 10
    assert B._blocks(3, 20) == [3]


def test_bench_env_row_on_the_plane():
    row = B.bench_env(2, "cpu", terrain="plane", steps=3, warmup=1)
    assert row["num_envs"] == 2 and row["steps"] == 3 and row["terrain"] == "plane"
    assert row["finite"] and row["overflow_worlds"] == 0
    assert row["env_steps_per_s"] > 0 and math.isfinite(row["env_steps_per_s"])
    assert set(row["ms_per_policy_step"]) >= {"physics"}
    assert row["gpu_memory"] is None  # read on a CUDA device only
