"""Episode ends: failure (base contact, or a diverged simulation state) and time-out.

Time-out is kept apart from termination so PPO can bootstrap the value on truncation
(rsl-rl's ``extras["time_outs"]``). Diverged states (NaN / inf anywhere, the base faster than
``DIVERGED_SPEED``, as Isaac Lab's rough env terminates, or a solver capacity overflow in the
step, which drops contacts or constraint rows and so lets bodies pass through each other) are
flagged separately too, so the env can count and log them and keep their rewards out of the batch
(a solver blow-up must be visible).
"""

from __future__ import annotations

import warp as wp

BASE_CONTACT_THRESHOLD = 1.0  # base (trunk) contact force above which the episode fails [N]
DIVERGED_SPEED = 20.0  # [m/s] base speed no Go2 reaches (top speed about 5 m/s): the solver blew up


@wp.func
def row_is_finite(i: int, x: wp.array2d[float]) -> bool:
    ok = bool(True)
    for k in range(x.shape[1]):
        if not wp.isfinite(x[i, k]):
            ok = False
    return ok


@wp.kernel
def termination_kernel(
    base_force: wp.array[float],
    episode_length: wp.array[wp.int32],
    max_episode_length: int,
    force_threshold: float,
    root_pose: wp.array2d[float],
    root_vel: wp.array2d[float],
    joint_pos: wp.array2d[float],
    joint_vel: wp.array2d[float],
    capacity_overflow: wp.array[wp.int32],
    # outputs
    terminated: wp.array[wp.int32],
    time_out: wp.array[wp.int32],
    reset: wp.array[wp.int32],
    diverged: wp.array[wp.int32],
):
    """Per-env done flags (0 / 1); dim = num_envs.

    base_force (N,): base contact force magnitude [N]; episode_length (N,): policy steps taken in
    the current episode (already incremented for this step); max_episode_length: steps (1000 for
    20 s at 50 Hz); force_threshold [N] (BASE_CONTACT_THRESHOLD).
    root_pose (N, 7) [m, quat], root_vel (N, 6) [m/s, rad/s], joint_pos (N, 12) [rad],
    joint_vel (N, 12) [rad/s]: checked for NaN / inf only; any column count works, so strided
    views of Newton's per-world joint_q / joint_qd can be passed directly.
    capacity_overflow (N,): nonzero where the solver dropped contacts or constraint rows in the
    step (``accumulate_overflow_kernel``).
    Outputs (N,): terminated = base contact or non-finite (a failure); time_out = reached the
    episode length without failing; reset = terminated | time_out; diverged = state had NaN/inf,
    a base speed |root_vel[:, 0:3]| above DIVERGED_SPEED, or a capacity overflow.
    """
    i = wp.tid()
    force = base_force[i]
    finite = wp.isfinite(force)
    finite = finite and row_is_finite(i, root_pose)
    finite = finite and row_is_finite(i, root_vel)
    finite = finite and row_is_finite(i, joint_pos)
    finite = finite and row_is_finite(i, joint_vel)
    v = wp.vec3(root_vel[i, 0], root_vel[i, 1], root_vel[i, 2])
    finite = finite and wp.length(v) <= DIVERGED_SPEED
    finite = finite and capacity_overflow[i] == 0

    failed = (not finite) or force > force_threshold
    timed_out = (not failed) and episode_length[i] >= max_episode_length

    terminated[i] = wp.where(failed, 1, 0)
    time_out[i] = wp.where(timed_out, 1, 0)
    reset[i] = wp.where(failed or timed_out, 1, 0)
    diverged[i] = wp.where(finite, 0, 1)


@wp.kernel
def accumulate_overflow_kernel(
    overflow: wp.array[wp.int32],
    ignored_bits: int,
    first_substep: int,
    # outputs
    capacity_overflow: wp.array[wp.int32],
):
    """OR one substep's per-world overflow bitmask (SolverMuJoCo's OVERFLOW observable) into
    ``capacity_overflow``, less ``ignored_bits`` (iteration limits: convergence, not capacity);
    the policy step's first substep (first_substep = 1) starts it afresh. dim = num_worlds."""
    i = wp.tid()
    bits = overflow[i] & ~ignored_bits
    if first_substep == 0:
        bits = bits | capacity_overflow[i]
    capacity_overflow[i] = bits
