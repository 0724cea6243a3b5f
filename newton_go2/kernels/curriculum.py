"""Terrain-level curriculum (SPEC, Terrain / Curriculum), one thread per env, at reset.

For an env flagged in ``reset_mask`` (and ``frozen[0] == 0``):
* promote: ``distance > tile_size / 2`` -> level + 1;
* else demote: ``distance < 0.5 * |command_xy| * episode_length_s`` -> level - 1, not below 0;
* a level past the top (``>= num_rows``) -> a uniformly random level in [0, num_rows - 1].
Promotion takes precedence over demotion. Then, frozen or not, ``start_level = min(level, cap)``
with ``cap = level_cap[0]`` (a negative cap means no cap). Envs not flagged are left untouched
(both ``terrain_level`` and ``start_level``).

``distance`` [m] = |xy(base at reset) - xy(tile origin)|; ``command_xy_norm`` [m/s] is the command
active at reset. RNG for the wrap: per call ``s = rand_init(seed[0], counter[0])``, per env
``rand_init(int(s), env)``; the caller increments ``counter``.

``reset_mask`` may be a ``wp.array(dtype=wp.int32)`` or ``wp.array(dtype=wp.bool)`` of length >= N
(e.g. Newton's (world_count + 1,) world mask); launch with ``dim = N``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import warp as wp


@wp.kernel
def terrain_curriculum_kernel(
    reset_mask: wp.array(dtype=Any),
    distance: wp.array(dtype=float),
    command_xy_norm: wp.array(dtype=float),
    episode_length_s: float,
    tile_size: float,
    num_rows: int,
    level_cap: wp.array(dtype=wp.int32),
    frozen: wp.array(dtype=wp.int32),
    seed: wp.array(dtype=wp.int32),
    counter: wp.array(dtype=wp.int32),
    # outputs
    terrain_level: wp.array(dtype=wp.int32),
    start_level: wp.array(dtype=wp.int32),
):
    """dim = num_envs. distance [m] (N,), command_xy_norm [m/s] (N,); levels (N,) int32."""
    i = wp.tid()
    if i >= terrain_level.shape[0]:
        return
    if not reset_mask[i]:
        return
    level = terrain_level[i]
    if frozen[0] == 0:
        d = distance[i]
        if d > 0.5 * tile_size:
            level += 1
        elif d < 0.5 * command_xy_norm[i] * episode_length_s:
            level -= 1
        level = wp.max(level, 0)
        if level >= num_rows:
            state = wp.rand_init(wp.int32(wp.rand_init(seed[0], counter[0])), i)
            level = wp.randi(state, 0, num_rows)
        terrain_level[i] = level
    # one cap for all envs (shape (1,)) or one per env (shape (N,), e.g. per task)
    cap = level_cap[0]
    if level_cap.shape[0] > 1:
        cap = level_cap[i]
    if cap >= 0:
        level = wp.min(level, cap)
    start_level[i] = level


# explicit overloads so both mask dtypes compile up front
wp.overload(terrain_curriculum_kernel, {"reset_mask": wp.array(dtype=wp.int32)})
wp.overload(terrain_curriculum_kernel, {"reset_mask": wp.array(dtype=wp.bool)})


def initial_levels(num_envs: int, max_init_level: int, rng: np.random.Generator) -> np.ndarray:
    """Initial curriculum levels U{0..max_init_level}, int32 (num_envs,)."""
    return rng.integers(0, int(max_init_level) + 1, size=int(num_envs)).astype(np.int32)
