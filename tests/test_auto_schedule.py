"""Automatic task scheduling: shares follow the gap to the target success plus learning progress,
with a floor; caps move with success; the env samples tasks at resets from the shares."""

import dataclasses
import json

import numpy as np
import pytest
import torch
import warp as wp

from newton_go2 import tasks as T
from newton_go2.env.go2_env import Go2Env
from newton_go2.train.auto_schedule import AutoSchedule
from newton_go2.train.run import load_checkpoint, train


def _log(sr: dict, episodes=50):
    out = {}
    for task, value in sr.items():
        out[f"Task/{task}/success_rate"] = value
        out[f"Task/{task}/episodes"] = episodes
    return out


def test_shares_favour_unsolved_tasks_with_a_floor():
    auto = AutoSchedule(floor=0.05)
    shares, caps = auto.start(T.TERRAIN_IDS)
    assert shares == pytest.approx({t: 0.25 for t in T.TERRAIN_IDS}) and set(caps.values()) == {2}
    shares, _ = auto.update(_log({"A2": 0.99, "B1": 0.95, "B2": 0.1, "C2": 0.5}))
    assert sum(shares.values()) == pytest.approx(1.0)
    assert shares["stairs"] > shares["gap"] > shares["flat"]
    assert min(shares.values()) >= 0.05 - 1e-12  # solved tasks keep their floor share
    assert shares["flat"] == pytest.approx(0.05) and shares["rough"] == pytest.approx(0.05)


def test_too_few_episodes_keep_the_estimate_and_caps_move_slowly():
    auto = AutoSchedule(cap_every=2)
    auto.start(T.TERRAIN_IDS)
    auto.update(_log({"A2": 0.95, "B1": 0.95, "B2": 0.95, "C2": 0.2}))
    assert auto.caps["A2"] == 2  # not yet: caps change every cap_every iterations
    auto.update(_log({"A2": 0.95, "B1": 0.95, "B2": 0.95, "C2": 0.2}, episodes=2))  # too few episodes
    assert auto.sr_fast["C2"] == pytest.approx(0.2)
    assert auto.caps["A2"] == 3 and auto.caps["C2"] == 1  # above target: up; far below: down


def test_warmup_holds_shares_and_caps_after_each_start():
    """Right after a (re)start only failed episodes can finish: a success rate of 0 then says
    nothing, and the schedule must not act on it."""
    auto = AutoSchedule(cap_every=1, warmup=3)
    shares, caps = auto.start(T.TERRAIN_IDS)
    zero = _log({"A2": 0.0, "B1": 0.0, "B2": 0.0, "C2": 0.0})
    for _ in range(3):
        assert auto.update(zero) == (shares, caps)
    assert auto.sr_fast == {} and auto.calls == 0
    moved, _ = auto.update(_log({"A2": 0.99, "B1": 0.95, "B2": 0.1, "C2": 0.5}))
    assert moved != shares and moved["stairs"] > moved["flat"]
    again = AutoSchedule(cap_every=1, warmup=3)
    again.start(T.TERRAIN_IDS)
    assert again.restore(auto.state()) == (moved, auto.caps)  # a resume starts from the saved shares
    assert again.update(zero) == (moved, auto.caps)  # ... and waits out its own warm-up
    goes_on = AutoSchedule(cap_every=1, warmup=3)  # unless the envs go on with their episodes
    goes_on.start(T.TERRAIN_IDS)
    goes_on.restore(auto.state())
    goes_on.keep_warm(auto.state())
    assert goes_on.since_start == 4 and goes_on.update(zero) != (moved, auto.caps)


def test_uncapped_schedule_moves_shares_but_never_caps():
    auto = AutoSchedule(adapt_caps=False, cap_every=1)
    _, caps = auto.start(T.TERRAIN_IDS)
    assert set(caps.values()) == {auto.max_cap}
    for sr in (0.0, 0.99):  # far below target, then above: a capped schedule would move both ways
        shares, caps = auto.update(_log({"A2": sr, "B1": 0.95, "B2": 0.1, "C2": 0.5}))
        assert set(caps.values()) == {auto.max_cap}
    assert shares["stairs"] > shares["rough"]


def test_state_of_numpy_logs_loads_weights_only(tmp_path):
    """The env's log holds numpy scalars; the state a checkpoint keeps must still load with
    torch.load(weights_only=True) (a 64-env CPU run with finished episodes failed to load before)."""
    auto = AutoSchedule(cap_every=1)
    auto.start(T.TERRAIN_IDS)
    log = {k: np.float64(v) for k, v in _log({"A2": 0.95, "B1": 0.5, "B2": 0.1, "C2": 0.2}).items()}
    auto.update(log)
    path = tmp_path / "state.pt"
    torch.save({"infos": {"auto_schedule": auto.state()}}, path)
    state = torch.load(path, weights_only=True)["infos"]["auto_schedule"]
    assert state["sr_fast"]["A2"] == pytest.approx(0.95) and state["caps"]["A2"] == 3
    again = AutoSchedule(cap_every=1)
    again.start(T.TERRAIN_IDS)
    again.restore(state)
    assert again.update(log) == auto.update(log)  # the restored schedule continues the same way


def test_env_samples_tasks_at_reset():
    task = dataclasses.replace(T.MTL, terrain_proportions=(0.25,) * 4)
    env = Go2Env(task, 16, "cpu", terrain={"num_rows": 2, "num_cols": 4, "border": 1.0})
    env.set_sampling({"stairs": 1.0}, {"B2": 0})
    env.episode_length_buf[:] = env.max_episode_length - 1  # every env times out on the next step
    obs, _, dones, _ = env.step(torch.zeros(16, 12))
    assert dones.all()
    assert set(wp.to_torch(env.terrain_id).tolist()) == {T.TERRAIN_IDS.index("stairs")}
    assert (obs["policy"][:, 235:].argmax(1) == 2).all()  # the one-hot follows the sampled task
    b2 = T.load_task("B2")
    assert env.t_weights[:, 4] == pytest.approx(torch.full((16,), b2.rewards.weights["base_height_l2"] * env.dt))
    assert (wp.to_torch(env.start_level) == 0).all()  # B2's cap
    assert (wp.to_torch(env.cmd_low)[:, 0] == b2.commands.vx[0]).all()
    # each env's latest outcome counts on the task it was played on (before the switch to stairs),
    # and stays in the log after its iteration: one outcome per env, whenever it ended
    for log in (env.pop_log(), env.pop_log()):
        assert sum(log.get(f"Task/{n}/latest_envs", 0.0) for n in env.task_names) == 16
        assert log["Episode/latest_envs"] == 16 and 0.0 <= log["Episode/latest_success_rate"] <= 1.0
    assert "Episode/episodes" not in log  # the second read: no episode finished since the first
    env.restore_curriculum(env.curriculum_state())  # a restart forgets outcomes of the old start
    assert "Episode/latest_envs" not in env.pop_log()


def test_schedule_reads_one_outcome_per_env_where_logged():
    """The pool of finished episodes over-weights envs that fall fast: 90 % of envs succeeding and
    10 % falling at a quarter length pool to 0.9 / 1.3 = 0.69. The schedule must judge the 0.9."""
    auto = AutoSchedule(cap_every=1, target=0.85)
    auto.start(T.TERRAIN_IDS)
    log = _log({"A2": 0.9 / 1.3, "B1": 0.9 / 1.3, "B2": 0.9 / 1.3, "C2": 0.9 / 1.3})
    for task in ("A2", "B1", "B2", "C2"):
        log[f"Task/{task}/latest_envs"], log[f"Task/{task}/latest_success_rate"] = 100.0, 0.9
    _, caps = auto.update(log)
    assert auto.sr_fast["B2"] == pytest.approx(0.9) and set(caps.values()) == {3}


def test_auto_training_logs_and_checkpoints_its_state(tmp_path):
    result = train("MTL", 8, 2, device="cpu", log_root=tmp_path, env_kwargs={"terrain": {"num_rows": 2, "num_cols": 4,
                   "border": 1.0}}, schedule=AutoSchedule(), echo=lambda *a, **k: None)  # fmt: skip
    rows = [json.loads(line) for line in (result.run_dir / "progress.jsonl").read_text().splitlines()]
    assert all(np.isclose(sum(r[f"auto/share/{t}"] for t in T.TERRAIN_IDS), 1.0) for r in rows)
    assert "auto_schedule" in load_checkpoint(result.checkpoint)["infos"]
    schedule = json.loads((result.run_dir / "config.json").read_text())["schedule"]
    assert schedule["name"] == "auto"
    assert schedule["cap_every"] == schedule["warmup"] == 42  # one episode length (1000 steps / 24)
