"""Hand-worked examples of the SPEC evaluation equations (newton_go2.evaluate.metrics)."""

from __future__ import annotations

import json
import math

import pytest
import torch

from newton_go2.evaluate.metrics import (
    EPISODE_COLUMNS,
    POLICY_DT_S,
    THRESHOLDS,
    EpisodeAccumulator,
    Thresholds,
    retention,
    stored_episode_table,
    summarize,
)


def run_episodes(thr, steps, num_envs=1, episodes_per_env=1, device="cpu"):
    """Feed ``steps``: a list of per-step dicts with per-env lists
    cmd (N x 3), v (N x 3), w (N x 3), done (N), failed (N), optional counting (N)."""
    acc = EpisodeAccumulator(num_envs, episodes_per_env, thr, device=device)
    for s in steps:
        t = {k: torch.tensor(v, device=device) for k, v in s.items()}
        acc.step(t["cmd"], t["v"], t["w"], t["done"], t["failed"], t.get("counting"))
    return acc


def single_env_steps(cmds, vs, ws, last_failed=False):
    """One env, one episode: done on the last step, failed there if last_failed."""
    n = len(cmds)
    return [{"cmd": [cmds[i]], "v": [vs[i]], "w": [ws[i]], "done": [i == n - 1],
             "failed": [last_failed and i == n - 1]} for i in range(n)]


def test_thresholds_match_spec():
    assert THRESHOLDS["A1"] == Thresholds(0.20, 0.40, 0.85)
    assert THRESHOLDS["A2"] == Thresholds(0.25, 0.50, 0.80)
    assert THRESHOLDS["B1"] == Thresholds(0.35, 0.60, 0.75)
    assert THRESHOLDS["B2"] == Thresholds(0.40, 0.70, 0.70)
    assert THRESHOLDS["C2"] == Thresholds(0.45, 0.75, 0.65)
    with pytest.raises(Exception):
        THRESHOLDS["A1"].eps_lin = 1.0  # frozen


def test_failed_episode_with_high_step_ratio_is_not_a_success():
    # 20 steps, tracking perfect; base contact on the 20th step: that step is not alive.
    # r = 19 / 20 = 0.95 >= rho_min 0.85, yet failed -> not a success, counted in FR.
    n = 20
    acc = run_episodes(THRESHOLDS["A1"], single_env_steps(
        [[0.5, 0.0, 0.0]] * n, [[0.5, 0.0, 0.0]] * n, [[0.0, 0.0, 0.0]] * n, last_failed=True))
    table = acc.episode_table()
    assert table["steps"] == [20]
    assert table["step_ratio"] == [0.95]
    assert table["failed"] == [True] and table["success"] == [False]
    assert table["alive_time_s"] == [20 * POLICY_DT_S]
    s = summarize(table)
    assert (s["SR"], s["FR"]) == (0.0, 1.0)
    assert s["outcomes"] == {"success": 0.0, "survived_no_success": 0.0, "failed": 1.0}


def test_time_out_with_low_step_ratio_survives_without_success():
    # 10 steps: 5 tracked (error 0.1 <= 0.2), 5 not (error 0.5); time-out (not failed).
    cmds = [[0.6, 0.0, 0.0]] * 10
    vs = [[0.5, 0.0, 0.0]] * 5 + [[0.1, 0.0, 0.0]] * 5
    acc = run_episodes(THRESHOLDS["A1"], single_env_steps(cmds, vs, [[0.0, 0.0, 0.0]] * 10))
    table = acc.episode_table()
    assert table["step_ratio"] == [0.5]
    assert table["failed"] == [False] and table["success"] == [False]
    assert table["lin_err"][0] == pytest.approx((5 * 0.1 + 5 * 0.5) / 10)
    s = summarize(table)
    assert s["outcomes"] == {"success": 0.0, "survived_no_success": 1.0, "failed": 0.0}
    assert s["mean_alive_time_s"] == pytest.approx(0.2)


def test_heading_env_uses_the_per_step_yaw_command():
    # Heading control: the command wz changes every step; ang error = |cmd_wz - w_z| per step.
    # w_x, w_y and v_z are not part of the metric (large values must not matter).
    cmds = [[0.0, 0.0, 0.25], [0.0, 0.0, -0.25], [0.0, 0.0, 0.5], [0.0, 0.0, 0.125],
            [0.0, 0.0, -1.0]]
    ws = [[3.0, -3.0, 0.25], [3.0, 3.0, 0.25], [0.0, 0.0, 0.5], [0.0, 0.0, -0.5],
          [0.0, 0.0, -1.0]]
    vs = [[0.0, 0.0, 2.0]] * 5
    acc = run_episodes(THRESHOLDS["A2"], single_env_steps(cmds, vs, ws))
    table = acc.episode_table()
    errors = [0.0, 0.5, 0.0, 0.625, 0.0]  # step 2 sits on eps_ang = 0.5 and counts
    assert table["ang_err"][0] == pytest.approx(sum(errors) / 5)
    assert table["lin_err"] == [0.0]
    assert table["step_ratio"] == [0.8]  # 4 / 5 == rho_min 0.8 -> success (>=)
    assert table["success"] == [True]


def test_exact_threshold_boundaries_count_as_success():
    thr = Thresholds(eps_lin=1.25, eps_ang=0.5, rho_min=0.5)
    # |(0.75, 1.0)| = 1.25 exactly; |1.0 - 0.5| = 0.5 exactly: both on the boundary -> success.
    on = [[0.75, 1.0, 1.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.5]]
    just_over_lin = [[0.75, 1.0 + 2 ** -20, 1.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.5]]
    just_over_ang = [[0.75, 1.0, 1.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.5 - 2 ** -20]]
    for (cmd, v, w), expected in ((on, 1.0), (just_over_lin, 0.0), (just_over_ang, 0.0)):
        acc = run_episodes(thr, single_env_steps([cmd], [v], [w]))
        assert acc.episode_table()["step_ratio"] == [expected]
    # r_i == rho_min is a success: 2 of 4 steps tracked, rho_min 0.5.
    cmds = [[1.0, 0.0, 0.0]] * 4
    vs = [[1.0, 0.0, 0.0]] * 2 + [[-1.0, 0.0, 0.0]] * 2
    acc = run_episodes(thr, single_env_steps(cmds, vs, [[0.0, 0.0, 0.0]] * 4))
    assert acc.episode_table()["success"] == [True]


def test_errors_are_per_episode_means_then_mean_over_episodes():
    # env 0: 2 steps with lin error 0.5; env 1: 4 steps with error 0.
    # Per-episode means 0.5 and 0 -> 0.25 (pooling the 6 steps would give 1/6).
    steps = []
    for t in range(4):
        steps.append({"cmd": [[0.5, 0.0, 0.0], [0.5, 0.0, 0.0]],
                      "v": [[0.0, 0.0, 0.0], [0.5, 0.0, 0.0]], "w": [[0.0] * 3, [0.0] * 3],
                      "done": [t == 1, t == 3], "failed": [False, False]})
    acc = run_episodes(THRESHOLDS["B1"], steps, num_envs=2)
    s = summarize(acc.episode_table())
    assert s["n_episodes"] == 2
    assert s["mean_lin_err"] == 0.25
    assert s["mean_alive_time_s"] == pytest.approx((2 + 4) * POLICY_DT_S / 2)


def test_each_env_contributes_exactly_k_episodes_and_later_steps_are_ignored():
    # env 0 fails every 3 steps, env 1 times out every 5 steps; K = 2; 30 steps.
    n_steps, k = 30, 2
    steps = [{"cmd": [[0.5, 0.0, 0.0]] * 2, "v": [[0.5, 0.0, 0.0]] * 2, "w": [[0.0] * 3] * 2,
              "done": [(t + 1) % 3 == 0, (t + 1) % 5 == 0], "failed": [(t + 1) % 3 == 0, False]}
             for t in range(n_steps)]
    acc = run_episodes(THRESHOLDS["A1"], steps, num_envs=2, episodes_per_env=k)
    table = acc.episode_table()
    assert table["env"] == [0, 0, 1, 1] and table["episode"] == [0, 1, 0, 1]
    assert table["steps"] == [3, 3, 5, 5]
    assert table["failed"] == [True, True, False, False]
    assert acc.is_complete()
    s = summarize(table)
    assert (s["SR"], s["FR"], s["n_episodes"]) == (0.5, 0.5, 4)
    assert list(table) == list(EPISODE_COLUMNS)


def test_counting_mask_excludes_steps():
    # env 0 is not counting for the first 2 of 5 steps: its episode has 3 counted steps.
    steps = [{"cmd": [[0.5, 0.0, 0.0]] * 2, "v": [[0.5, 0.0, 0.0]] * 2, "w": [[0.0] * 3] * 2,
              "done": [t == 4, t == 4], "failed": [False, False], "counting": [t >= 2, True]}
             for t in range(5)]
    acc = run_episodes(THRESHOLDS["A1"], steps, num_envs=2)
    assert acc.episode_table()["steps"] == [3, 5]


def test_summary_and_table_are_byte_identical_for_the_same_input():
    def once():
        steps = [{"cmd": [[0.3 + 0.01 * t, 0.1, 0.2], [0.7, -0.2, 0.0]],
                  "v": [[0.31, 0.12, 0.0], [0.5, 0.1, 0.3]],
                  "w": [[0.0, 0.0, 0.17], [0.1, 0.0, -0.4]],
                  "done": [t % 7 == 6, t % 4 == 3], "failed": [t == 13, False]}
                 for t in range(28)]
        table = run_episodes(THRESHOLDS["C2"], steps, num_envs=2, episodes_per_env=3)
        table = table.episode_table()
        return json.dumps({"summary": summarize(table), "episodes": table}, sort_keys=True)
    assert once().encode() == once().encode()


def test_summarize_accepts_rows_and_handles_no_episode():
    acc = run_episodes(THRESHOLDS["A1"], single_env_steps(
        [[0.5, 0.0, 0.0]] * 3, [[0.5, 0.0, 0.0]] * 3, [[0.0] * 3] * 3))
    table = acc.episode_table()
    rows = [dict(zip(table, vals)) for vals in zip(*table.values())]
    assert summarize(rows) == summarize(table)
    empty = summarize({c: [] for c in EPISODE_COLUMNS})
    assert empty["n_episodes"] == 0 and empty["SR"] is None


def test_outcome_split_sums_to_one():
    table = {"success": [True, False, False, True, False], "failed": [False, True, False,
             False, True], "step_ratio": [1.0] * 5, "lin_err": [0.0] * 5, "ang_err": [0.0] * 5,
             "alive_time_s": [20.0] * 5}
    o = summarize(table)["outcomes"]
    assert (o["success"], o["survived_no_success"], o["failed"]) == (0.4, 0.2, 0.4)
    assert math.isclose(sum(o.values()), 1.0)


def test_retention_delta():
    d = retention({"C2": 0.375, "A1": 0.995, "B2": 0.625}, {"A1": 0.985, "B2": 1.0})
    assert list(d) == ["A1", "B2"]  # task order; C2 has no specialist value
    assert d["A1"] == pytest.approx(0.01)
    assert d["B2"] == -0.375


def test_levels_are_recorded():
    acc = EpisodeAccumulator(2, 1, THRESHOLDS["A1"], levels=[3, 7])
    z = torch.zeros(2, 3)
    acc.step(z, z, z, torch.tensor([True, True]), torch.tensor([False, False]))
    assert acc.episode_table()["level"] == [3, 7]


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cuda_step_does_not_sync():
    acc = EpisodeAccumulator(64, 2, THRESHOLDS["B2"], device="cuda")
    gen = torch.Generator(device="cuda").manual_seed(0)
    torch.cuda.synchronize()
    torch.cuda.set_sync_debug_mode("error")
    try:
        for _ in range(50):
            r = torch.rand(64, 9, device="cuda", generator=gen)
            done = torch.rand(64, device="cuda", generator=gen) < 0.1
            acc.step(r[:, 0:3], r[:, 3:6], r[:, 6:9], done, done & (r[:, 0] < 0.5))
    finally:
        torch.cuda.set_sync_debug_mode("default")
    assert summarize(acc.episode_table())["n_episodes"] == int(acc.episodes_done.sum())


def test_stored_episode_table_shortens_floats_only():
    """The JSON's episode table keeps 6 significant digits of each float; ints and bools pass as
    they are, and the table handed in is left alone (the summary is computed from it)."""
    table = {"env": [0, 1], "steps": [1000, 37], "lin_err": [0.123456789012, 1e-9 / 3], "failed": [False, True]}
    short = stored_episode_table(table)
    assert short == {"env": [0, 1], "steps": [1000, 37], "lin_err": [0.123457, 3.33333e-10], "failed": [False, True]}
    assert type(short["failed"][1]) is bool and table["lin_err"][0] == 0.123456789012
    assert all(len(repr(v)) <= len("0.123457") + 4 for v in short["lin_err"])
