"""Kernels between Newton's state arrays and the per-env robot quantities the MDP uses.

Newton keeps one flat array per quantity over all worlds (``joint_q`` of length N * 19, ``body_q`` of
length N * 13, ...). These kernels gather them into per-env arrays (base frame velocities, projected
gravity, 12 joint positions) once per policy step, and scatter actions and reset poses back.
Coordinates per world: 7 free-base coordinates (x, y, z, qx, qy, qz, qw) then the 12 joints;
velocities per world: 6 free-base DOFs then the 12 joints.
"""

import warp as wp

NUM_JOINTS = 12
ROOT_COORDS = 7
ROOT_DOFS = 6


@wp.kernel
def apply_actions_kernel(
    actions: wp.array2d(dtype=float),
    default_joint_pos: wp.array(dtype=float),
    action_scale: float,
    coords_per_world: int,
    # outputs
    joint_target_q: wp.array(dtype=float),
    joint_target: wp.array2d(dtype=float),
):
    """Joint position targets = default + scale * action, into Newton's control and a (N, 12) copy
    for the torque estimate; dim (num_envs, 12)."""
    env, j = wp.tid()
    target = default_joint_pos[j] + action_scale * actions[env, j]
    joint_target_q[env * coords_per_world + ROOT_COORDS + j] = target
    joint_target[env, j] = target


@wp.kernel
def robot_state_kernel(
    body_q: wp.array(dtype=wp.transform),
    body_qd: wp.array(dtype=wp.spatial_vector),
    body_com: wp.array(dtype=wp.vec3),
    joint_q: wp.array(dtype=float),
    joint_qd: wp.array(dtype=float),
    default_joint_pos: wp.array(dtype=float),
    bodies_per_world: int,
    coords_per_world: int,
    dofs_per_world: int,
    # outputs
    base_pos: wp.array(dtype=wp.vec3),
    base_quat: wp.array(dtype=wp.quat),
    base_lin_vel: wp.array(dtype=wp.vec3),
    base_ang_vel: wp.array(dtype=wp.vec3),
    projected_gravity: wp.array(dtype=wp.vec3),
    joint_pos: wp.array2d(dtype=float),
    joint_vel: wp.array2d(dtype=float),
):
    """Base pose, base-frame twist of the base origin, gravity in the base frame, joint state; dim num_envs."""
    env = wp.tid()
    b = env * bodies_per_world  # the base is the first body of each world
    X = body_q[b]
    p = wp.transform_get_translation(X)
    q = wp.transform_get_rotation(X)
    qd = body_qd[b]
    v_com = wp.spatial_top(qd)
    w = wp.spatial_bottom(qd)
    # Newton reports the COM velocity; the base origin moves with v_com + w x (origin - com).
    v = v_com - wp.cross(w, wp.quat_rotate(q, body_com[b]))
    base_pos[env] = p
    base_quat[env] = q
    base_lin_vel[env] = wp.quat_rotate_inv(q, v)
    base_ang_vel[env] = wp.quat_rotate_inv(q, w)
    projected_gravity[env] = wp.quat_rotate_inv(q, wp.vec3(0.0, 0.0, -1.0))
    for j in range(NUM_JOINTS):
        joint_pos[env, j] = joint_q[env * coords_per_world + ROOT_COORDS + j]
        joint_vel[env, j] = joint_qd[env * dofs_per_world + ROOT_DOFS + j]


@wp.kernel
def contact_forces_kernel(
    shape_force: wp.array(dtype=wp.vec3),
    slot_sensor_index: wp.array2d(dtype=wp.int32),
    # outputs
    base_force: wp.array(dtype=float),
    thigh_calf_force: wp.array2d(dtype=float),
    foot_force: wp.array2d(dtype=float),
):
    """Contact force magnitudes [N] per env: base (trunk, head), 8 thighs+calves (FL..RR x thigh, calf), 4 feet.

    ``slot_sensor_index[env, k]`` maps slot k (0 trunk, 1 head, 2..9 thigh/calf, 10..13 feet) to the
    contact sensor's row for that shape in that world.
    """
    env = wp.tid()
    trunk = wp.length(shape_force[slot_sensor_index[env, 0]])
    head = wp.length(shape_force[slot_sensor_index[env, 1]])
    base_force[env] = wp.max(trunk, head)
    for k in range(8):
        thigh_calf_force[env, k] = wp.length(shape_force[slot_sensor_index[env, 2 + k]])
    for k in range(4):
        foot_force[env, k] = wp.length(shape_force[slot_sensor_index[env, 10 + k]])


@wp.kernel
def reset_robot_kernel(
    reset: wp.array(dtype=wp.int32),
    origin: wp.array(dtype=wp.vec3),
    spawn_xy_range: wp.array(dtype=float),
    spawn_yaw_range: wp.array(dtype=float),
    spawn_height: float,
    default_joint_pos: wp.array(dtype=float),
    seed: wp.array(dtype=wp.int32),
    counter: wp.array(dtype=wp.int32),
    coords_per_world: int,
    dofs_per_world: int,
    # outputs
    joint_q: wp.array(dtype=float),
    joint_qd: wp.array(dtype=float),
    joint_target_q: wp.array(dtype=float),
    articulation_mask: wp.array(dtype=wp.bool),
    world_mask: wp.array(dtype=wp.bool),
):
    """Place flagged envs at origin + U(-r, r) in x, y, spawn height above it, random yaw, default joints, at rest.

    Also writes the boolean masks that ``eval_fk`` (per articulation) and ``SolverMuJoCo.reset``
    (per world, plus a last slot for the global world) consume. dim num_envs.
    """
    env = wp.tid()
    flag = reset[env] != 0
    articulation_mask[env] = flag
    world_mask[env] = flag
    if env == 0:
        world_mask[origin.shape[0]] = False
    if not flag:
        return
    # Seed per step, then per env: counter * N + env would overflow int32 in long runs.
    rng = wp.rand_init(wp.int32(wp.rand_init(seed[0], counter[0])), env)
    r = spawn_xy_range[0]
    yaw = spawn_yaw_range[env] * (2.0 * wp.randf(rng) - 1.0)
    o = origin[env]
    c = env * coords_per_world
    joint_q[c + 0] = o[0] + r * (2.0 * wp.randf(rng) - 1.0)
    joint_q[c + 1] = o[1] + r * (2.0 * wp.randf(rng) - 1.0)
    joint_q[c + 2] = o[2] + spawn_height
    rot = wp.quat_from_axis_angle(wp.vec3(0.0, 0.0, 1.0), yaw)
    joint_q[c + 3] = rot[0]
    joint_q[c + 4] = rot[1]
    joint_q[c + 5] = rot[2]
    joint_q[c + 6] = rot[3]
    for j in range(NUM_JOINTS):
        joint_q[c + ROOT_COORDS + j] = default_joint_pos[j]
        joint_target_q[c + ROOT_COORDS + j] = default_joint_pos[j]
    for d in range(dofs_per_world):
        joint_qd[env * dofs_per_world + d] = 0.0
