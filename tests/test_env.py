"""Go2Env on the CPU: the rsl-rl contract, exact multi-task assignment, NaN containment, time-outs,
and a robot standing on each terrain type's central platform."""

import dataclasses

import numpy as np
import pytest
import torch

from newton_go2 import tasks as T
from newton_go2.env.go2_env import Go2Env, env_columns
from newton_go2.kernels.terms import obs_slice
from newton_go2.scenes.terrain import TerrainCfg, column_types


def test_vecenv_contract(a1_env):
    env = a1_env
    obs = env.get_observations()
    assert set(obs.keys()) == {"policy", "critic", "task", "terrain"}
    assert (obs["task"] == 0).all()  # a specialist has one task slot
    assert obs["policy"].shape == (4, 235) and obs["critic"].shape == (4, 235)
    o, r, d, extras = env.step(torch.zeros(4, 12))
    assert r.shape == (4,) and d.dtype == torch.bool and extras["time_outs"].dtype == torch.bool
    assert torch.isfinite(o["policy"]).all() and torch.isfinite(r).all()
    assert env.max_episode_length == 1000 and env.num_actions == 12


@pytest.mark.parametrize("shares", [(0.35, 0.35, 0.15, 0.15), (0.25, 0.35, 0.25, 0.15), (0.10, 0.10, 0.75, 0.05),
                                    (0.15, 0.25, 0.40, 0.20)])  # fmt: skip
def test_multitask_assignment_is_exact(shares):
    cfg = TerrainCfg(types=T.TERRAIN_IDS, proportions=shares, num_cols=20)
    col_type = column_types(cfg)
    want = np.rint(np.array(shares) * 20).astype(int)  # every seed mix is a whole number of columns
    assert np.bincount(col_type, minlength=4).tolist() == want.tolist()  # 35/35/15/15 -> 7/7/3/3
    # default layout: env i plays column i mod 20, so the env shares equal the column shares exactly
    cols = env_columns(col_type, 4096)
    counts = np.bincount(col_type[cols], minlength=4)
    assert (np.abs(counts - np.array(shares) * 4096) <= 20).all()
    # a phase's shares: exact largest-remainder env counts per type, each on its own type's columns
    cols = env_columns(col_type, 1000, shares=shares)
    assert np.bincount(col_type[cols], minlength=4).tolist() == np.rint(np.array(shares) * 1000).astype(int).tolist()


def test_multitask_env_labels_follow_the_tiles():
    task = dataclasses.replace(T.MTL, terrain_proportions=(0.35, 0.35, 0.15, 0.15))
    env = Go2Env(task, 20, "cpu", terrain={"num_rows": 1, "num_cols": 20, "border": 1.0})
    want = [T.TERRAIN_IDS[t] for t in column_types(env.terrain.cfg)]  # env i on column i
    assert env.env_terrain == want
    onehot = env.get_observations()["policy"][:, obs_slice("terrain_id")]
    assert onehot.argmax(1).tolist() == [T.TERRAIN_IDS.index(t) for t in want]
    assert (onehot.sum(1) == 1).all()
    weights = env.t_weights.numpy()
    for i, terrain in enumerate(want):
        spec = T.load_task(T.TASK_OF_TERRAIN[terrain])
        assert weights[i, 4] == pytest.approx(spec.rewards.weights["base_height_l2"] * env.dt)


def test_diverged_world_is_reset_and_counted(a1_env):
    env = a1_env
    env.pop_log()
    env.sim.t.joint_qd[1, 3] = float("nan")
    obs, rew, dones, extras = env.step(torch.zeros(4, 12))
    assert dones[1] and not dones[0]
    assert torch.isfinite(obs["policy"]).all() and torch.isfinite(rew).all()
    assert torch.isfinite(env.sim.t.joint_qd).all()
    log = env.pop_log()
    assert log["Episode/diverged"] == 1 and log["Episode/failure_rate"] == 1.0
    assert log["Episode/success_rate"] == 0.0  # a failed episode is never a success


def test_capacity_overflow_is_a_diverged_world():
    """Robots standing on the plane need about 16 constraint rows each: with room for 8 the solver
    drops rows, and every such world must end as diverged (not play on through the floor)."""
    env = Go2Env("A1", 2, "cpu", seed=0, sim={"njmax": 8})
    env.pop_log()
    for _ in range(20):  # the robots spawn a few cm up: the rows come when the feet land
        _, reward, dones, extras = env.step(torch.zeros(2, 12))
        if dones.any():
            break
    assert env.sim.overflow_worlds() == 2
    assert dones.all() and not extras["time_outs"].any() and (env.t_diverged == 1).all()
    assert (reward == 0).all()  # a diverged world's step earns nothing
    assert env.pop_log()["Episode/diverged"] == 2


def test_time_out_is_not_a_failure(a1_env):
    env = a1_env
    env.episode_length_buf[2] = env.max_episode_length - 1
    _, _, dones, extras = env.step(torch.zeros(4, 12))
    assert dones[2] and extras["time_outs"][2]
    assert env.t_terminated[2] == 0
    assert env.episode_length_buf[2] == 0  # a fresh episode started


def test_stands_on_every_terrain_platform():
    task = dataclasses.replace(T.MTL, terrain_proportions=(0.25,) * 4)
    env = Go2Env(task, 4, "cpu", seed=1, terrain={"num_rows": 1, "num_cols": 4, "border": 1.0})
    assert env.env_terrain == list(T.TERRAIN_IDS)
    heights = []
    for _ in range(50):  # 1 s
        _, _, dones, _ = env.step(torch.zeros(4, 12))
        assert not dones.any()
        heights.append(env.scanner.base_height.numpy().copy())
    h = np.array(heights)[25:]
    assert (h > 0.2).all() and (h < 0.4).all(), h.min(0)
    assert (env.sim.t.projected_gravity[:, 2] < -0.95).all()


def test_rough_terrain_random_actions_stay_physical():
    """Flailing robots on rough ground (B1, std-1 actions like a fresh PPO policy): no solver blow-up.
    With MuJoCo's heightfield prisms (newton_contacts=False) one of these 32 worlds diverged."""
    env = Go2Env("B1", 32, "cpu", seed=0)
    gen = torch.Generator().manual_seed(0)
    diverged, episodes, worst = 0.0, 0.0, 0.0
    for _ in range(60):
        _, reward, _, extras = env.step(torch.randn(32, 12, generator=gen))
        log = {**extras.get("log", {}), **env.pop_log()}
        diverged += log.get("Episode/diverged", 0.0)
        episodes += log.get("Episode/episodes", 0.0)
        worst = max(worst, reward.abs().max().item())
    assert diverged == 0.0 and worst < 10.0, (diverged, episodes, worst)


def test_evaluation_layout_plays_every_level_on_every_column():
    cols = env_columns(np.zeros(20, np.int32), 1000, stride=10)  # levels cycle i % 10 over the envs
    assert len(set(zip((np.arange(1000) % 10).tolist(), cols.tolist()))) == 10 * 20


def test_policy_step_is_one_capturable_graph():
    """The captured step replays exactly what eager launches do: nothing per-step is frozen in it."""
    task = dataclasses.replace(T.MTL, terrain_proportions=(0.25,) * 4)
    kw = {"terrain": {"num_rows": 2, "num_cols": 4, "border": 1.0}}
    eager, graphed = Go2Env(task, 8, "cpu", seed=3, graph=False, **kw), Go2Env(task, 8, "cpu", seed=3, graph=False, **kw)
    graphed.capture()
    eager._device_step()  # the same warm-up step and restart as capture(), without recording
    eager._start()
    assert graphed.graph is not None and eager.graph is None
    gen = torch.Generator().manual_seed(0)
    resets = 0
    for i in range(40):
        actions = 0.5 * torch.randn(8, 12, generator=gen)
        if i == 10:  # force resets, commands and curriculum through the graph
            for env in (eager, graphed):
                env.episode_length_buf[:4] = env.max_episode_length - 1
        o1, r1, d1, _ = eager.step(actions)
        o2, r2, d2, _ = graphed.step(actions)
        assert torch.equal(d1, d2) and torch.allclose(r1, r2) and torch.allclose(o1["policy"], o2["policy"])
        resets += int(d1.sum())
    assert resets >= 4


def test_curriculum_survives_a_restart_and_phase_switches_move_the_spawn():
    """A resumed run gets its levels back (by terrain type) and its random streams' position; a
    phase switch spawns envs on their new columns, not on the tiles they played before."""
    task = dataclasses.replace(T.MTL, terrain_proportions=(0.25,) * 4)
    env = Go2Env(task, 8, "cpu", terrain={"num_rows": 4, "num_cols": 4, "border": 1.0})
    types = env.terrain_id.numpy()
    assert np.allclose(env.spawn_yaw_range.numpy(), task.spawn_yaw_range)  # MTL: one spawn yaw for every tile
    want = np.array([3, 1, 2, 0, 1, 3, 2, 2], np.int32)
    env.terrain_level.assign(want)
    env.rng_counter.fill_(77)
    state = env.curriculum_state()
    assert state["rng_counter"] == 77
    assert sum(len(v) for v in state["terrain_level"].values()) == 8
    env.terrain_level.zero_()
    env.rng_counter.zero_()
    env.restore_curriculum(state)
    assert env.terrain_level.numpy().tolist() == want.tolist() and env.rng_counter.numpy()[0] == 77
    assert (env.terrain_id.numpy() == types).all()

    def spawned_where_placed():
        start, cols = env.start_level.numpy(), env.env_column.numpy()
        return np.allclose(env.sim.origins.numpy(), env.terrain.tile_origins[start, cols])

    assert spawned_where_placed() and (env.start_level.numpy() == np.minimum(want, task.level_cap)).all()
    env.apply_phase(terrain_shares={"stairs": 1.0}, level_cap=1)
    cols = env.env_column.numpy()
    assert set(np.asarray(env.terrain.tile_type)[cols].tolist()) == {T.TERRAIN_IDS.index("stairs")}
    assert spawned_where_placed() and (env.start_level.numpy() == np.minimum(want, 1)).all()
    xy = env.sim.t.root_pose[:, :2].numpy()  # the robots stand on the stairs tiles' centres
    assert np.allclose(xy, env.sim.origins.numpy()[:, :2], atol=env.terrain.tile_size / 2)
    # the episode statistics report the level played (under the cap), not the curriculum's own
    env.pop_log()
    env.episode_length_buf[:] = env.max_episode_length - 1
    env.step(torch.zeros(8, 12))
    log = env.pop_log()
    assert log["Task/B2/episodes"] == 8 and log["Task/B2/terrain_level"] == pytest.approx(np.minimum(want, 1).mean())
    # a cap per terrain type (those not named: none) and fresh levels, as seed_mtl_maxinit switches phases
    env.terrain_level.assign(want)
    env.apply_phase(terrain_shares={"flat": 0.5, "stairs": 0.5}, level_cap={"stairs": 1})
    on_stairs = np.asarray(env.env_terrain) == "stairs"
    assert 0 < on_stairs.sum() < 8 and (env.level_cap.numpy() == np.where(on_stairs, 1, 3)).all()
    assert spawned_where_placed() and (env.start_level.numpy() == np.where(on_stairs, np.minimum(want, 1), want)).all()
    env.apply_phase(init_level_max=2, level_seed=1)
    fresh = env.terrain_level.numpy().copy()
    assert fresh.max() <= 2 and not (fresh == want).all() and spawned_where_placed()
    env.terrain_level.assign(want)
    env.apply_phase(init_level_max=2, level_seed=1)  # the same draw again (a resume at the phase start)
    assert (env.terrain_level.numpy() == fresh).all()
    env.restore_curriculum(env.curriculum_state() | {"terrain_level": {"stairs": [3] * 8}}, with_levels=False)
    assert (env.terrain_level.numpy() == fresh).all()


def test_multi_task_envs_spawn_with_their_tiles_yaw_when_asked():
    """MTL-yaw: each env spawns with the yaw range of its tile's task (stairs: B2's +-0.2 rad; gaps,
    flat and rough ground: +-pi), as the protocol evaluates that task; online sampling gathers it anew."""
    task = dataclasses.replace(T.load_task("MTL-yaw"), terrain_proportions=(0.25,) * 4)
    env = Go2Env(task, 16, "cpu", seed=2, terrain={"num_rows": 2, "num_cols": 4, "border": 1.0})

    def spawn_yaw():  # of the free joint's quaternion (x, y, z, w), written by the spawn
        q = env.sim.state.joint_q.numpy().reshape(16, -1)[:, 3:7]
        return np.arctan2(2 * (q[:, 3] * q[:, 2] + q[:, 0] * q[:, 1]), 1 - 2 * (q[:, 1] ** 2 + q[:, 2] ** 2))

    on_stairs = np.asarray(env.env_terrain) == "stairs"
    assert 0 < on_stairs.sum() < 16
    assert np.allclose(env.spawn_yaw_range.numpy(), np.where(on_stairs, 0.2, np.pi))
    yaw = spawn_yaw()
    assert (np.abs(yaw[on_stairs]) <= 0.2 + 1e-5).all() and np.abs(yaw[~on_stairs]).max() > 0.2
    env.set_sampling({"stairs": 1.0})  # every env to stairs at its next reset
    env.episode_length_buf[:] = env.max_episode_length - 1  # which is the next step: a time-out for all
    env.step(torch.zeros(16, 12))
    assert np.allclose(env.spawn_yaw_range.numpy(), 0.2) and (np.abs(spawn_yaw()) <= 0.2 + 1e-5).all()


def test_the_inferring_policy_with_tile_yaw_differs_from_mtl_infer_in_its_spawn_only():
    """MTL-infer-yaw is MTL-infer (no id, the classifier actor, 5 steps of history) with MTL-yaw's
    per-tile spawn yaw; so the ablation's MTL-infer -> MTL-infer-yaw reads the spawn yaw alone."""
    infer, infer_yaw = T.load_task("MTL-infer"), T.load_task("MTL-infer-yaw")
    changed = {f.name for f in dataclasses.fields(infer) if getattr(infer, f.name) != getattr(infer_yaw, f.name)}
    assert changed == {"name", "spawn_yaw_per_tile"} and infer_yaw.spawn_yaw_per_tile


def test_saved_episodes_go_on_exactly_in_a_new_env():
    """``episode_state`` / ``restore_episodes``: a second env of the same task and size, given the
    first's episodes mid-way (online terrain sampling with per-task caps, the observation history,
    forced resets, observation noise on), steps on bit for bit as the first does; an env of another
    size is refused by the name of the array."""
    task = dataclasses.replace(T.load_task("MTL-infer"), terrain_proportions=(0.25,) * 4)

    def build(n=8):
        env = Go2Env(task, n, "cpu", seed=5, terrain={"num_rows": 4, "num_cols": 4, "border": 1.0})
        env.set_sampling({"flat": 0.1, "rough": 0.2, "stairs": 0.3, "gap": 0.4}, {"B2": 1, "C2": 2})
        return env

    gen = torch.Generator().manual_seed(0)
    actions = [0.5 * torch.randn(8, 12, generator=gen) for _ in range(60)]
    first = build()
    for i in range(30):
        if i in (5, 20):  # resets: new tiles and tasks drawn, commands and curriculum through the graph
            first.episode_length_buf[: 4 + i % 3] = first.max_episode_length - 1
        first.step(actions[i])
    second = build()
    second.restore_episodes(first.episode_state())
    a, b = first.get_observations(), second.get_observations()
    assert all(torch.equal(a[k], b[k]) for k in a.keys())
    assert len(set(second.task_slot.numpy().tolist())) > 1  # the sampled tasks came back, not the layout's
    for i in range(30, 60):
        (oa, ra, da, _), (ob, rb, db, _) = first.step(actions[i]), second.step(actions[i])
        assert torch.equal(ra, rb) and torch.equal(da, db) and all(torch.equal(oa[k], ob[k]) for k in oa.keys()), i
    assert first.pop_log() == second.pop_log()
    with pytest.raises(ValueError, match="saved episode state env_column has shape"):
        build(4).restore_episodes(first.episode_state())
    state = first.episode_state()
    state["env_column"][0] = 4  # a column of a wider terrain than this env's 4
    with pytest.raises(ValueError, match="outside this env's terrain"):
        second.restore_episodes(state)
