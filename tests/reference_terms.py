"""NumPy references for the MDP kernels (tests only). Written from the definitions (Isaac Lab
semantics, SPEC.md), vectorised over envs, independently of the Warp code."""

from __future__ import annotations

import numpy as np

from newton_go2.kernels.terms import OBS_TERMS, obs_layout

STD = 0.5
CMD_THRESHOLD = 0.1
CONTACT_THRESHOLD = 1.0


def reward_terms(x: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Unweighted value of every term, each (N,), from the inputs of ``reward_kernel``."""
    cmd, v, w, g = x["commands"], x["base_lin_vel"], x["base_ang_vel"], x["projected_gravity"]
    h, hits = x["base_height"], x["num_hits"]
    q = x["joint_pos"]
    planar_moving = np.linalg.norm(cmd[:, :2], axis=1) > CMD_THRESHOLD
    standing = np.linalg.norm(cmd, axis=1) < CMD_THRESHOLD
    with np.errstate(invalid="ignore", over="ignore"):
        height_err = np.where(hits > 0, (h - x["base_height_target"]) ** 2, 0.0)
        stand_err = np.where(hits > 0, (h - x["stand_height_target"]) ** 2, 0.0)
    air = (x["feet_last_air_time"] - x["air_time_threshold"][:, None]) * x["feet_first_contact"]
    return {
        "track_lin_vel_xy_exp": np.exp(-np.sum((cmd[:, :2] - v[:, :2]) ** 2, axis=1) / STD**2),
        "track_ang_vel_z_exp": np.exp(-((cmd[:, 2] - w[:, 2]) ** 2) / STD**2),
        "feet_air_time": np.sum(air, axis=1) * planar_moving,
        "flat_orientation_l2": np.sum(g[:, :2] ** 2, axis=1),
        "base_height_l2": height_err,
        "undesired_contacts": np.sum(x["thigh_calf_force"] > CONTACT_THRESHOLD, axis=1).astype(float),
        "dof_torques_l2": np.sum(x["torques"] ** 2, axis=1),
        "dof_acc_l2": np.sum(x["joint_acc"] ** 2, axis=1),
        "action_rate_l2": np.sum((x["actions"] - x["last_actions"]) ** 2, axis=1),
        "dof_pos_limits": np.sum(
            np.clip(x["joint_lower"] - q, 0.0, None) + np.clip(q - x["joint_upper"], 0.0, None), axis=1
        ),
        "lin_vel_z_l2": v[:, 2] ** 2,
        "ang_vel_xy_l2": np.sum(w[:, :2] ** 2, axis=1),
        "stand_still": np.sum(np.abs(q - x["default_joint_pos"]), axis=1) * standing,
        "stand_base_height": np.where(standing, stand_err, 0.0),
    }


def joint_acc(qd: np.ndarray, qd_prev: np.ndarray, dt: float) -> np.ndarray:
    return (qd - qd_prev) / dt


def pd_torque(q, qd, target, kp, kd, effort) -> np.ndarray:
    return np.clip(kp * (target - q) - kd * qd, -effort, effort)


class AirTime:
    """Step-by-step air-time bookkeeping for a (N, 4) array of foot forces."""

    def __init__(self, shape: tuple[int, int]):
        self.air = np.zeros(shape)
        self.contact = np.zeros(shape)
        self.last_air = np.zeros(shape)
        self.first = np.zeros(shape, dtype=np.int32)

    def step(self, force: np.ndarray, dt: float, threshold: float = 1.0) -> None:
        c = force > threshold
        self.first = (c & (self.air > 0)).astype(np.int32)
        self.last_air = np.where(self.first == 1, self.air, self.last_air)
        self.air = np.where(c, 0.0, self.air + dt)
        self.contact = np.where(c, self.contact + dt, 0.0)


def terminations(base_force, episode_length, max_len, threshold, *state_arrays, capacity_overflow=None):
    finite = np.isfinite(base_force)
    for a in state_arrays:
        finite &= np.all(np.isfinite(a), axis=1)
    finite &= ~(np.linalg.norm(state_arrays[1][:, :3], axis=1) > 20.0)  # root_vel: base speed (NaN-safe)
    if capacity_overflow is not None:
        finite &= capacity_overflow == 0
    terminated = ~finite | (base_force > threshold)
    time_out = ~terminated & (episode_length >= max_len)
    as_int = lambda b: b.astype(np.int32)  # noqa: E731
    return {
        "terminated": as_int(terminated),
        "time_out": as_int(time_out),
        "reset": as_int(terminated | time_out),
        "diverged": as_int(~finite),
    }


def observation(x: dict[str, np.ndarray], conditioned: bool, scan_key: str = "critic_height_scan") -> np.ndarray:
    """Noise-free observation (N, D): the segments of OBS_TERMS concatenated in order."""
    n = x["commands"].shape[0]
    onehot = np.zeros((n, 4))
    onehot[np.arange(n), x["task_id"]] = 1.0
    seg = {
        "base_lin_vel": x["base_lin_vel"],
        "base_ang_vel": x["base_ang_vel"],
        "projected_gravity": x["projected_gravity"],
        "commands": x["commands"],
        "joint_pos": x["joint_pos"] - x["default_joint_pos"],
        "joint_vel": x["joint_vel"],
        "actions": x["actions"],
        "height_scan": x[scan_key],
        "terrain_id": onehot,
    }
    assert set(seg) == {name for name, _ in OBS_TERMS}
    return np.concatenate([seg[name] for name, _, _ in obs_layout(conditioned)], axis=1)


def wrap_to_pi(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def yaw_from_quat_xyzw(q: np.ndarray) -> np.ndarray:
    x, y, z, w = q.T
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def heading_yaw_rate(heading, yaw, stiffness, low, high) -> np.ndarray:
    return np.clip(stiffness * wrap_to_pi(heading - yaw), low, high)
