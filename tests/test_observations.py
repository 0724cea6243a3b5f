"""Observation layout (fixed by this test), the obs kernel vs the NumPy reference, and noise."""

from __future__ import annotations

import numpy as np
import pytest
import reference_terms as ref
import warp as wp

from newton_go2.kernels import observations
from newton_go2.kernels.terms import (
    HISTORY_TERMS,
    NUM_PROPRIO,
    history_columns,
    OBS_DIM,
    OBS_DIM_CONDITIONED,
    TERRAIN_IDS,
    obs_dim,
    obs_layout,
    obs_slice,
)

DEVICE = "cpu"
N = 64

_EXPECTED_LAYOUT = [
    ("base_lin_vel", 0, 3),
    ("base_ang_vel", 3, 3),
    ("projected_gravity", 6, 3),
    ("commands", 9, 3),
    ("joint_pos", 12, 12),
    ("joint_vel", 24, 12),
    ("actions", 36, 12),
    ("height_scan", 48, 187),
]


def test_layout_is_fixed():
    assert obs_layout(False) == _EXPECTED_LAYOUT
    assert obs_layout(True) == _EXPECTED_LAYOUT + [("terrain_id", 235, 4)]
    assert (OBS_DIM, OBS_DIM_CONDITIONED, NUM_PROPRIO) == (235, 239, 48)
    assert obs_dim(False) == 235 and obs_dim(True) == 239
    assert obs_slice("terrain_id") == slice(235, 239)
    assert TERRAIN_IDS == ("flat", "rough", "stairs", "gap")
    with pytest.raises(KeyError):
        obs_slice("terrain_id", conditioned=False)


def test_noise_vector_follows_layout():
    for conditioned in (False, True):
        v = observations.obs_noise_vector(conditioned)
        assert v.dtype == np.float32 and v.shape == (obs_dim(conditioned),)
        expected = {"base_lin_vel": 0.1, "base_ang_vel": 0.2, "projected_gravity": 0.05, "commands": 0.0,
                    "joint_pos": 0.01, "joint_vel": 1.5, "actions": 0.0, "height_scan": 0.0, "terrain_id": 0.0}  # fmt: skip
        for name, offset, dim in obs_layout(conditioned):
            np.testing.assert_allclose(v[offset : offset + dim], expected[name], err_msg=name)


def random_inputs(seed: int, n: int = N) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    f32 = lambda *s: rng.uniform(-1.0, 1.0, s).astype(np.float32)  # noqa: E731
    return {
        "base_lin_vel": f32(n, 3), "base_ang_vel": f32(n, 3), "projected_gravity": f32(n, 3), "commands": f32(n, 3),
        "joint_pos": f32(n, 12), "default_joint_pos": f32(12), "joint_vel": f32(n, 12) * 10.0, "actions": f32(n, 12),
        "height_scan": f32(n, 187), "critic_height_scan": f32(n, 187),
        "task_id": rng.integers(0, 4, n).astype(np.int32),
    }  # fmt: skip


def launch_obs(x, conditioned: bool, noise_enable: float, counter: int = 0, seed: int = 1,
               critic_conditioned: bool | None = None):
    """Policy row with the one-hot when ``conditioned``; the critic's with it when ``critic_conditioned``
    (default: the same as the policy)."""
    critic_conditioned = conditioned if critic_conditioned is None else critic_conditioned
    n, d = x["commands"].shape[0], obs_dim(conditioned)
    vec = ("base_lin_vel", "base_ang_vel", "projected_gravity", "commands")
    keys = (*vec, "joint_pos", "default_joint_pos", "joint_vel", "actions", "height_scan", "critic_height_scan",
            "task_id")  # fmt: skip
    arrays = [wp.array(x[k], dtype=wp.vec3, device=DEVICE) if k in vec else wp.array(x[k], device=DEVICE) for k in keys]
    obs = wp.zeros((n, d), dtype=float, device=DEVICE)
    critic = wp.zeros((n, obs_dim(critic_conditioned)), dtype=float, device=DEVICE)
    inputs = [
        *arrays,
        int(critic_conditioned),
        wp.array(observations.obs_noise_vector(conditioned), device=DEVICE),
        wp.array([noise_enable], dtype=float, device=DEVICE),
        wp.array([seed], dtype=wp.int32, device=DEVICE),
        wp.array([counter], dtype=wp.int32, device=DEVICE),
    ]
    wp.launch(observations.obs_kernel, dim=n, inputs=inputs, outputs=[obs, critic], device=DEVICE)
    return obs.numpy(), critic.numpy()


@pytest.mark.parametrize("conditioned", [False, True])
def test_obs_matches_reference_without_noise(conditioned):
    x = random_inputs(0)
    obs, critic = launch_obs(x, conditioned, noise_enable=0.0)
    # Exact: the kernel only copies, and joint_pos - default is the same float32 subtraction.
    np.testing.assert_array_equal(critic, ref.observation(x, conditioned, scan_key="critic_height_scan"))
    np.testing.assert_array_equal(obs, ref.observation(x, conditioned, scan_key="height_scan"))
    if conditioned:
        onehot = obs[:, obs_slice("terrain_id")]
        assert np.all(onehot.sum(axis=1) == 1.0) and np.all(onehot.argmax(axis=1) == x["task_id"])


def test_blind_actor_beside_a_critic_that_sees_the_terrain():
    """MTL-blind / MTL-infer: 235 policy columns, the critic's 239 with the one-hot (asymmetric)."""
    x = random_inputs(2)
    obs, critic = launch_obs(x, conditioned=False, noise_enable=0.0, critic_conditioned=True)
    assert obs.shape[1] == 235 and critic.shape[1] == 239
    np.testing.assert_array_equal(critic, ref.observation(x, True, scan_key="critic_height_scan"))
    np.testing.assert_array_equal(obs, ref.observation(x, False, scan_key="height_scan"))


@pytest.mark.parametrize("conditioned", [False, True])
def test_noise_bounded_by_amplitude_and_critic_clean(conditioned):
    x = random_inputs(1, n=256)
    obs, critic = launch_obs(x, conditioned, noise_enable=1.0, counter=5)
    np.testing.assert_array_equal(critic, ref.observation(x, conditioned, scan_key="critic_height_scan"))
    clean = ref.observation(x, conditioned, scan_key="height_scan")
    amp = observations.obs_noise_vector(conditioned)
    delta = obs - clean
    assert np.all(np.abs(delta) <= amp * (1.0 + 1e-6) + 1e-6)
    assert np.all(delta[:, amp == 0.0] == 0.0)
    noisy = amp > 0.0
    # Uniform U(-a, a): mean 0, std a / sqrt(3); 256 envs give a loose but meaningful check.
    scaled = delta[:, noisy] / amp[noisy]
    assert abs(scaled.mean()) < 0.05 and abs(scaled.std() - 1.0 / np.sqrt(3.0)) < 0.05
    assert np.abs(scaled).max() > 0.95


def test_noise_is_deterministic_per_counter():
    x = random_inputs(2)
    a, _ = launch_obs(x, False, 1.0, counter=3)
    b, _ = launch_obs(x, False, 1.0, counter=3)
    c, _ = launch_obs(x, False, 1.0, counter=4)
    d, _ = launch_obs(x, False, 1.0, counter=3, seed=2)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c) and not np.array_equal(a, d)
    # Different envs draw different noise (not one pattern broadcast over envs).
    assert not np.allclose(a[0, :3] - x["base_lin_vel"][0], a[1, :3] - x["base_lin_vel"][1])


def test_history_keeps_the_last_steps_newest_first():
    """obs_history_kernel against a NumPy roll: 3 steps kept, a (re)starting env fills all three."""
    cols = history_columns()
    assert len(cols) == 45 and cols[:9] == list(range(9)) and cols[9:] == list(range(12, 48))  # no command, no scan
    assert HISTORY_TERMS[0] == "base_lin_vel" and "commands" not in HISTORY_TERMS
    h, c = 3, len(cols)
    rng = np.random.default_rng(3)
    hist = wp.zeros((N, h * c), dtype=float, device=DEVICE)
    want = np.zeros((N, h, c), np.float32)
    cols_wp = wp.array(cols, dtype=wp.int32, device=DEVICE)
    for step in range(5):
        obs = rng.normal(size=(N, 235)).astype(np.float32)
        reset = np.zeros(N, np.int32) if step else np.ones(N, np.int32)
        reset[step * 7 % N] = 1
        wp.launch(observations.obs_history_kernel, dim=N,
                  inputs=[wp.array(obs, device=DEVICE), cols_wp, wp.array(reset, device=DEVICE)],
                  outputs=[hist], device=DEVICE)  # fmt: skip
        row = obs[:, cols]
        want = np.where(reset[:, None, None] == 1, row[:, None, :], np.concatenate([row[:, None], want[:, :-1]], 1))
        np.testing.assert_array_equal(hist.numpy().reshape(N, h, c), want, err_msg=f"step {step}")
    assert not np.array_equal(want[:, 0], want[:, 1])  # the slots really hold different steps
