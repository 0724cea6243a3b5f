"""Policy and critic observations, assembled per env in the order of ``terms.OBS_TERMS``.

The critic (privileged) row has the same layout without noise. Noise is uniform and additive,
U(-a, a) per element with amplitudes from ``obs_noise_vector`` times a global enable (1,) array,
so evaluation can switch it off without recompiling or recapturing.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from .terms import (
    NUM_JOINTS,
    NUM_SCAN_RAYS,
    NUM_TERRAIN_IDS,
    OBS_TERMS,
    obs_layout,
    obs_slice,
)

# Noise amplitude per segment (SPEC "Observation"). The height scan is noised and clipped by its
# own kernel (noise before the clip), so it gets none here; commands, actions and the one-hot are
# exact.
OBS_NOISE: dict[str, float] = {
    "base_lin_vel": 0.1,  # [m/s]
    "base_ang_vel": 0.2,  # [rad/s]
    "projected_gravity": 0.05,
    "commands": 0.0,
    "joint_pos": 0.01,  # [rad]
    "joint_vel": 1.5,  # [rad/s]
    "actions": 0.0,
    "height_scan": 0.0,
    "terrain_id": 0.0,
}
assert set(OBS_NOISE) == {name for name, _ in OBS_TERMS}


def obs_noise_vector(conditioned: bool) -> np.ndarray:
    """Per-element noise amplitude (D,) float32 for the layout of ``obs_layout(conditioned)``."""
    amps = [np.full(dim, OBS_NOISE[name], dtype=np.float32) for name, _, dim in obs_layout(conditioned)]
    return np.concatenate(amps)


# Segment offsets, resolved from the layout (the one-hot is last, so offsets are the same for
# both variants).
_LIN_VEL = wp.constant(obs_slice("base_lin_vel").start)
_ANG_VEL = wp.constant(obs_slice("base_ang_vel").start)
_GRAVITY = wp.constant(obs_slice("projected_gravity").start)
_COMMANDS = wp.constant(obs_slice("commands").start)
_JOINT_POS = wp.constant(obs_slice("joint_pos").start)
_JOINT_VEL = wp.constant(obs_slice("joint_vel").start)
_ACTIONS = wp.constant(obs_slice("actions").start)
_SCAN = wp.constant(obs_slice("height_scan").start)
_TERRAIN_ID = wp.constant(obs_slice("terrain_id").start)

# Mixed into the seed so observation noise and command draws use unrelated streams.
_RNG_SALT = wp.constant(0x5F3759DF)


@wp.func
def put_vec3(obs: wp.array2d[float], i: int, offset: int, v: wp.vec3):
    obs[i, offset + 0] = v[0]
    obs[i, offset + 1] = v[1]
    obs[i, offset + 2] = v[2]


@wp.kernel
def obs_kernel(
    base_lin_vel: wp.array[wp.vec3],
    base_ang_vel: wp.array[wp.vec3],
    projected_gravity: wp.array[wp.vec3],
    commands: wp.array[wp.vec3],
    joint_pos: wp.array2d[float],
    default_joint_pos: wp.array[float],
    joint_vel: wp.array2d[float],
    actions: wp.array2d[float],
    height_scan: wp.array2d[float],
    critic_height_scan: wp.array2d[float],
    task_id: wp.array[wp.int32],
    critic_conditioned: int,
    noise_scale: wp.array[float],
    noise_enable: wp.array[float],
    seed: wp.array[wp.int32],
    counter: wp.array[wp.int32],
    # outputs
    obs: wp.array2d[float],
    critic_obs: wp.array2d[float],
):
    """Write one env's policy row obs[i] and noise-free critic row critic_obs[i]; dim = num_envs.

    Inputs (N,) vec3: base_lin_vel [m/s], base_ang_vel [rad/s] (base frame), projected_gravity,
    commands (vx, vy, wz). joint_pos [rad], joint_vel [rad/s], actions (the last action): (N, 12);
    default_joint_pos (12,) [rad]. height_scan (N, 187): the policy's scan, already noised and
    clipped; critic_height_scan (N, 187): the scan the critic sees (the same array when there
    is no separate clean scan). task_id (N,) in [0, 4): terrain id (terms.TERRAIN_IDS) for the
    one-hot, written into the critic row only when critic_conditioned != 0. noise_scale (D,):
    obs_noise_vector for the policy row's layout; noise_enable (1,): multiplier, 0 = no noise.
    seed, counter (1,): RNG seed and step counter.
    Outputs: critic_obs (N, Dc), Dc = 239 if critic_conditioned else 235 (terms.obs_layout); obs (N, D)
    with D = Dc (the one-hot passed on, noise-free) or 235 (a blind actor beside a critic that sees
    the terrain id).
    """
    i = wp.tid()

    # Critic row: every segment, exact.
    put_vec3(critic_obs, i, _LIN_VEL, base_lin_vel[i])
    put_vec3(critic_obs, i, _ANG_VEL, base_ang_vel[i])
    put_vec3(critic_obs, i, _GRAVITY, projected_gravity[i])
    put_vec3(critic_obs, i, _COMMANDS, commands[i])
    for j in range(NUM_JOINTS):
        critic_obs[i, _JOINT_POS + j] = joint_pos[i, j] - default_joint_pos[j]
        critic_obs[i, _JOINT_VEL + j] = joint_vel[i, j]
        critic_obs[i, _ACTIONS + j] = actions[i, j]
    for r in range(NUM_SCAN_RAYS):
        critic_obs[i, _SCAN + r] = critic_height_scan[i, r]
    if critic_conditioned != 0:
        for t in range(NUM_TERRAIN_IDS):
            critic_obs[i, _TERRAIN_ID + t] = wp.where(task_id[i] == t, 1.0, 0.0)

    # Policy row: the critic row plus noise, except that the scan is the policy's own (noisy) one.
    base = wp.rand_init(seed[0] + _RNG_SALT, counter[0])
    rng = wp.rand_init(wp.int32(base), i)
    enable = noise_enable[0]
    for k in range(obs.shape[1]):
        clean = critic_obs[i, k]
        if k >= _SCAN and k < _SCAN + NUM_SCAN_RAYS:
            clean = height_scan[i, k - _SCAN]
        u = 2.0 * wp.randf(rng) - 1.0
        obs[i, k] = clean + enable * noise_scale[k] * u


@wp.kernel
def obs_history_kernel(
    obs: wp.array2d[float],
    columns: wp.array[wp.int32],
    reset: wp.array[wp.int32],
    # outputs
    history: wp.array2d[float],
):
    """history (N, H * C): obs[:, columns] of the last H policy steps, newest first (C = len(columns));
    an env that (re)starts this step fills all H with its current row. dim = num_envs, once per step
    after ``obs_kernel``."""
    i = wp.tid()
    c = columns.shape[0]
    h = history.shape[1] // c
    fill = reset[i] != 0
    for back in range(h - 1):
        k = h - 1 - back  # oldest first, so each step moves one slot back before it is overwritten
        for j in range(c):
            history[i, k * c + j] = wp.where(fill, obs[i, columns[j]], history[i, (k - 1) * c + j])
    for j in range(c):
        history[i, j] = obs[i, columns[j]]
