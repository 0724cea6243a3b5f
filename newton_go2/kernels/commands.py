"""Velocity commands: per-env uniform sampling, standing envs, heading control.

Everything that varies (ranges, flags, the RNG seed and step counter) is a device array, so the
launch can sit inside a captured CUDA graph and the multi-task env can give each env its task's
ranges. The caller builds the resample mask (reset, or every 10 s from the episode step counter)
and advances the counter once per step (``advance_counter_kernel``).
"""

from __future__ import annotations

import warp as wp

HEADING_STIFFNESS = 0.5  # wz per rad of heading error [1/s] (SPEC, A2 / B1)

# Mixed into the seed so command draws and observation noise use unrelated streams even when
# they share the env's seed and counter arrays.
_RNG_SALT = wp.constant(0x2C1B3C6D)


@wp.func
def wrap_to_pi(angle: float) -> float:
    """Angle [rad] wrapped to (-pi, pi]."""
    return wp.atan2(wp.sin(angle), wp.cos(angle))


@wp.func
def yaw_from_quat(q: wp.quat) -> float:
    """Yaw [rad] of a unit quaternion (x, y, z, w), Z up."""
    return wp.atan2(2.0 * (q[3] * q[2] + q[0] * q[1]), 1.0 - 2.0 * (q[1] * q[1] + q[2] * q[2]))


@wp.func
def heading_yaw_rate(heading_target: float, yaw: float, stiffness: float, low: float, high: float) -> float:
    """Yaw-rate command [rad/s] that turns the base towards heading_target, clipped to the range."""
    return wp.clamp(stiffness * wrap_to_pi(heading_target - yaw), low, high)


@wp.kernel
def command_kernel(
    resample: wp.array[wp.int32],
    ranges_low: wp.array2d[float],
    ranges_high: wp.array2d[float],
    heading_range: wp.array2d[float],
    heading_control: wp.array[wp.int32],
    standing_prob: wp.array[float],
    base_quat: wp.array[wp.quat],
    heading_stiffness: float,
    seed: wp.array[wp.int32],
    counter: wp.array[wp.int32],
    # outputs
    commands: wp.array[wp.vec3],
    heading_target: wp.array[float],
    is_standing: wp.array[wp.int32],
):
    """Resample where asked, then apply heading control; dim = num_envs. Launch every step.

    resample (N,): 1 = draw a new command now. ranges_low / ranges_high (N, 3): vx, vy [m/s],
    wz [rad/s]. heading_range (N, 2): low, high [rad]. heading_control (N,): 1 = wz follows a
    heading target. standing_prob (N,): chance a resample gives a standing (all-zero) command.
    base_quat (N,): base orientation (x, y, z, w). heading_stiffness [1/s] (HEADING_STIFFNESS).
    seed, counter (1,): RNG seed and a per-step counter (same seed + counter -> same draws).
    Outputs (N,): commands (vx, vy, wz); heading_target [rad]; is_standing {0, 1} (state, held
    between resamples).
    On resample: vx, vy, wz ~ U(low, high), heading ~ U(heading_range), standing ~ B(prob).
    Every step, for heading envs: wz = clip(k wrap_to_pi(heading - yaw), wz_low, wz_high).
    Standing envs keep a zero command (heading control does not apply to them).
    """
    i = wp.tid()
    if resample[i] != 0:
        base = wp.rand_init(seed[0] + _RNG_SALT, counter[0])
        rng = wp.rand_init(wp.int32(base), i)
        cmd = wp.vec3(
            wp.randf(rng, ranges_low[i, 0], ranges_high[i, 0]),
            wp.randf(rng, ranges_low[i, 1], ranges_high[i, 1]),
            wp.randf(rng, ranges_low[i, 2], ranges_high[i, 2]),
        )
        heading_target[i] = wp.randf(rng, heading_range[i, 0], heading_range[i, 1])
        standing = wp.randf(rng) < standing_prob[i]
        is_standing[i] = wp.where(standing, 1, 0)
        if standing:
            cmd = wp.vec3(0.0, 0.0, 0.0)
        commands[i] = cmd

    if is_standing[i] == 0 and heading_control[i] != 0:
        c = commands[i]
        yaw = yaw_from_quat(base_quat[i])
        wz = heading_yaw_rate(heading_target[i], yaw, heading_stiffness, ranges_low[i, 2], ranges_high[i, 2])
        commands[i] = wp.vec3(c[0], c[1], wz)


@wp.kernel
def advance_counter_kernel(
    # outputs
    counter: wp.array[wp.int32],
):
    """counter[0] += 1; dim = 1. Launch once per policy step (inside the graph) so every step's
    random draws differ without a host-side scalar."""
    counter[0] = counter[0] + 1
