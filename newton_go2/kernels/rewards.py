"""Reward terms (Isaac Lab semantics), the weighted sum, episode sums, and the derived joint
quantities the penalties need (joint acceleration, applied PD torque).

Every term's math is a small ``@wp.func``; ``reward_kernel`` evaluates all of them per env and
writes the weighted value of each into ``terms[env, t]`` with ``t`` indexing
``terms.REWARD_TERMS``. Kernels here only read state: the bookkeeping the terms depend on (foot
air time, previous joint velocity) is updated by its own kernels, which run every step whatever
the weights are (a defect of the original was state updated inside a reward).
"""

from __future__ import annotations

import warp as wp

from .terms import (
    NUM_FEET,
    NUM_JOINTS,
    NUM_REWARD_TERMS,
    NUM_UNDESIRED_BODIES,
    reward_index,
)

TRACKING_STD = 0.5  # std of the exponential tracking kernels [m/s], [rad/s] (SPEC: all tasks)
CONTACT_THRESHOLD = 1.0  # force above which a thigh / calf counts as in contact [N]
COMMAND_THRESHOLD = 0.1  # |command| below which an env is "standing" [m/s, rad/s]

# Column of each term, resolved from REWARD_TERMS so the kernel cannot drift from the tuple.
_TRACK_LIN = wp.constant(reward_index("track_lin_vel_xy_exp"))
_TRACK_ANG = wp.constant(reward_index("track_ang_vel_z_exp"))
_FEET_AIR = wp.constant(reward_index("feet_air_time"))
_FLAT_ORI = wp.constant(reward_index("flat_orientation_l2"))
_BASE_HEIGHT = wp.constant(reward_index("base_height_l2"))
_UNDESIRED = wp.constant(reward_index("undesired_contacts"))
_TORQUES = wp.constant(reward_index("dof_torques_l2"))
_ACC = wp.constant(reward_index("dof_acc_l2"))
_ACTION_RATE = wp.constant(reward_index("action_rate_l2"))
_POS_LIMITS = wp.constant(reward_index("dof_pos_limits"))
_LIN_VEL_Z = wp.constant(reward_index("lin_vel_z_l2"))
_ANG_VEL_XY = wp.constant(reward_index("ang_vel_xy_l2"))
_STAND_STILL = wp.constant(reward_index("stand_still"))
_STAND_HEIGHT = wp.constant(reward_index("stand_base_height"))

_TermVec = wp.types.vector(length=NUM_REWARD_TERMS, dtype=wp.float32)


# ---- per-term math (unweighted) -------------------------------------------------------------
@wp.func
def track_lin_vel_xy_exp(cmd: wp.vec3, lin_vel: wp.vec3, std: float) -> float:
    ex = cmd[0] - lin_vel[0]
    ey = cmd[1] - lin_vel[1]
    return wp.exp(-(ex * ex + ey * ey) / (std * std))


@wp.func
def track_ang_vel_z_exp(cmd: wp.vec3, ang_vel: wp.vec3, std: float) -> float:
    e = cmd[2] - ang_vel[2]
    return wp.exp(-(e * e) / (std * std))


@wp.func
def feet_air_time(
    i: int, last_air_time: wp.array2d[float], first_contact: wp.array2d[wp.int32], threshold: float, cmd: wp.vec3
) -> float:
    # Rewards long steps at touchdown; gated off for (near-)zero planar commands, as in Isaac Lab.
    if wp.sqrt(cmd[0] * cmd[0] + cmd[1] * cmd[1]) <= COMMAND_THRESHOLD:
        return 0.0
    s = float(0.0)
    for f in range(NUM_FEET):
        s += (last_air_time[i, f] - threshold) * float(first_contact[i, f])
    return s


@wp.func
def height_l2(height: float, num_hits: wp.int32, target: float) -> float:
    # Over a gap every ray can miss and the height is undefined (inf / NaN): no penalty then.
    if num_hits <= 0:
        return 0.0
    e = height - target
    return e * e


@wp.func
def undesired_contacts(i: int, force: wp.array2d[float]) -> float:
    n = float(0.0)
    for b in range(NUM_UNDESIRED_BODIES):
        if force[i, b] > CONTACT_THRESHOLD:
            n += 1.0
    return n


@wp.func
def row_sum_sq(i: int, x: wp.array2d[float]) -> float:
    s = float(0.0)
    for j in range(NUM_JOINTS):
        s += x[i, j] * x[i, j]
    return s


@wp.func
def row_sum_sq_diff(i: int, a: wp.array2d[float], b: wp.array2d[float]) -> float:
    s = float(0.0)
    for j in range(NUM_JOINTS):
        d = a[i, j] - b[i, j]
        s += d * d
    return s


@wp.func
def dof_pos_limits(i: int, q: wp.array2d[float], lower: wp.array[float], upper: wp.array[float]) -> float:
    s = float(0.0)
    for j in range(NUM_JOINTS):
        s += wp.max(lower[j] - q[i, j], 0.0) + wp.max(q[i, j] - upper[j], 0.0)
    return s


@wp.func
def is_standing_command(cmd: wp.vec3) -> bool:
    # Norm over all three components (vx, vy, wz), unlike feet_air_time's planar gate.
    return wp.length(cmd) < COMMAND_THRESHOLD


@wp.func
def stand_still(i: int, q: wp.array2d[float], q_default: wp.array[float], cmd: wp.vec3) -> float:
    if not is_standing_command(cmd):
        return 0.0
    s = float(0.0)
    for j in range(NUM_JOINTS):
        s += wp.abs(q[i, j] - q_default[j])
    return s


# ---- kernels --------------------------------------------------------------------------------
@wp.kernel
def reward_kernel(
    base_lin_vel: wp.array[wp.vec3],
    base_ang_vel: wp.array[wp.vec3],
    projected_gravity: wp.array[wp.vec3],
    commands: wp.array[wp.vec3],
    base_height: wp.array[float],
    num_hits: wp.array[wp.int32],
    joint_pos: wp.array2d[float],
    joint_acc: wp.array2d[float],
    torques: wp.array2d[float],
    actions: wp.array2d[float],
    last_actions: wp.array2d[float],
    default_joint_pos: wp.array[float],
    joint_lower: wp.array[float],
    joint_upper: wp.array[float],
    thigh_calf_force: wp.array2d[float],
    feet_last_air_time: wp.array2d[float],
    feet_first_contact: wp.array2d[wp.int32],
    weights: wp.array2d[float],
    base_height_target: wp.array[float],
    air_time_threshold: wp.array[float],
    stand_height_target: wp.array[float],
    diverged: wp.array[wp.int32],
    # outputs
    reward: wp.array[float],
    terms: wp.array2d[float],
    episode_sums: wp.array2d[float],
):
    """Weighted reward of one env; dim = num_envs.

    Shapes: vec3 arrays (N,) (velocities in the base frame [m/s], [rad/s]; commands vx, vy, wz);
    base_height (N,) terrain-relative [m] with num_hits (N,) rays that hit; joint arrays (N, 12)
    [rad], [rad/s^2], [N m]; actions (N, 12); default / limit arrays (12,) [rad];
    thigh_calf_force (N, 8) [N]; feet arrays (N, 4) [s] / {0, 1}; weights (N, T) already times
    the policy dt; targets (N,) [m], air_time_threshold (N,) [s]; diverged (N,) {0, 1} from
    termination_kernel. Writes reward (N,), terms (N, T) weighted, and adds terms to episode_sums (N, T).
    A diverged world's step earns 0: its huge but finite terms, from a blown-up state, would swamp
    PPO's returns and advantage normalisation.
    """
    i = wp.tid()
    cmd = commands[i]
    v = base_lin_vel[i]
    w = base_ang_vel[i]
    g = projected_gravity[i]
    h = base_height[i]
    hits = num_hits[i]

    raw = _TermVec()
    raw[_TRACK_LIN] = track_lin_vel_xy_exp(cmd, v, TRACKING_STD)
    raw[_TRACK_ANG] = track_ang_vel_z_exp(cmd, w, TRACKING_STD)
    raw[_FEET_AIR] = feet_air_time(i, feet_last_air_time, feet_first_contact, air_time_threshold[i], cmd)
    raw[_FLAT_ORI] = g[0] * g[0] + g[1] * g[1]
    raw[_BASE_HEIGHT] = height_l2(h, hits, base_height_target[i])
    raw[_UNDESIRED] = undesired_contacts(i, thigh_calf_force)
    raw[_TORQUES] = row_sum_sq(i, torques)
    raw[_ACC] = row_sum_sq(i, joint_acc)
    raw[_ACTION_RATE] = row_sum_sq_diff(i, actions, last_actions)
    raw[_POS_LIMITS] = dof_pos_limits(i, joint_pos, joint_lower, joint_upper)
    raw[_LIN_VEL_Z] = v[2] * v[2]
    raw[_ANG_VEL_XY] = w[0] * w[0] + w[1] * w[1]
    raw[_STAND_STILL] = stand_still(i, joint_pos, default_joint_pos, cmd)
    raw[_STAND_HEIGHT] = float(0.0)
    if is_standing_command(cmd):
        raw[_STAND_HEIGHT] = height_l2(h, hits, stand_height_target[i])

    total = float(0.0)
    dropped = diverged[i] != 0
    for t in range(NUM_REWARD_TERMS):
        wt = weights[i, t]
        if dropped:
            wt = 0.0
        value = float(0.0)
        # A disabled term contributes exactly 0 (0 * inf would be NaN). A non-finite value only
        # comes from a non-finite state, which termination_kernel flags and counts; it must not
        # reach PPO's returns, where one NaN poisons every update.
        if wt != 0.0:
            value = wt * raw[t]
            if not wp.isfinite(value):
                value = 0.0
        terms[i, t] = value
        episode_sums[i, t] = episode_sums[i, t] + value
        total += value
    reward[i] = total


@wp.kernel
def joint_acc_kernel(
    joint_vel: wp.array2d[float],
    dt: float,
    # outputs
    joint_vel_prev: wp.array2d[float],
    joint_acc: wp.array2d[float],
):
    """Finite-difference joint acceleration qdd = (qd - qd_prev) / dt [rad/s^2], then
    qd_prev <- qd; dim = num_envs. joint_vel, joint_vel_prev, joint_acc: (N, 12); dt [s] is the
    interval between calls (the policy dt when called once per policy step)."""
    i = wp.tid()
    for j in range(NUM_JOINTS):
        qd = joint_vel[i, j]
        joint_acc[i, j] = (qd - joint_vel_prev[i, j]) / dt
        joint_vel_prev[i, j] = qd


@wp.kernel
def torque_kernel(
    joint_pos: wp.array2d[float],
    joint_vel: wp.array2d[float],
    joint_target: wp.array2d[float],
    kp: wp.array[float],
    kd: wp.array[float],
    effort_limit: wp.array[float],
    # outputs
    torques: wp.array2d[float],
):
    """Applied PD torque tau = clip(kp (q* - q) - kd qd, -effort, effort) [N m]; dim = num_envs.
    joint_pos, joint_vel, joint_target, torques: (N, 12); kp [N m/rad], kd [N m s/rad],
    effort_limit [N m]: (12,)."""
    i = wp.tid()
    for j in range(NUM_JOINTS):
        tau = kp[j] * (joint_target[i, j] - joint_pos[i, j]) - kd[j] * joint_vel[i, j]
        torques[i, j] = wp.clamp(tau, -effort_limit[j], effort_limit[j])


@wp.kernel
def reward_reset_kernel(
    reset: wp.array[wp.int32],
    joint_vel: wp.array2d[float],
    # outputs
    episode_sums: wp.array2d[float],
    joint_vel_prev: wp.array2d[float],
):
    """For envs with reset[i] != 0: zero episode_sums (N, T) (log them first) and set
    joint_vel_prev (N, 12) to the post-reset joint_vel, so the first joint acceleration of an
    episode is not a difference across two episodes. dim = num_envs."""
    i = wp.tid()
    if reset[i] == 0:
        return
    for t in range(NUM_REWARD_TERMS):
        episode_sums[i, t] = 0.0
    for j in range(NUM_JOINTS):
        joint_vel_prev[i, j] = joint_vel[i, j]
