"""Per-episode bookkeeping: episode counters, tile placement at reset, and device-side log statistics.

Statistics of finished episodes are accumulated on the device (per task slot) and read by the host
only once per logging interval, so the policy step itself never waits on the host.
"""

import warp as wp

# Columns of the per-task statistics matrix (stats[task, STAT_* ...]); reward terms follow STAT_TERMS.
STAT_EPISODES = 0  # finished episodes
STAT_LENGTH = 1  # sum of episode lengths [steps]
STAT_FAILED = 2  # ended by base contact (or a non-finite state)
STAT_TIMEOUT = 3
STAT_DIVERGED = 4
STAT_LIN_ERR = 5  # sum over episodes of the per-episode mean |cmd_xy - v_xy| [m/s]
STAT_ANG_ERR = 6  # ... mean |cmd_wz - w_z| [rad/s]
STAT_LEVEL = 7  # sum of the terrain level (tile row) the episode was played on: its start level, which
# a level cap can hold below the curriculum's own level
STAT_SUCCESS = 8  # episodes that met the evaluation protocol's success rule (training-time estimate)
# Filled when the log is read (latest_outcome_stats_kernel), not per episode: envs whose latest finished
# episode was on the task, and how many of those succeeded. One outcome per env, as the evaluation
# protocol counts; pooling every finished episode over-weights envs that fall quickly (they finish
# more episodes), which reads 0.69 where 90 % of envs succeed and 10 % fall at a quarter length.
STAT_LATEST_ENVS = 9
STAT_LATEST_SUCCESS = 10
STAT_TERMS = 11  # then one column per reward term (episode sums)


@wp.kernel
def latest_outcome_stats_kernel(
    latest_success: wp.array(dtype=wp.int32),
    latest_slot: wp.array(dtype=wp.int32),
    # outputs
    stats: wp.array2d(dtype=float),
):
    """Add each env's latest finished episode (-1: none since the start) to its task's
    STAT_LATEST_* columns. dim num_envs, launched when the log is read."""
    i = wp.tid()
    ok = latest_success[i]
    if ok < 0:
        return
    wp.atomic_add(stats, latest_slot[i], STAT_LATEST_ENVS, 1.0)
    wp.atomic_add(stats, latest_slot[i], STAT_LATEST_SUCCESS, float(ok))


@wp.kernel
def advance_episode_kernel(
    commands: wp.array(dtype=wp.vec3),
    base_lin_vel: wp.array(dtype=wp.vec3),
    base_ang_vel: wp.array(dtype=wp.vec3),
    resample_steps: int,
    eps_lin: wp.array(dtype=float),
    eps_ang: wp.array(dtype=float),
    # outputs
    episode_length: wp.array(dtype=wp.int32),
    lin_err_sum: wp.array(dtype=float),
    ang_err_sum: wp.array(dtype=float),
    success_steps: wp.array(dtype=wp.int32),
    resample: wp.array(dtype=wp.int32),
    step_commands: wp.array(dtype=wp.vec3),
    step_lin_vel: wp.array(dtype=wp.vec3),
    step_ang_vel: wp.array(dtype=wp.vec3),
):
    """Count the step, accumulate tracking errors, flag commands due for resampling; dim num_envs.

    Also keeps this step's command and base-frame twist: resets later in the step overwrite the
    live buffers, and evaluation must score the step that ended the episode.
    """
    i = wp.tid()
    step_commands[i] = commands[i]
    step_lin_vel[i] = base_lin_vel[i]
    step_ang_vel[i] = base_ang_vel[i]
    t = episode_length[i] + 1
    episode_length[i] = t
    c = commands[i]
    v = base_lin_vel[i]
    lin_err = wp.length(wp.vec2(c[0] - v[0], c[1] - v[1]))
    ang_err = wp.abs(c[2] - base_ang_vel[i][2])
    lin_err_sum[i] += lin_err
    ang_err_sum[i] += ang_err
    if lin_err <= eps_lin[i] and ang_err <= eps_ang[i]:
        success_steps[i] += 1
    resample[i] = wp.where(t % resample_steps == 0, 1, 0)


@wp.kernel
def episode_end_kernel(
    reset: wp.array(dtype=wp.int32),
    terminated: wp.array(dtype=wp.int32),
    time_out: wp.array(dtype=wp.int32),
    diverged: wp.array(dtype=wp.int32),
    episode_sums: wp.array2d(dtype=float),
    task_slot: wp.array(dtype=wp.int32),
    played_level: wp.array(dtype=wp.int32),
    base_pos: wp.array(dtype=wp.vec3),
    origin: wp.array(dtype=wp.vec3),
    commands: wp.array(dtype=wp.vec3),
    rho_min: wp.array(dtype=float),
    # outputs
    episode_length: wp.array(dtype=wp.int32),
    lin_err_sum: wp.array(dtype=float),
    ang_err_sum: wp.array(dtype=float),
    success_steps: wp.array(dtype=wp.int32),
    distance: wp.array(dtype=float),
    command_xy_norm: wp.array(dtype=float),
    resample: wp.array(dtype=wp.int32),
    stats: wp.array2d(dtype=float),
    latest_success: wp.array(dtype=wp.int32),
    latest_slot: wp.array(dtype=wp.int32),
):
    """For envs ending an episode: add its statistics to its task's row, then clear the per-episode counters.

    Also writes the curriculum inputs (distance walked from the tile origin, |command_xy|) and the
    env's latest outcome (1 success, 0 not) with the task slot it was played on. dim num_envs.
    """
    i = wp.tid()
    if reset[i] == 0:
        return
    s = task_slot[i]
    steps = float(wp.max(episode_length[i], 1))
    wp.atomic_add(stats, s, STAT_EPISODES, 1.0)
    wp.atomic_add(stats, s, STAT_LENGTH, float(episode_length[i]))
    wp.atomic_add(stats, s, STAT_FAILED, float(terminated[i]))
    wp.atomic_add(stats, s, STAT_TIMEOUT, float(time_out[i]))
    wp.atomic_add(stats, s, STAT_DIVERGED, float(diverged[i]))
    wp.atomic_add(stats, s, STAT_LIN_ERR, lin_err_sum[i] / steps)
    wp.atomic_add(stats, s, STAT_ANG_ERR, ang_err_sum[i] / steps)
    wp.atomic_add(stats, s, STAT_LEVEL, float(played_level[i]))
    ok = terminated[i] == 0 and float(success_steps[i]) / steps >= rho_min[i]
    wp.atomic_add(stats, s, STAT_SUCCESS, wp.where(ok, 1.0, 0.0))
    latest_success[i] = wp.where(ok, 1, 0)
    latest_slot[i] = s
    for k in range(episode_sums.shape[1]):
        wp.atomic_add(stats, s, STAT_TERMS + k, episode_sums[i, k])
    p = base_pos[i]
    o = origin[i]
    d = wp.length(wp.vec2(p[0] - o[0], p[1] - o[1]))
    # A non-finite state says nothing about progress: count it as no distance walked.
    distance[i] = wp.where(wp.isfinite(d), d, 0.0)
    c = commands[i]
    command_xy_norm[i] = wp.length(wp.vec2(c[0], c[1]))
    episode_length[i] = 0
    resample[i] = 1  # a new episode gets a new command
    lin_err_sum[i] = 0.0
    ang_err_sum[i] = 0.0
    success_steps[i] = 0


@wp.kernel
def place_on_tiles_kernel(
    reset: wp.array(dtype=wp.int32),
    start_level: wp.array(dtype=wp.int32),
    env_column: wp.array(dtype=wp.int32),
    tile_origins: wp.array2d(dtype=wp.vec3),
    # outputs
    origin: wp.array(dtype=wp.vec3),
):
    """Spawn origin of each resetting env = centre of its tile (row = start level, its column); dim num_envs."""
    i = wp.tid()
    if reset[i] != 0:
        origin[i] = tile_origins[start_level[i], env_column[i]]


@wp.kernel
def clear_actions_kernel(
    reset: wp.array(dtype=wp.int32),
    # outputs
    actions: wp.array2d(dtype=float),
):
    """A new episode starts from a zero action (what its first observation shows); dim (num_envs, 12)."""
    i, j = wp.tid()
    if reset[i] != 0:
        actions[i, j] = 0.0


@wp.kernel
def sample_task_kernel(
    reset: wp.array(dtype=wp.int32),
    enabled: wp.array(dtype=wp.int32),
    type_cdf: wp.array(dtype=float),
    type_columns: wp.array2d(dtype=wp.int32),
    type_column_count: wp.array(dtype=wp.int32),
    type_slot: wp.array(dtype=wp.int32),
    type_terrain_id: wp.array(dtype=wp.int32),
    seed: wp.array(dtype=wp.int32),
    counter: wp.array(dtype=wp.int32),
    # outputs
    env_column: wp.array(dtype=wp.int32),
    task_slot: wp.array(dtype=wp.int32),
    terrain_id: wp.array(dtype=wp.int32),
):
    """Online task sampling: a resetting env draws its next terrain type from ``type_cdf`` (cumulative
    shares, changed by the host between iterations) and a column of that type; dim num_envs."""
    i = wp.tid()
    if reset[i] == 0 or enabled[0] == 0:
        return
    rng = wp.rand_init(wp.int32(wp.rand_init(seed[0] + 7331, counter[0])), i)
    u = wp.randf(rng)
    k = int(0)
    for j in range(type_cdf.shape[0]):
        if u >= type_cdf[j]:
            k = j + 1
    k = wp.min(k, type_cdf.shape[0] - 1)
    env_column[i] = type_columns[k, wp.randi(rng, 0, type_column_count[k])]
    task_slot[i] = type_slot[k]
    terrain_id[i] = type_terrain_id[k]


@wp.kernel
def gather_task_rows_kernel(
    reset: wp.array(dtype=wp.int32),
    enabled: wp.array(dtype=wp.int32),
    task_slot: wp.array(dtype=wp.int32),
    table: wp.array2d(dtype=float),
    # outputs
    per_env: wp.array2d(dtype=float),
):
    """Copy a resetting env's task row (weights, targets, ranges, ...) from a per-task table; dim (N, D)."""
    i, d = wp.tid()
    if reset[i] != 0 and enabled[0] != 0:
        per_env[i, d] = table[task_slot[i], d]


@wp.kernel
def gather_task_ints_kernel(
    reset: wp.array(dtype=wp.int32),
    enabled: wp.array(dtype=wp.int32),
    task_slot: wp.array(dtype=wp.int32),
    table: wp.array(dtype=wp.int32),
    # outputs
    per_env: wp.array(dtype=wp.int32),
):
    """Integer counterpart of ``gather_task_rows_kernel`` (heading flag, level cap); dim N."""
    i = wp.tid()
    if reset[i] != 0 and enabled[0] != 0:
        per_env[i] = table[task_slot[i]]
