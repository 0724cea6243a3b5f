"""The single source of order for the MDP: reward-term names and observation segments.

Everything that is indexed by a term (reward weights, per-term logs, episode sums, observation
noise amplitudes, slices of the observation) is built from the tuples here, never from hand-typed
offsets. Pure Python (no Warp) so configs and tests can import it cheaply.
"""

from __future__ import annotations

# Robot-side counts the kernels loop over (joint order FL, FR, RL, RR x hip, thigh, calf).
NUM_JOINTS = 12
NUM_FEET = 4
NUM_UNDESIRED_BODIES = 8  # thigh + calf of each leg (undesired_contacts)
NUM_SCAN_RAYS = 187  # 17 x 11 height-scan grid

# Reward terms, in the order of the columns of the (num_envs, num_terms) weight / term matrices.
REWARD_TERMS: tuple[str, ...] = (
    "track_lin_vel_xy_exp",
    "track_ang_vel_z_exp",
    "feet_air_time",
    "flat_orientation_l2",
    "base_height_l2",
    "undesired_contacts",
    "dof_torques_l2",
    "dof_acc_l2",
    "action_rate_l2",
    "dof_pos_limits",
    "lin_vel_z_l2",
    "ang_vel_xy_l2",
    "stand_still",
    "stand_base_height",
)
NUM_REWARD_TERMS = len(REWARD_TERMS)

# Terrain ids of the conditioned multi-task policy, in one-hot order.
TERRAIN_IDS: tuple[str, ...] = ("flat", "rough", "stairs", "gap")
NUM_TERRAIN_IDS = len(TERRAIN_IDS)

# Observation segments (name, dim), in order. The last one is present only for the conditioned
# multi-task policy; obs_layout() drops it otherwise.
OBS_TERMS: tuple[tuple[str, int], ...] = (
    ("base_lin_vel", 3),  # base frame [m/s]
    ("base_ang_vel", 3),  # base frame [rad/s]
    ("projected_gravity", 3),  # unit gravity direction in the base frame
    ("commands", 3),  # vx [m/s], vy [m/s], wz [rad/s]
    ("joint_pos", 12),  # q - q_default [rad]
    ("joint_vel", 12),  # qd [rad/s]
    ("actions", 12),  # last action (policy output, unscaled)
    ("height_scan", NUM_SCAN_RAYS),  # base height - hit height - 0.5, clipped to [-1, 1] [m]
    ("terrain_id", NUM_TERRAIN_IDS),  # one-hot, conditioned multi-task policy only
)
CONDITIONING_TERM = "terrain_id"

# Proprioceptive segments kept over the last few policy steps for a terrain-inferring policy's
# classifier (TaskCfg.history_len): everything but the command and the scan.
HISTORY_TERMS: tuple[str, ...] = ("base_lin_vel", "base_ang_vel", "projected_gravity", "joint_pos", "joint_vel",
                                  "actions")  # fmt: skip


def reward_index(name: str) -> int:
    """Column of reward term ``name`` in the weight / term matrices."""
    return REWARD_TERMS.index(name)


def obs_layout(conditioned: bool) -> list[tuple[str, int, int]]:
    """Observation segments as ``(name, offset, dim)``; the one-hot only when ``conditioned``."""
    layout, offset = [], 0
    for name, dim in OBS_TERMS:
        if name == CONDITIONING_TERM and not conditioned:
            continue
        layout.append((name, offset, dim))
        offset += dim
    return layout


def obs_dim(conditioned: bool) -> int:
    """Length of the policy (and critic) observation: 235, or 239 when conditioned."""
    _, offset, dim = obs_layout(conditioned)[-1]
    return offset + dim


def obs_slice(name: str, conditioned: bool = True) -> slice:
    """Slice of segment ``name`` in an observation row (offsets do not depend on ``conditioned``
    because the one-hot is appended last)."""
    for seg, offset, dim in obs_layout(conditioned):
        if seg == name:
            return slice(offset, offset + dim)
    raise KeyError(f"no observation segment {name!r} (conditioned={conditioned})")


OBS_DIM = obs_dim(False)  # 235
OBS_DIM_CONDITIONED = obs_dim(True)  # 239
NUM_PROPRIO = obs_slice("height_scan").start  # 48


def history_columns() -> list[int]:
    """Observation columns copied into each step of the history, in ``HISTORY_TERMS`` order (45)."""
    return [c for name in HISTORY_TERMS for c in range(obs_slice(name).start, obs_slice(name).stop)]
