"""Tasks as data: A1, A2, B1, B2, C2 and the multi-task mix (SPEC.md "Tasks", thesis table 10).

A task is a frozen ``TaskCfg``; nothing mutates a config at run time. ``load_task(name)`` returns the
registered config (immutable, so sharing is safe); ``with_overrides`` makes a changed copy and
refuses unknown keys by name.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

TERRAIN_IDS = ("flat", "rough", "stairs", "gap")  # the 4-dim one-hot order
TASK_OF_TERRAIN = {"flat": "A2", "rough": "B1", "stairs": "B2", "gap": "C2"}  # multi-task: terrain -> task
TERRAIN_OF_TASK = {"A1": "flat", "A2": "flat", "B1": "rough", "B2": "stairs", "C2": "gap"}


@dataclass(frozen=True)
class CommandCfg:
    """Velocity command distribution; resampled every ``resample_s``."""

    vx: tuple[float, float]  # [m/s]
    vy: tuple[float, float]  # [m/s]
    wz: tuple[float, float]  # [rad/s]; with heading control this clips the heading controller's output
    heading: bool = False  # wz from a heading target: wz = clip(stiffness * wrap(heading - yaw))
    heading_range: tuple[float, float] = (-math.pi, math.pi)  # [rad]
    heading_stiffness: float = 0.5
    standing_prob: float = 0.0  # share of envs given a zero command
    resample_s: float = 10.0


@dataclass(frozen=True)
class RewardCfg:
    """Term weights (multiplied by the policy dt in the env) and term parameters."""

    weights: dict = field(default_factory=dict)  # term name (kernels.terms.REWARD_TERMS) -> weight
    base_height_target: float = 0.38  # [m] above the terrain (mean of the height-scan hits)
    air_time_threshold: float = 0.5  # [s]
    stand_height_target: float = 0.38  # [m]


@dataclass(frozen=True)
class Anneal:
    """Linear change of a reward weight from ``start`` to the task's weight over the first ``fraction`` of training."""

    term: str
    start: float
    fraction: float


@dataclass(frozen=True)
class TaskCfg:
    name: str
    family: str
    terrain_types: tuple[str, ...]  # sub-terrain types by column group; ("plane",) = infinite plane
    terrain_proportions: tuple[float, ...]
    commands: CommandCfg
    rewards: RewardCfg
    max_init_level: int = 0  # initial curriculum level ~ U{0..max_init_level}
    level_cap: int = 9  # start level = min(curriculum level, cap)
    spawn_yaw_range: float = math.pi  # reset yaw ~ U(-r, r) [rad]
    # multi-task: each env spawns with its tile's task's yaw range (C2 +-pi, B2 +-0.2), as that task is
    # evaluated, instead of spawn_yaw_range for every env
    spawn_yaw_per_tile: bool = False
    conditioned: bool = False  # append the 4-dim terrain one-hot to the observation
    multi_task: bool = False  # per-env task from the tile's terrain type (TASK_OF_TERRAIN)
    anneal: tuple[Anneal, ...] = ()
    init_from: str | None = None  # task whose checkpoint a specialist starts from (C2 from A2)
    actor: str = "mlp"  # "mlp", or "terrain_inference" (a scan classifier feeds the policy; train.models)
    history_len: int = 0  # policy steps of proprioception in the "history" observation group (0 = none)
    episode_length_s: float = 20.0

    def __post_init__(self):  # a bad task is refused when it is made, with the field named
        if self.history_len < 0:
            raise ValueError(f"TaskCfg.history_len must be >= 0, got {self.history_len}")
        if len(self.terrain_proportions) != len(self.terrain_types):
            raise ValueError(f"TaskCfg.terrain_proportions has {len(self.terrain_proportions)} entries for "
                             f"{len(self.terrain_types)} terrain types")  # fmt: skip
        if self.episode_length_s <= 0:
            raise ValueError(f"TaskCfg.episode_length_s must be > 0, got {self.episode_length_s}")


def _weights(track_lin, track_ang, air, orient, height, undesired=0.0, torques=-1e-5, action_rate=-0.01,
             pos_limits=0.0, stand_still=0.0, stand_height=0.0) -> dict:  # fmt: skip
    return {
        "track_lin_vel_xy_exp": track_lin, "track_ang_vel_z_exp": track_ang, "feet_air_time": air,
        "flat_orientation_l2": orient, "base_height_l2": height, "undesired_contacts": undesired,
        "dof_torques_l2": torques, "dof_acc_l2": -2.5e-7, "action_rate_l2": action_rate,
        "dof_pos_limits": pos_limits, "lin_vel_z_l2": -2.0, "ang_vel_xy_l2": -0.05,
        "stand_still": stand_still, "stand_base_height": stand_height,
    }  # fmt: skip


OMNI = CommandCfg(vx=(-1.0, 1.0), vy=(-1.0, 1.0), wz=(-1.0, 1.0), heading=True)

A1 = TaskCfg(
    "A1", "A", ("plane",), (1.0,),
    CommandCfg(vx=(0.35, 1.0), vy=(0.0, 0.0), wz=(0.0, 0.0), standing_prob=0.2),
    RewardCfg(_weights(1.5, 0.75, 0.25, -2.5, -5.0, stand_still=-0.15, stand_height=-2.0), 0.38, 0.5, 0.38),
)  # fmt: skip
A2 = TaskCfg("A2", "A", ("plane",), (1.0,), OMNI, RewardCfg(_weights(1.5, 0.75, 0.25, -2.5, -4.0), 0.40, 0.5))
B1 = TaskCfg("B1", "B", ("rough",), (1.0,), OMNI,
             RewardCfg(_weights(2.0, 1.0, 0.25, -5.0, -10.0, undesired=-1.0), 0.38, 0.5), max_init_level=5)  # fmt: skip
B2 = TaskCfg(
    "B2", "B", ("stairs",), (1.0,), CommandCfg(vx=(0.4, 0.9), vy=(0.0, 0.0), wz=(0.0, 0.0)),
    RewardCfg(_weights(1.5, 0.75, 0.04, -2.0, -3.5, undesired=-0.7, torques=-2e-5, action_rate=-0.003,
                       pos_limits=-2.0), 0.42, 0.35),
    max_init_level=1, spawn_yaw_range=0.2,
    anneal=(Anneal("base_height_l2", -10.0, 0.35), Anneal("flat_orientation_l2", -5.0, 0.35)),
)  # fmt: skip
C2 = TaskCfg(
    "C2", "C", ("gap",), (1.0,), CommandCfg(vx=(0.4, 0.8), vy=(-0.1, 0.1), wz=(-0.2, 0.2)),
    RewardCfg(_weights(2.0, 1.0, 0.08, -5.0, -10.0, undesired=-1.0, pos_limits=-0.5), 0.37, 0.20),
    max_init_level=0, init_from="A2",
)  # fmt: skip
MTL = TaskCfg(
    "MTL", "multi", TERRAIN_IDS, (0.35, 0.35, 0.15, 0.15), OMNI, A2.rewards,
    max_init_level=1, level_cap=2, spawn_yaw_range=0.2, conditioned=True, multi_task=True,
)  # fmt: skip
# the seed's multi-task policy with each tile's own spawn yaw: its gap envs then meet the pits at
# every angle, as protocol C2 spawns them (results/cpu/spawn_yaw)
MTL_YAW = dataclasses.replace(MTL, name="MTL-yaw", spawn_yaw_per_tile=True)
# the actor sees only the 235 observations; its critic, as every multi-task critic, the one-hot too
MTL_BLIND = dataclasses.replace(MTL, name="MTL-blind", conditioned=False)
# the classifier reads the scan and the last 5 policy steps (0.1 s) of proprioception
MTL_INFER = dataclasses.replace(MTL_BLIND, name="MTL-infer", actor="terrain_inference", history_len=5)
# MTL-infer with each tile's own spawn yaw: MTL-infer_s0 read 0.83 on C2 under the protocol and 0.97
# spawning with the training yaw (results/cpu/spawn_yaw/infer_s0.json)
MTL_INFER_YAW = dataclasses.replace(MTL_INFER, name="MTL-infer-yaw", spawn_yaw_per_tile=True)

TASKS: dict[str, TaskCfg] = {t.name: t for t in (A1, A2, B1, B2, C2, MTL, MTL_YAW, MTL_BLIND, MTL_INFER,
                                                 MTL_INFER_YAW)}

# Held-out terrains (SPEC.md "Terrain", beyond the seed): evaluation tasks no policy trains on by
# default. Each is the benchmark task it derives from with the terrain swapped (commands, spawn yaw,
# success thresholds kept), so SR on it reads as that task's skill carried to unseen ground; a
# conditioned policy is told the base task's terrain, the nearest it knows.
HELD_OUT_BASE: dict[str, tuple[str, str]] = {  # task -> (base task, terrain type)
    "C1": ("C2", "stepping_stones"),  # the seed's name for stepping stones
    "H1": ("B1", "pyramid_slope"),
    "H2": ("B1", "discrete_obstacles"),
    "H3": ("B1", "wave"),
}
TASKS.update({name: dataclasses.replace(TASKS[base], name=name, terrain_types=(terrain,))
              for name, (base, terrain) in HELD_OUT_BASE.items()})
TERRAIN_OF_TASK.update({name: TERRAIN_OF_TASK[base] for name, (base, _) in HELD_OUT_BASE.items()})
# the trained terrain (one-hot slot) each terrain type reads as: itself, or its held-out task's base's
TERRAIN_ID_OF_TYPE: dict[str, str] = {**{t: t for t in TERRAIN_IDS},
                                      **{ty: TERRAIN_OF_TASK[b] for b, ty in HELD_OUT_BASE.values()}}
SPECIALISTS = ("A1", "A2", "B1", "B2", "C2")
DESCRIPTIONS = {
    "A1": "flat, forward 0.35..1.0 m/s, 20 % standing",
    "A2": "flat, omnidirectional with heading control",
    "B1": "rough (uniform noise up to 6 cm), omnidirectional",
    "B2": "inverted pyramid stairs 4..16 cm, forward climbing, annealed posture terms",
    "C2": "2 m platform ringed by a gap up to 20 cm, forward-biased; starts from A2",
    "MTL": "multi-task: flat/rough/stairs/gap 35/35/15/15, per-env task weights, terrain one-hot (239 obs)",
    "MTL-yaw": "multi-task as MTL, each env spawning with its tile's task's yaw (gaps +-pi, stairs +-0.2 rad)",
    "MTL-blind": "multi-task, the actor without the one-hot (235 obs; only its critic sees it): terrain from the scan",
    "MTL-infer": "multi-task, 235 obs; a classifier on the height scan and 0.1 s of proprioception infers the terrain",
    "MTL-infer-yaw": "as MTL-infer, each env spawning with its tile's task's yaw (gaps +-pi, stairs +-0.2 rad)",
    "C1": "held out: stepping stones (0.8 -> 0.4 m stones, 0.10 -> 0.25 m pits), as C2 otherwise",
    "H1": "held out: pyramid slope up to 0.4 rise/run to a 2 m platform, as B1 otherwise",
    "H2": "held out: 40 boxes 0.05 -> 0.20 m high, as B1 otherwise",
    "H3": "held out: egg-crate waves up to 0.2 m, as B1 otherwise",
}


def load_task(name: str) -> TaskCfg:
    """The registered task ``name``; a one-line ValueError lists the allowed names otherwise."""
    if name not in TASKS:
        raise ValueError(f"unknown task {name!r}; allowed: {', '.join(TASKS)}")
    return TASKS[name]


def task_for_env_terrain(task: TaskCfg, terrain_type: str) -> TaskCfg:
    """The task whose commands and reward weights an env on ``terrain_type`` gets."""
    return load_task(TASK_OF_TERRAIN[terrain_type]) if task.multi_task else task


def _checked_value(cfg, key: str, current, value):
    """``value`` in the type of ``current`` (numbers for numbers, equal-length tuples for tuples)."""
    where = f"{type(cfg).__name__}.{key}"
    is_number = lambda v: isinstance(v, (int, float)) and not isinstance(v, bool)  # noqa: E731
    if isinstance(current, bool):
        if not isinstance(value, bool):
            raise ValueError(f"{where} must be true or false, got {value!r}")
    elif is_number(current):
        if not is_number(value):
            raise ValueError(f"{where} must be a number, got {value!r}")
    elif isinstance(current, tuple):
        if not isinstance(value, (list, tuple)) or len(value) != len(current):
            raise ValueError(f"{where} must be a list of {len(current)} values, got {value!r}")
        if all(is_number(c) for c in current) and not all(is_number(v) for v in value):
            raise ValueError(f"{where} must hold numbers, got {value!r}")
        value = tuple(value)
    return value


def with_overrides(cfg, overrides: dict):
    """A copy of a frozen dataclass with ``overrides`` (nested dicts recurse); unknown keys are refused by name."""
    names = {f.name: f for f in dataclasses.fields(cfg)}
    changes = {}
    for key, value in overrides.items():
        if key not in names:
            raise ValueError(f"unknown key {key!r} for {type(cfg).__name__}; allowed: {', '.join(names)}")
        current = getattr(cfg, key)
        if dataclasses.is_dataclass(current) and isinstance(value, dict):
            value = with_overrides(current, value)
        elif key == "weights" and isinstance(value, dict):
            unknown = set(value) - set(current)
            if unknown:
                raise ValueError(f"unknown reward term {sorted(unknown)[0]!r}; allowed: {', '.join(current)}")
            value = {**current, **value}
        else:
            value = _checked_value(cfg, key, current, value)
        changes[key] = value
    return dataclasses.replace(cfg, **changes)
