"""Foot air-time bookkeeping (what Isaac Lab's contact sensor does with ``track_air_time``).

This is derived state: the env launches it every policy step after physics, whatever the reward
weights are, and ``feet_air_time`` in ``rewards.py`` only reads its outputs.
"""

from __future__ import annotations

import warp as wp

from .terms import NUM_FEET

FOOT_CONTACT_THRESHOLD = 1.0  # contact force magnitude above which a foot is on the ground [N]


@wp.kernel
def feet_air_time_kernel(
    foot_force: wp.array2d[float],
    dt: float,
    threshold: float,
    # outputs
    air_time: wp.array2d[float],
    contact_time: wp.array2d[float],
    first_contact: wp.array2d[wp.int32],
    last_air_time: wp.array2d[float],
):
    """Advance the per-foot contact clocks by one call; dim = num_envs.

    foot_force (N, 4): contact force magnitude [N]; dt [s]: time between calls (the policy dt when
    called once per policy step); threshold [N] (FOOT_CONTACT_THRESHOLD).
    State (N, 4), read and written: air_time, contact_time [s], the length of the current flight /
    stance so far (the one not in progress is 0).
    Outputs (N, 4): first_contact = 1 on the call where a foot reads contact after at least one
    call in the air, else 0; last_air_time [s] = length of the flight that just ended (sum of dt
    over the calls that read no contact), set on touchdown and held until the next one.
    """
    i = wp.tid()
    for f in range(NUM_FEET):
        in_contact = foot_force[i, f] > threshold
        touchdown = in_contact and air_time[i, f] > 0.0
        if touchdown:
            last_air_time[i, f] = air_time[i, f]
            first_contact[i, f] = 1
        else:
            first_contact[i, f] = 0
        if in_contact:
            air_time[i, f] = 0.0
            contact_time[i, f] = contact_time[i, f] + dt
        else:
            air_time[i, f] = air_time[i, f] + dt
            contact_time[i, f] = 0.0


@wp.kernel
def feet_air_time_reset_kernel(
    reset: wp.array[wp.int32],
    # outputs
    air_time: wp.array2d[float],
    contact_time: wp.array2d[float],
    first_contact: wp.array2d[wp.int32],
    last_air_time: wp.array2d[float],
):
    """Zero the air-time state (N, 4) of envs with reset[i] != 0 (reset (N,)); dim = num_envs.
    A new episode starts with no flight in progress, so a foot that spawns in the air gets its
    first touchdown counted from the reset."""
    i = wp.tid()
    if reset[i] == 0:
        return
    for f in range(NUM_FEET):
        air_time[i, f] = 0.0
        contact_time[i, f] = 0.0
        first_contact[i, f] = 0
        last_air_time[i, f] = 0.0
