"""``Go2Env``: the task's MDP around the physics core, as an rsl-rl ``VecEnv``.

The whole policy step (physics, sensing, terminations, rewards, curriculum, masked reset, commands,
observations) is a sequence of Warp launches on device arrays; on GPU it is captured once as a CUDA
graph. Per-env task data (command ranges, reward weights, targets) are arrays, so one env mixes
tasks (the multi-task policy) and a schedule changes them without re-capturing.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch
import warp as wp
from tensordict import TensorDict

from newton_go2 import tasks as T
from newton_go2.env.sim import HEIGHTFIELD_CFG, Go2Sim, SimCfg, assign_saved
from newton_go2.evaluate.metrics import THRESHOLDS
from newton_go2.kernels import commands as kc
from newton_go2.kernels import contacts as kct
from newton_go2.kernels import curriculum as kcur
from newton_go2.kernels import episode as ke
from newton_go2.kernels import observations as ko
from newton_go2.kernels import rewards as kr
from newton_go2.kernels import terminations as kt
from newton_go2.kernels.height_scan import HeightScanner, terrain_ray_mesh
from newton_go2.kernels.terms import REWARD_TERMS, history_columns, obs_dim
from newton_go2.scenes import go2
from newton_go2.scenes.terrain import (
    TerrainCfg,
    generate_terrain,
    largest_remainder_counts,
)

try:  # rsl-rl is a dependency, but the env itself should not need it to import
    from rsl_rl.env import VecEnv
except ImportError:  # pragma: no cover
    VecEnv = object

PLANE_HALF_SIZE = 500.0  # [m] half size of the ray-cast quad over an infinite plane


class _PlaneTerrain:
    """An infinite plane for physics with a large quad for ray casts; one tile at the origin."""

    num_rows, num_cols, tile_size = 1, 1, 8.0
    tile_origins = np.zeros((1, 1, 3), np.float32)
    tile_type = np.zeros(1, np.int32)
    types = ("flat",)

    @staticmethod
    def ray_mesh_arrays():
        s = PLANE_HALF_SIZE
        verts = np.array([[-s, -s, 0], [s, -s, 0], [s, s, 0], [-s, s, 0]], np.float32)
        return verts, np.array([0, 1, 2, 0, 2, 3], np.int32)


def env_columns(column_type: np.ndarray, num_envs: int, shares=None, stride: int = 1) -> np.ndarray:
    """Tile column of each env (int32, (N,)).

    Without ``shares`` env i plays column (i // stride) mod C, so the type shares are the column
    proportions; evaluation passes stride = number of levels cycled over the envs, so every
    (level, column) pair is played rather than level l only on columns l, l + 10, ...
    With ``shares`` (one per terrain type) exactly the largest-remainder count of envs goes to each
    type, spread round-robin over that type's columns; a positive share on a type with no column is
    refused.
    """
    column_type = np.asarray(column_type)
    if shares is None:
        return ((np.arange(num_envs) // max(1, stride)) % len(column_type)).astype(np.int32)
    counts = largest_remainder_counts(np.asarray(shares, np.float64) / np.sum(shares), num_envs)
    out = []
    for type_index, count in enumerate(counts):
        cols = np.flatnonzero(column_type == type_index)
        if count and not len(cols):
            raise ValueError(f"terrain type {type_index} has a share but no tile column")
        out.append(cols[np.arange(count) % max(len(cols), 1)])
    return np.concatenate(out).astype(np.int32)


class Go2Env(VecEnv):
    """Vectorised Go2 env for one task (or the multi-task mix).

    Args:
        task: a ``TaskCfg`` or a registered task name.
        num_envs: number of parallel worlds.
        device: ``cpu`` or ``cuda:N``.
        seed: seeds terrain, start-up randomisation and every on-device random stream.
        terrain: overrides of ``TerrainCfg`` (e.g. ``{"num_cols": 4, "border": 2.0}`` for small tests).
        sim: overrides of ``SimCfg``.
        obs_noise: uniform observation noise on (training) or off (evaluation).
        levels: freeze the curriculum and play these terrain levels (one per env, cycled).
        graph: capture the policy step as one graph (CUDA graph on GPU, Warp's CPU graph on CPU);
            False runs plain launches.
    """

    def __init__(self, task, num_envs: int, device: str = "cpu", seed: int = 0, *, terrain: dict | None = None,
                 sim: dict | None = None, obs_noise: bool = True, levels=None, graph: bool = True):  # fmt: skip
        self.task = T.load_task(task) if isinstance(task, str) else task
        self.num_envs = int(num_envs)
        self.num_actions = len(go2.JOINT_NAMES)
        self.seed = seed
        physics = dataclasses.replace(SimCfg(), **(sim or {}))
        self.dt = physics.dt * physics.substeps  # policy step [s]
        self.max_episode_length = int(round(self.task.episode_length_s / self.dt))
        self.cfg = {"task": dataclasses.asdict(self.task), "num_envs": num_envs, "seed": seed}
        self.conditioned = self.task.conditioned
        # The critic of every multi-task policy sees the terrain one-hot (asymmetric actor-critic):
        # a blind or terrain-inferring actor still learns from values that know the task.
        self.critic_conditioned = self.task.conditioned or self.task.multi_task
        n = self.num_envs

        # --- terrain and each env's tile column -------------------------------------------------
        if self.task.terrain_types == ("plane",):
            self.terrain = _PlaneTerrain()
        else:
            tcfg = TerrainCfg(types=self.task.terrain_types, proportions=self.task.terrain_proportions, seed=seed)
            self.terrain = generate_terrain(dataclasses.replace(tcfg, **(terrain or {})))
        self.task_overrides: dict[str, T.TaskCfg] = {}
        self._column_stride = 1 if levels is None else len(np.unique(np.asarray(levels)))
        layout = self._layout(None)
        self.env_terrain = layout["env_terrain"]  # host copy; with online sampling read terrain_id instead
        env_column = layout["env_column"]
        env_tasks = layout["env_tasks"]
        self.task_names = sorted({t.name for t in env_tasks} | {T.task_for_env_terrain(self.task, ty).name
                                 for ty in self.terrain.types}, key=list(T.TASKS).index)  # fmt: skip

        rng = np.random.default_rng(seed)
        if levels is not None:
            init_level = np.resize(np.asarray(levels, np.int32), n)
        else:
            init_level = kcur.initial_levels(n, min(self.task.max_init_level, self.terrain.num_rows - 1), rng)
        init_level = np.minimum(init_level, self.terrain.num_rows - 1).astype(np.int32)
        # Evaluation plays the levels it asks for: no cap then.
        cap = self.task.level_cap if levels is None else self.terrain.num_rows - 1
        start = np.minimum(init_level, cap)
        origins = self.terrain.tile_origins[start, env_column]

        simcfg = SimCfg(seed=seed, use_graph=False, spawn_yaw_range=self.task.spawn_yaw_range,
                        origins=tuple(map(tuple, origins)))  # fmt: skip
        if not isinstance(self.terrain, _PlaneTerrain):
            simcfg = dataclasses.replace(simcfg, **HEIGHTFIELD_CFG)
        simcfg = dataclasses.replace(simcfg, **(sim or {}))
        self.sim = Go2Sim(n, device, simcfg, terrain=None if isinstance(self.terrain, _PlaneTerrain) else self.terrain)
        self.device = str(self.sim.device)
        d = self.sim.device

        self.ray_mesh = terrain_ray_mesh(self.terrain, d)
        with wp.ScopedDevice(d):
            f = lambda a, dt=float: wp.array(np.asarray(a), dtype=dt)  # noqa: E731
            z = lambda *s, dt=float: wp.zeros(s, dtype=dt)  # noqa: E731
            # per-env task data (rewritten in place by apply_phase, so a captured graph stays valid)
            for name, (value, dtype) in self._env_task_arrays(layout).items():
                setattr(self, name, wp.array(value, dtype=dtype))
            self.sim.spawn_yaw_range = self.spawn_yaw_range  # one array: the spawn reads what a reset gathered
            self.tile_origins = wp.array(self.terrain.tile_origins, dtype=wp.vec3)
            self.terrain_level, self.start_level = f(init_level, wp.int32), f(start, wp.int32)
            self.level_cap = f(np.full(n, cap), wp.int32)  # per env: online sampling gives per-task caps
            self._setup_task_sampling(cap)
            self.curriculum_frozen = f([int(levels is not None)], wp.int32)
            # robot-side constants
            self.kp, self.kd = f([go2.STIFFNESS] * 12), f([go2.DAMPING] * 12)
            self.effort = f([go2.EFFORT_LIMIT] * 12)
            self.joint_lower = f([j.lower for j in go2.JOINTS])
            self.joint_upper = f([j.upper for j in go2.JOINTS])
            # step buffers
            self.joint_vel_prev, self.joint_acc, self.torques = z(n, 12), z(n, 12), z(n, 12)
            self.last_actions = z(n, 12)
            self.air_time, self.contact_time, self.last_air_time = z(n, 4), z(n, 4), z(n, 4)
            self.first_contact = z(n, 4, dt=wp.int32)
            self.commands, self.heading_target = z(n, dt=wp.vec3), z(n)
            self.step_commands, self.step_lin_vel, self.step_ang_vel = (z(n, dt=wp.vec3) for _ in range(3))
            self.is_standing, self.resample = z(n, dt=wp.int32), z(n, dt=wp.int32)
            self.episode_length = z(n, dt=wp.int32)
            self.lin_err_sum, self.ang_err_sum = z(n), z(n)
            self.success_steps = z(n, dt=wp.int32)
            self.distance, self.command_xy_norm = z(n), z(n)
            self.terminated, self.time_out = z(n, dt=wp.int32), z(n, dt=wp.int32)
            self.diverged = z(n, dt=wp.int32)
            self.reward, self.terms = z(n), z(n, len(REWARD_TERMS))
            self.episode_sums = z(n, len(REWARD_TERMS))
            self.stats = z(len(self.task_names), ke.STAT_TERMS + len(REWARD_TERMS))
            self.latest_success, self.latest_slot = z(n, dt=wp.int32), z(n, dt=wp.int32)  # -1: none yet (_start)
            self.obs, self.critic_obs = z(n, obs_dim(self.conditioned)), z(n, obs_dim(self.critic_conditioned))
            self.obs_noise_scale = f(ko.obs_noise_vector(self.conditioned))
            self.obs_noise_enable = f([1.0 if obs_noise else 0.0])
            columns = history_columns()
            self.history_columns = wp.array(columns, dtype=wp.int32)
            self.history = z(n, self.task.history_len * len(columns))  # (N, 0) when there is none
            self.rng_seed = f([seed * 7919 + 17], wp.int32)
            self.rng_counter = z(1, dt=wp.int32)
        self.scanner = HeightScanner(self.ray_mesh, n, device=d, noise_scale=0.1 if obs_noise else 0.0,
                                     seed=self.rng_seed, counter=self.rng_counter)  # fmt: skip
        self.reset_buf = self.sim.reset_mask  # the env's reset flags are the sim's reset mask
        self._q2d = self.sim.state.joint_q.reshape((n, self.sim.coords_per_world))
        self._qd2d = self.sim.state.joint_qd.reshape((n, self.sim.dofs_per_world))

        tt = wp.to_torch
        self.t_obs, self.t_critic_obs, self.t_reward = tt(self.obs), tt(self.critic_obs), tt(self.reward)
        self.t_reset, self.t_time_out, self.t_stats = tt(self.reset_buf), tt(self.time_out), tt(self.stats)
        self.t_weights, self.t_terrain_level = tt(self.weights), tt(self.terrain_level)
        self.t_start_level = tt(self.start_level)
        self.t_terminated, self.t_task_slot, self.t_terrain_id = tt(self.terminated), tt(self.task_slot), tt(self.terrain_id)
        self.t_diverged = tt(self.diverged)
        self.t_history = tt(self.history) if self.task.history_len else None
        # this step's command and base twist, before any reset (what evaluation scores)
        self.t_step_commands, self.t_step_lin_vel = tt(self.step_commands), tt(self.step_lin_vel)
        self.t_step_ang_vel = tt(self.step_ang_vel)
        self.episode_length_buf = tt(self.episode_length)
        self.log_interval = 24  # steps between log emissions (one PPO rollout)
        self._steps = 0
        # Called on the episode-statistics tensor before a log is read; under torch.distributed a sum
        # over ranks, so every rank logs (and schedules terrains) from the episodes of all ranks.
        self.reduce_stats = None

        self._start()
        self.graph = None
        if graph:  # one graph per policy step: on a CPU too, where it removes the launch overhead (~12x)
            self.capture()
        wp.synchronize_device(d)  # torch reads the first observation on its own stream

    def capture(self):
        """Record the whole policy step as one graph (CUDA; Warp can also capture on the CPU) and
        start every env afresh. Everything that varies per step lives in device arrays."""
        levels = (wp.clone(self.terrain_level), wp.clone(self.start_level))
        self._device_step()  # warm-up: every module loaded before capture
        with wp.ScopedCapture(device=self.sim.device) as capture:
            self._device_step()
        self.graph = capture.graph
        self.terrain_level.assign(levels[0])  # the two recording steps must not move the curriculum
        self.start_level.assign(levels[1])
        self._start()

    # --- construction helpers --------------------------------------------------------------------
    def _weight_row(self, task) -> np.ndarray:
        return np.array([task.rewards.weights.get(k, 0.0) for k in REWARD_TERMS], np.float32) * self.dt

    def _layout(self, shares: dict | None) -> dict:
        """Which tile column (hence terrain type and task) each env plays; see ``env_columns``."""
        col_type = np.asarray(self.terrain.tile_type, np.int32)
        share_vec = None if shares is None else [shares.get(t, 0.0) for t in self.terrain.types]
        env_column = env_columns(col_type, self.num_envs, share_vec, stride=self._column_stride)
        env_terrain = [self.terrain.types[col_type[c]] for c in env_column]
        env_tasks = [self.task_overrides.get(t.name, t) for t in
                     (T.task_for_env_terrain(self.task, ty) for ty in env_terrain)]  # fmt: skip
        return {"env_column": env_column, "env_terrain": env_terrain, "env_tasks": env_tasks}

    def _env_task_arrays(self, layout: dict) -> dict:
        """Per-env task data as (numpy value, warp dtype), from a layout."""
        tasks, terrain = layout["env_tasks"], layout["env_terrain"]
        rows = lambda fn: np.array([fn(t) for t in tasks], np.float32)  # noqa: E731
        return {
            "env_column": (layout["env_column"], wp.int32),
            "task_slot": (np.array([self.task_names.index(t.name) for t in tasks], np.int32), wp.int32),
            "terrain_id": (np.array([T.TERRAIN_IDS.index(T.TERRAIN_ID_OF_TYPE[t]) for t in terrain], np.int32), wp.int32),
            "weights": (np.stack([self._weight_row(t) for t in tasks]), float),
            "base_height_target": (rows(lambda t: t.rewards.base_height_target), float),
            "air_time_threshold": (rows(lambda t: t.rewards.air_time_threshold), float),
            "stand_height_target": (rows(lambda t: t.rewards.stand_height_target), float),
            "cmd_low": (rows(lambda t: [t.commands.vx[0], t.commands.vy[0], t.commands.wz[0]]), float),
            "cmd_high": (rows(lambda t: [t.commands.vx[1], t.commands.vy[1], t.commands.wz[1]]), float),
            "heading_range": (rows(lambda t: t.commands.heading_range), float),
            "heading_control": (np.array([int(t.commands.heading) for t in tasks], np.int32), wp.int32),
            "standing_prob": (rows(lambda t: t.commands.standing_prob), float),
            "spawn_yaw_range": (rows(lambda t: t.spawn_yaw_range if self.task.spawn_yaw_per_tile
                                     else self.task.spawn_yaw_range), float),
            # the evaluation protocol's success rule, for training-time success rates per task
            "eps_lin": (rows(lambda t: THRESHOLDS[t.name].eps_lin), float),
            "eps_ang": (rows(lambda t: THRESHOLDS[t.name].eps_ang), float),
            "rho_min": (rows(lambda t: THRESHOLDS[t.name].rho_min), float),
        }

    # Per-env task data gathered from per-task tables when an env is re-assigned at reset.
    _GATHERED = ("weights", "base_height_target", "air_time_threshold", "stand_height_target", "cmd_low", "cmd_high",
                 "heading_range", "standing_prob", "spawn_yaw_range", "eps_lin", "eps_ang", "rho_min")  # fmt: skip

    def _task_table_values(self) -> dict:
        """Per-task rows (one per task slot) of the per-env task data, current overrides applied."""
        tasks = [self.task_overrides.get(name, T.load_task(name)) for name in self.task_names]
        layout = {"env_tasks": tasks, "env_terrain": [T.TERRAIN_OF_TASK.get(t.name, "flat") for t in tasks],
                  "env_column": np.zeros(len(tasks), np.int32)}  # fmt: skip
        rows = self._env_task_arrays(layout)
        view = lambda a: a if a.ndim == 2 else a.reshape((a.shape[0], 1))  # noqa: E731
        out = {k: view(rows[k][0]).astype(np.float32) for k in self._GATHERED}
        out["heading_control"] = rows["heading_control"][0]
        return out

    def _setup_task_sampling(self, cap: int):
        """Tables for online task sampling (``set_sampling``): off until the host turns it on."""
        values = self._task_table_values()
        self._task_tables = {k: wp.array(v, dtype=float) for k, v in values.items() if k != "heading_control"}
        self._heading_table = wp.array(values["heading_control"], dtype=wp.int32)
        self._cap_table = wp.array(np.full(len(self.task_names), cap, np.int32), dtype=wp.int32)
        col_type = np.asarray(self.terrain.tile_type)
        types = self.terrain.types
        cols = [np.flatnonzero(col_type == k) for k in range(len(types))]
        table = np.zeros((len(types), max(len(c) for c in cols)), np.int32)
        for k, c in enumerate(cols):
            table[k, : len(c)] = c
        self._type_columns = wp.array(table, dtype=wp.int32)
        self._type_column_count = wp.array([len(c) for c in cols], dtype=wp.int32)
        self._type_slot = wp.array([self.task_names.index(T.task_for_env_terrain(self.task, t).name) for t in types],
                                   dtype=wp.int32)  # fmt: skip
        self._type_terrain_id = wp.array([T.TERRAIN_IDS.index(T.TERRAIN_ID_OF_TYPE[t]) for t in types], dtype=wp.int32)
        self._type_cdf = wp.array(np.cumsum(np.full(len(types), 1.0 / len(types))), dtype=float)
        self.sampling_enabled = wp.zeros(1, dtype=wp.int32)

    def set_sampling(self, terrain_shares: dict, task_caps: dict | None = None):
        """Online task sampling: from now on each resetting env draws its terrain type by these shares
        and (optionally) starts no higher than its task's cap. Host writes only; takes effect at resets."""
        shares = np.array([max(0.0, float(terrain_shares.get(t, 0.0))) for t in self.terrain.types])
        if shares.sum() <= 0:
            raise ValueError(f"terrain shares must have a positive sum, got {terrain_shares}")
        self._type_cdf.assign(np.cumsum(shares / shares.sum()).astype(np.float32))
        if task_caps:
            caps = self._cap_table.numpy()
            for name, cap in task_caps.items():
                caps[self.task_names.index(name)] = int(cap)
            self._cap_table.assign(caps)
        self.sampling_enabled.fill_(1)

    def apply_phase(self, *, terrain_shares: dict | None = None, level_cap: int | dict | None = None,
                    task_overrides: dict[str, T.TaskCfg] | None = None, init_level_max: int | None = None,
                    level_seed: int = 0):  # fmt: skip
        """Switch to a training phase: which terrain types the envs play (by share), the level cap
        (one for all, or terrain type -> cap with the types not named uncapped), per-task config
        overrides and, with ``init_level_max``, fresh curriculum levels U{0..init_level_max} for every
        env (drawn from (seed, level_seed), so a resumed run redraws the same). Host-side writes into
        the existing arrays, then every env is re-spawned; the captured graph stays valid."""
        if task_overrides is not None:
            self.task_overrides = dict(task_overrides)
            for name, value in self._task_table_values().items():
                (self._heading_table if name == "heading_control" else self._task_tables[name]).assign(value)
        layout = self._layout(terrain_shares)
        self.env_terrain = layout["env_terrain"]
        for name, (value, _) in self._env_task_arrays(layout).items():
            getattr(self, name).assign(value)
        if isinstance(level_cap, dict):
            top = self.terrain.num_rows - 1
            self.level_cap.assign(np.array([level_cap.get(t, top) for t in self.env_terrain], np.int32))
            by_task = {T.task_for_env_terrain(self.task, t).name: c for t, c in level_cap.items()}
            self._cap_table.assign(np.array([by_task.get(n, top) for n in self.task_names], np.int32))
        elif level_cap is not None:
            self.level_cap.fill_(int(level_cap))
            self._cap_table.fill_(int(level_cap))
        if init_level_max is not None:
            self.redraw_levels(init_level_max, level_seed)
        self._place_all()  # on the new columns (before, envs re-spawned on their old tiles)
        self._start()
        wp.synchronize_device(self.sim.device)  # torch reads the new observations on its own stream

    def redraw_levels(self, init_level_max: int, level_seed: int = 0):
        """Every env's curriculum level drawn afresh from U{0..init_level_max}, as a new run's env
        draws them (the seed's phases were each a new run); deterministic in (seed, level_seed)."""
        rng = np.random.default_rng([self.seed, int(level_seed)])
        top = min(int(init_level_max), self.terrain.num_rows - 1)
        self.terrain_level.assign(kcur.initial_levels(self.num_envs, top, rng))

    def curriculum_state(self) -> dict:
        """What a checkpoint keeps of the env so that a resumed run goes on where it stopped: each
        terrain type's env levels (in env order; with online sampling an env may play another type
        after the resume) and the position of the on-device random streams. Plain ints only."""
        levels, types = self.terrain_level.numpy(), self.terrain_id.numpy()
        return {"terrain_level": {T.TERRAIN_IDS[k]: levels[types == k].tolist() for k in np.unique(types).tolist()},
                "rng_counter": int(self.rng_counter.numpy()[0])}  # fmt: skip

    def restore_curriculum(self, state: dict, with_levels: bool = True):
        """Undo a restart's loss of the curriculum: give the envs of each terrain type the saved
        levels of that type (cycled where the counts differ; ``with_levels=False`` keeps the env's,
        for a phase that draws its own), continue the random streams, and re-spawn every env on its
        tile."""
        levels, types = self.terrain_level.numpy(), self.terrain_id.numpy()
        for name, saved in (state["terrain_level"] if with_levels else {}).items():
            envs = np.flatnonzero(types == T.TERRAIN_IDS.index(name))
            if len(envs) and len(saved):
                levels[envs] = np.resize(np.asarray(saved, np.int32), len(envs))
        self.terrain_level.assign(np.clip(levels, 0, self.terrain.num_rows - 1).astype(np.int32))
        self.rng_counter.fill_(int(state["rng_counter"]))
        self._caps_from_slots()
        self._place_all()
        self._start()
        wp.synchronize_device(self.sim.device)  # torch reads the new observations on its own stream

    # Per-env arrays an episode carries from one step to the next, beside the sim's own
    # (``Go2Sim.episode_state``): the task and tile each env plays, its levels, the previous step's
    # joint velocities and actions, foot air times, its command, episode counters and sums, its
    # latest outcome, the observation history and the random streams' position. The per-env task
    # data (weights, command ranges, ...) follow from the task slot; the rest is rebuilt each step.
    EPISODE_ARRAYS = ("env_column", "task_slot", "terrain_id", "terrain_level", "start_level", "joint_vel_prev",
                      "last_actions", "air_time", "contact_time", "last_air_time", "first_contact", "commands",
                      "heading_target", "is_standing", "episode_length", "lin_err_sum", "ang_err_sum",
                      "success_steps", "episode_sums", "latest_success", "latest_slot", "history",
                      "rng_counter")  # fmt: skip

    def episode_state(self) -> dict:
        """Every env's episode in progress, as tensors (a checkpoint loads with weights_only=True).
        A resume that restores it goes on with the same episodes; one without re-spawns every env
        at once, which sets their clocks to 0, so they time out and move their curriculum levels in
        lockstep for a while (the dip after each chunk's start in the learning curves)."""
        sim = self.sim.episode_state()
        out = {name: torch.from_numpy(getattr(self, name).numpy().copy()) for name in self.EPISODE_ARRAYS}
        return {**out, "sim": {k: torch.from_numpy(v.copy()) for k, v in sim.items()}}

    def restore_episodes(self, state: dict):
        """Continue the episodes ``episode_state`` saved, from an env of the same task and size:
        the arrays back, each env's task data from its task slot, and the observation the saved
        env's last step wrote (its noise drawn with the random stream's position of that step)."""
        cols, rows = len(self.terrain.tile_type), self.terrain.num_rows
        if int(state["env_column"].max()) >= cols or int(state["terrain_level"].max()) >= rows:
            raise ValueError(f"saved episodes play tiles outside this env's terrain ({rows} rows x {cols} columns)")
        for name in self.EPISODE_ARRAYS:
            assign_saved(getattr(self, name), state[name].numpy(), name)
        self.sim.restore_episode_state({k: v.numpy() for k, v in state["sim"].items()})
        slot = self.task_slot.numpy()
        for name in self._GATHERED:
            array = getattr(self, name)
            array.assign(self._task_tables[name].numpy()[slot].reshape(array.shape))
        self.heading_control.assign(self._heading_table.numpy()[slot])
        self._caps_from_slots()
        counter = int(self.rng_counter.numpy()[0])
        self.rng_counter.fill_(counter - 1)  # the last step drew its noise, then advanced the stream
        self._observe(history=False)  # the history already holds that observation
        self.rng_counter.fill_(counter)
        wp.synchronize_device(self.sim.device)  # torch reads the observations on its own stream

    def _caps_from_slots(self):
        """Under online sampling each env's level cap is its task's (``set_sampling``'s table)."""
        if self.sampling_enabled.numpy()[0]:
            self.level_cap.assign(self._cap_table.numpy()[self.task_slot.numpy()])

    def _place_all(self):
        """Every env's start level (its level under its cap) and spawn point on its current column,
        where no reset kernel placed them: after a phase switch moved envs or a resume set levels."""
        levels, caps = self.terrain_level.numpy(), self.level_cap.numpy()
        start = np.where(caps >= 0, np.minimum(levels, caps), levels).astype(np.int32)
        self.start_level.assign(start)
        self.sim.origins.assign(self.terrain.tile_origins[start, self.env_column.numpy()])

    def _start(self):
        """Reset every env (construction, capture, phase switch): spawn, fresh episode counters and
        commands, zero actions, first observation. Curriculum levels are kept."""
        for counter in (self.episode_length, self.lin_err_sum, self.ang_err_sum, self.success_steps,
                        self.sim.actions, self.last_actions):  # fmt: skip
            counter.zero_()
        self.reset_buf.fill_(1)
        self.sim.reset()
        self._reset_buffers()
        self._launch(kc.command_kernel, [self.reset_buf, self.cmd_low, self.cmd_high, self.heading_range,
                     self.heading_control, self.standing_prob, self.sim.base_quat, 0.5, self.rng_seed,
                     self.rng_counter], [self.commands, self.heading_target, self.is_standing])  # fmt: skip
        self._observe()
        self.reset_buf.zero_()
        self.stats.zero_()
        self.latest_success.fill_(-1)  # outcomes before a (re)start are of another start

    def _launch(self, kernel, inputs, outputs, dim=None):
        wp.launch(kernel, dim=dim or self.num_envs, inputs=inputs, outputs=outputs, device=self.sim.device)

    # --- the policy step (device only; captured as one graph on GPU) ------------------------------
    def _device_step(self):
        self.sim.physics_step()
        self._post_physics_step()

    def _post_physics_step(self):
        """Everything of the policy step after the physics: terms, terminations, resets, commands,
        the next observation (timed alone by ``bench env --full-step``)."""
        s, n, dt = self.sim, self.num_envs, self.dt
        self._launch(ke.advance_episode_kernel, [self.commands, s.base_lin_vel, s.base_ang_vel,
                     int(round(self.task.commands.resample_s / dt)), self.eps_lin, self.eps_ang],
                     [self.episode_length, self.lin_err_sum, self.ang_err_sum, self.success_steps, self.resample,
                      self.step_commands, self.step_lin_vel, self.step_ang_vel])  # fmt: skip
        self._launch(kr.joint_acc_kernel, [s.joint_vel, dt], [self.joint_vel_prev, self.joint_acc])
        self._launch(kr.torque_kernel, [s.joint_pos, s.joint_vel, s.joint_target, self.kp, self.kd, self.effort],
                     [self.torques])  # fmt: skip
        self._launch(kct.feet_air_time_kernel, [s.foot_force, dt, kct.FOOT_CONTACT_THRESHOLD],
                     [self.air_time, self.contact_time, self.first_contact, self.last_air_time])  # fmt: skip
        self.scanner.update(s.base_pos, s.base_quat)
        self._launch(kt.termination_kernel, [s.base_force, self.episode_length, self.max_episode_length,
                     kt.BASE_CONTACT_THRESHOLD, self._q2d, self._qd2d, s.joint_pos, s.joint_vel, s.capacity_overflow],
                     [self.terminated, self.time_out, self.reset_buf, self.diverged])  # fmt: skip
        self._launch(kr.reward_kernel, [s.base_lin_vel, s.base_ang_vel, s.projected_gravity, self.commands,
                     self.scanner.base_height, self.scanner.num_hits, s.joint_pos, self.joint_acc, self.torques,
                     s.actions, self.last_actions, s.default_joint_pos, self.joint_lower, self.joint_upper,
                     s.thigh_calf_force, self.last_air_time, self.first_contact, self.weights,
                     self.base_height_target, self.air_time_threshold, self.stand_height_target, self.diverged],
                     [self.reward, self.terms, self.episode_sums])  # fmt: skip
        # --- episodes that ended: statistics, curriculum, re-spawn -----------------------------
        self._launch(ke.episode_end_kernel, [self.reset_buf, self.terminated, self.time_out, self.diverged,
                     self.episode_sums, self.task_slot, self.start_level, s.base_pos, s.origins, self.commands,
                     self.rho_min],
                     [self.episode_length, self.lin_err_sum, self.ang_err_sum, self.success_steps, self.distance,
                      self.command_xy_norm, self.resample, self.stats, self.latest_success,
                      self.latest_slot])  # fmt: skip
        self._assign_tasks()
        self._launch(kcur.terrain_curriculum_kernel, [self.reset_buf, self.distance, self.command_xy_norm,
                     float(self.task.episode_length_s), float(self.terrain.tile_size), int(self.terrain.num_rows),
                     self.level_cap, self.curriculum_frozen, self.rng_seed, self.rng_counter],
                     [self.terrain_level, self.start_level])  # fmt: skip
        self._launch(ke.place_on_tiles_kernel, [self.reset_buf, self.start_level, self.env_column, self.tile_origins],
                     [s.origins])  # fmt: skip
        s.reset()
        self._reset_buffers()
        wp.launch(ke.clear_actions_kernel, dim=(n, 12), inputs=[self.reset_buf], outputs=[s.actions], device=s.device)
        # --- commands (resampled at reset and every resample_s), then the next observation ------
        self._launch(kc.command_kernel, [self.resample, self.cmd_low, self.cmd_high, self.heading_range,
                     self.heading_control, self.standing_prob, s.base_quat, 0.5, self.rng_seed, self.rng_counter],
                     [self.commands, self.heading_target, self.is_standing])  # fmt: skip
        self._observe(only_reset=True)
        wp.copy(self.last_actions, s.actions)
        self._launch(kc.advance_counter_kernel, [], [self.rng_counter], dim=1)

    def _assign_tasks(self):
        """Online task sampling for resetting envs (a no-op unless ``set_sampling`` turned it on)."""
        on = self.sampling_enabled
        self._launch(ke.sample_task_kernel, [self.reset_buf, on, self._type_cdf, self._type_columns,
                     self._type_column_count, self._type_slot, self._type_terrain_id, self.rng_seed, self.rng_counter],
                     [self.env_column, self.task_slot, self.terrain_id])  # fmt: skip
        for name in self._GATHERED:
            per_env = getattr(self, name)
            per_env = per_env if per_env.ndim == 2 else per_env.reshape((self.num_envs, 1))
            table = self._task_tables[name]
            wp.launch(ke.gather_task_rows_kernel, dim=per_env.shape, inputs=[self.reset_buf, on, self.task_slot, table],
                      outputs=[per_env], device=self.sim.device)  # fmt: skip
        self._launch(ke.gather_task_ints_kernel, [self.reset_buf, on, self.task_slot, self._heading_table],
                     [self.heading_control])  # fmt: skip
        self._launch(ke.gather_task_ints_kernel, [self.reset_buf, on, self.task_slot, self._cap_table], [self.level_cap])

    def _reset_buffers(self):
        self._launch(kct.feet_air_time_reset_kernel, [self.reset_buf],
                     [self.air_time, self.contact_time, self.first_contact, self.last_air_time])  # fmt: skip
        self._launch(kr.reward_reset_kernel, [self.reset_buf, self.sim.joint_vel], [self.episode_sums, self.joint_vel_prev])

    def _observe(self, only_reset: bool = False, history: bool = True):
        """Write the observation; the scan is re-cast for re-spawned envs only (or all at start);
        ``history``: push it onto the observation history too."""
        s = self.sim
        self.scanner.update(s.base_pos, s.base_quat, self.reset_buf if only_reset else None)
        self._launch(ko.obs_kernel, [s.base_lin_vel, s.base_ang_vel, s.projected_gravity, self.commands, s.joint_pos,
                     s.default_joint_pos, s.joint_vel, s.actions, self.scanner.scan, self.scanner.scan,
                     self.terrain_id, int(self.critic_conditioned), self.obs_noise_scale, self.obs_noise_enable,
                     self.rng_seed, self.rng_counter], [self.obs, self.critic_obs])  # fmt: skip
        if self.task.history_len and history:
            self._launch(ko.obs_history_kernel, [self.obs, self.history_columns, self.reset_buf], [self.history])

    def close(self) -> None:
        """Free the env and its worlds now (``Go2Sim.close``); the env is unusable afterwards."""
        sim = self.__dict__.get("sim")
        self.__dict__.clear()
        if sim is not None:
            sim.close()

    # --- rsl-rl VecEnv -------------------------------------------------------------------------
    def get_observations(self) -> TensorDict:
        """Groups: ``policy`` (actor), ``critic`` (noise-free), two label groups that are no model's
        input: ``task`` (each env's task slot, (N, 1), by which PCGrad splits its losses) and
        ``terrain`` (the terrain id, (N, 1), the terrain classifier's training label), and, when the
        task has a ``history_len``, ``history`` ((N, history_len * 45), the policy observation's
        proprioceptive segments of the last steps, newest first; the terrain classifier's input)."""
        return self._observations()

    def _observations(self) -> TensorDict:
        """Copies, not views: the next step writes the env's buffers in place, and rsl-rl keeps the
        observation it acted on until that step has run (a view handed out by get_observations made
        the first transition after a start store the next step's observation)."""
        return TensorDict({"policy": self.t_obs.clone(), "critic": self.t_critic_obs.clone(), **self._extra_groups()},
                          batch_size=[self.num_envs])  # fmt: skip

    def _extra_groups(self) -> dict:
        groups = {"task": self.t_task_slot.unsqueeze(1).float(), "terrain": self.t_terrain_id.unsqueeze(1).float()}
        if self.t_history is not None:
            groups["history"] = self.t_history.clone()
        return groups

    def step(self, actions: torch.Tensor):
        self.sim.t.actions.copy_(torch.clamp(actions, -100.0, 100.0))
        if self.graph is not None and self.sim.device.is_cuda:
            # Warp runs on its own stream: order it after torch's writes and torch's reads after it.
            torch_stream = wp.stream_from_torch()
            warp_stream = wp.get_stream(self.sim.device)
            warp_stream.wait_stream(torch_stream)
            wp.capture_launch(self.graph, stream=warp_stream)
            torch_stream.wait_stream(warp_stream)
        elif self.graph is not None:
            wp.capture_launch(self.graph)  # a CPU graph (tests capture one to prove the step capturable)
        else:
            self._device_step()
        self._steps += 1
        extras = {"time_outs": self.t_time_out.bool().clone()}
        if self._steps % self.log_interval == 0:
            extras["log"] = self.pop_log()
        return self._observations(), self.t_reward.clone(), self.t_reset.bool().clone(), extras

    def pop_log(self) -> dict:
        """Statistics of the episodes finished since the last call (one host read), then cleared;
        ``latest_*``: each env's latest finished episode, whenever it ended (one outcome per env)."""
        self._launch(ke.latest_outcome_stats_kernel, [self.latest_success, self.latest_slot], [self.stats])
        if self.sim.device.is_cuda:  # torch reads the sums on its own stream: after Warp's
            wp.stream_from_torch().wait_stream(wp.get_stream(self.sim.device))
        if self.reduce_stats is not None:
            self.reduce_stats(self.t_stats)
        stats = self.t_stats.cpu().numpy().astype(np.float64)
        self.stats.zero_()
        # the curriculum's own level, and the level played (under a level cap, lower)
        log = {"Curriculum/terrain_level": float(self.t_terrain_level.float().mean()),
               "Curriculum/played_level": float(self.t_start_level.float().mean())}  # fmt: skip
        total = stats[:, ke.STAT_EPISODES].sum()
        rows = [("all", stats.sum(0))] + (list(zip(self.task_names, stats)) if len(self.task_names) > 1 else [])
        for name, row in rows:
            prefix = "Episode" if name == "all" else f"Task/{name}"
            if row[ke.STAT_LATEST_ENVS] > 0:
                log[f"{prefix}/latest_envs"] = row[ke.STAT_LATEST_ENVS]
                log[f"{prefix}/latest_success_rate"] = row[ke.STAT_LATEST_SUCCESS] / row[ke.STAT_LATEST_ENVS]
            eps = row[ke.STAT_EPISODES]
            if eps == 0:
                continue
            log[f"{prefix}/episodes"] = eps
            log[f"{prefix}/failure_rate"] = row[ke.STAT_FAILED] / eps
            log[f"{prefix}/success_rate"] = row[ke.STAT_SUCCESS] / eps
            log[f"{prefix}/length_s"] = row[ke.STAT_LENGTH] / eps * self.dt
            log[f"{prefix}/lin_vel_error"] = row[ke.STAT_LIN_ERR] / eps
            log[f"{prefix}/ang_vel_error"] = row[ke.STAT_ANG_ERR] / eps
            log[f"{prefix}/terrain_level"] = row[ke.STAT_LEVEL] / eps
            log[f"{prefix}/diverged"] = row[ke.STAT_DIVERGED]
            if name != "all":
                log[f"{prefix}/sampling_share"] = eps / total
                log[f"{prefix}/reward"] = row[ke.STAT_TERMS:].sum() / eps
            for k, term in enumerate(REWARD_TERMS):
                if name == "all":
                    log[f"Episode_Reward/{term}"] = row[ke.STAT_TERMS + k] / eps / self.task.episode_length_s
        return {k: float(v) for k, v in log.items()}  # plain floats: logs reach checkpoints and JSON

    def set_task_weights(self, weights_by_task: dict[str, dict]):
        """Replace the reward weights of the envs of each named task (outside the graph; no recapture)."""
        slot = wp.to_torch(self.task_slot)
        for name, weights in weights_by_task.items():
            row = torch.tensor([weights.get(k, 0.0) for k in REWARD_TERMS], dtype=torch.float32) * self.dt
            mask = slot == self.task_names.index(name)
            self.t_weights[mask] = row.to(self.t_weights.device)

