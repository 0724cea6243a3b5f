"""Reward, air-time and termination kernels against the NumPy references (tests/reference_terms.py).

Tolerance for float32 kernels vs float64 references: rtol 1e-5, atol 1e-6 (RTOL / ATOL).
"""

from __future__ import annotations

import numpy as np
import pytest
import reference_terms as ref
import warp as wp

from newton_go2.kernels import contacts, rewards, terminations
from newton_go2.kernels.terms import NUM_REWARD_TERMS, REWARD_TERMS, reward_index
from newton_go2.scenes import go2

DEVICE = "cpu"
N = 64
RTOL, ATOL = 1e-5, 1e-6

_VEC3 = ("base_lin_vel", "base_ang_vel", "projected_gravity", "commands")
_ORDER = (  # reward_kernel's inputs, in signature order
    *_VEC3, "base_height", "num_hits", "joint_pos", "joint_acc", "torques", "actions", "last_actions",
    "default_joint_pos", "joint_lower", "joint_upper", "thigh_calf_force", "feet_last_air_time",
    "feet_first_contact", "weights", "base_height_target", "air_time_threshold", "stand_height_target",
    "diverged",
)  # fmt: skip


def random_inputs(seed: int = 0, n: int = N) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    f32 = lambda *s, lo=-1.0, hi=1.0: rng.uniform(lo, hi, s).astype(np.float32)  # noqa: E731
    cmd = f32(n, 3)
    cmd[: n // 4] = 0.0  # standing envs
    cmd[n // 4 : n // 2] *= 0.04  # |cmd| < 0.1: still "standing"
    lower = f32(12, lo=-1.5, hi=-0.5)
    return {
        "base_lin_vel": f32(n, 3), "base_ang_vel": f32(n, 3), "projected_gravity": f32(n, 3),
        "commands": cmd,
        "base_height": f32(n, lo=0.2, hi=0.5),
        "num_hits": rng.integers(0, 3, n).astype(np.int32) * 90,
        "joint_pos": f32(n, 12, lo=-2.0, hi=2.0), "joint_acc": f32(n, 12, lo=-300, hi=300),
        "torques": f32(n, 12, lo=-23.5, hi=23.5), "actions": f32(n, 12), "last_actions": f32(n, 12),
        "default_joint_pos": np.array([go2.DEFAULT_JOINT_POS[j] for j in go2.JOINT_NAMES], np.float32),
        "joint_lower": lower, "joint_upper": lower + f32(12, lo=0.5, hi=2.0),
        "thigh_calf_force": f32(n, 8, lo=0.0, hi=2.0),
        "feet_last_air_time": f32(n, 4, lo=0.0, hi=0.8),
        "feet_first_contact": rng.integers(0, 2, (n, 4)).astype(np.int32),
        "weights": np.ones((n, NUM_REWARD_TERMS), np.float32),
        "base_height_target": f32(n, lo=0.35, hi=0.42), "air_time_threshold": f32(n, lo=0.2, hi=0.5),
        "stand_height_target": np.full(n, 0.38, np.float32),
        "diverged": np.zeros(n, np.int32),
    }  # fmt: skip


def launch_rewards(x: dict[str, np.ndarray], episode_sums: wp.array | None = None):
    n = x["commands"].shape[0]
    arrays = [wp.array(x[k], dtype=wp.vec3, device=DEVICE) if k in _VEC3 else wp.array(x[k], device=DEVICE)
              for k in _ORDER]  # fmt: skip
    reward = wp.zeros(n, dtype=float, device=DEVICE)
    terms = wp.zeros((n, NUM_REWARD_TERMS), dtype=float, device=DEVICE)
    if episode_sums is None:
        episode_sums = wp.zeros((n, NUM_REWARD_TERMS), dtype=float, device=DEVICE)
    wp.launch(rewards.reward_kernel, dim=n, inputs=arrays, outputs=[reward, terms, episode_sums], device=DEVICE)
    return reward.numpy(), terms.numpy(), episode_sums


def test_reward_term_order_is_fixed():
    assert len(REWARD_TERMS) == 14 and len(set(REWARD_TERMS)) == 14
    assert REWARD_TERMS[0] == "track_lin_vel_xy_exp" and REWARD_TERMS[-1] == "stand_base_height"
    assert reward_index("base_height_l2") == 4 and reward_index("dof_pos_limits") == 9


@pytest.mark.parametrize("seed", [0, 1])
def test_each_term_matches_reference(seed):
    x = random_inputs(seed)
    _, terms, _ = launch_rewards(x)
    expected = ref.reward_terms({k: v.astype(np.float64) for k, v in x.items()})
    for t, name in enumerate(REWARD_TERMS):
        np.testing.assert_allclose(terms[:, t], expected[name], rtol=RTOL, atol=ATOL, err_msg=name)
    # The random inputs exercise both sides of every gate.
    for name in ("feet_air_time", "stand_still", "stand_base_height", "base_height_l2"):
        assert np.any(terms[:, reward_index(name)] != 0.0) and np.any(terms[:, reward_index(name)] == 0.0), name


def test_weighted_sum_and_episode_sums():
    x = random_inputs(2)
    rng = np.random.default_rng(3)
    x["weights"] = rng.uniform(-2.0, 2.0, (N, NUM_REWARD_TERMS)).astype(np.float32) * 0.02
    x["weights"][:, reward_index("dof_pos_limits")] = 0.0  # a disabled term
    reward, terms, sums = launch_rewards(x)
    raw = ref.reward_terms({k: v.astype(np.float64) for k, v in x.items()})
    expected = np.stack([raw[name] for name in REWARD_TERMS], axis=1) * x["weights"]
    np.testing.assert_allclose(terms, expected, rtol=RTOL, atol=ATOL)
    np.testing.assert_allclose(reward, terms.sum(axis=1), rtol=RTOL, atol=ATOL)
    assert np.all(terms[:, reward_index("dof_pos_limits")] == 0.0)
    _, terms2, sums = launch_rewards(x, episode_sums=sums)  # accumulates
    np.testing.assert_allclose(sums.numpy(), terms + terms2, rtol=RTOL, atol=ATOL)


def test_base_height_without_hits_is_zero_and_finite():
    x = random_inputs(4)
    x["num_hits"][:] = 0
    x["base_height"][::2] = np.inf  # mean over zero hits, as over a gap
    x["base_height"][1::2] = np.nan
    reward, terms, sums = launch_rewards(x)
    assert np.all(terms[:, reward_index("base_height_l2")] == 0.0)
    assert np.all(terms[:, reward_index("stand_base_height")] == 0.0)
    assert np.all(np.isfinite(reward)) and np.all(np.isfinite(sums.numpy()))


def test_nonfinite_inputs_do_not_reach_reward():
    x = random_inputs(5)
    x["torques"][3, 0] = np.nan
    x["base_lin_vel"][7, 2] = np.inf
    reward, terms, _ = launch_rewards(x)
    assert np.all(np.isfinite(reward)) and np.all(np.isfinite(terms))
    assert terms[3, reward_index("dof_torques_l2")] == 0.0


def test_diverged_world_earns_nothing():
    x = random_inputs(8)
    before_r, before_t, _ = launch_rewards(x)
    x["diverged"][[2, 9]] = 1
    prior = np.random.default_rng(9).uniform(-1, 1, (N, NUM_REWARD_TERMS)).astype(np.float32)
    reward, terms, sums = launch_rewards(x, episode_sums=wp.array(prior, device=DEVICE))
    keep = x["diverged"] == 0
    np.testing.assert_array_equal(reward[keep], before_r[keep])
    np.testing.assert_array_equal(terms[keep], before_t[keep])
    assert np.any(before_r[~keep] != 0)  # the dropped rows had something to drop
    assert np.all(reward[~keep] == 0) and np.all(terms[~keep] == 0)
    np.testing.assert_array_equal(sums.numpy()[~keep], prior[~keep])  # the episode sum is left as it was
    np.testing.assert_allclose(sums.numpy()[keep], (prior + before_t)[keep], rtol=RTOL, atol=ATOL)


def test_joint_acc_and_reset():
    rng = np.random.default_rng(6)
    qd, qd_prev = (rng.uniform(-10, 10, (N, 12)).astype(np.float32) for _ in range(2))
    w_qd, w_prev = wp.array(qd, device=DEVICE), wp.array(qd_prev, device=DEVICE)
    w_acc = wp.zeros((N, 12), dtype=float, device=DEVICE)
    wp.launch(rewards.joint_acc_kernel, dim=N, inputs=[w_qd, 0.02], outputs=[w_prev, w_acc], device=DEVICE)
    np.testing.assert_allclose(w_acc.numpy(), ref.joint_acc(qd, qd_prev, 0.02), rtol=RTOL, atol=1e-3)
    np.testing.assert_array_equal(w_prev.numpy(), qd)

    reset = (np.arange(N) % 3 == 0).astype(np.int32)
    sums = wp.array(np.ones((N, NUM_REWARD_TERMS), np.float32), device=DEVICE)
    new_qd = wp.zeros((N, 12), dtype=float, device=DEVICE)
    wp.launch(rewards.reward_reset_kernel, dim=N, inputs=[wp.array(reset, device=DEVICE), new_qd],
              outputs=[sums, w_prev], device=DEVICE)  # fmt: skip
    np.testing.assert_array_equal(sums.numpy()[:, 0], 1.0 - reset)
    np.testing.assert_array_equal(w_prev.numpy(), np.where(reset[:, None] == 1, 0.0, qd))


def test_pd_torque_matches_reference_and_clips():
    rng = np.random.default_rng(7)
    q, qd, target = (rng.uniform(-2, 2, (N, 12)).astype(np.float32) for _ in range(3))
    qd *= 20.0
    kp, kd, effort = (np.full(12, v, np.float32) for v in (go2.STIFFNESS, go2.DAMPING, go2.EFFORT_LIMIT))
    tau = wp.zeros((N, 12), dtype=float, device=DEVICE)
    args = [wp.array(a, device=DEVICE) for a in (q, qd, target, kp, kd, effort)]
    wp.launch(rewards.torque_kernel, dim=N, inputs=args, outputs=[tau], device=DEVICE)
    expected = ref.pd_torque(q, qd, target, kp, kd, effort)
    np.testing.assert_allclose(tau.numpy(), expected, rtol=RTOL, atol=1e-5)
    assert np.any(np.abs(expected) == go2.EFFORT_LIMIT) and np.all(np.abs(tau.numpy()) <= go2.EFFORT_LIMIT)


# ---- foot air time ----------------------------------------------------------------------------
class AirTimeState:
    def __init__(self, n: int):
        self.arrays = [wp.zeros((n, 4), dtype=d, device=DEVICE) for d in (float, float, wp.int32, float)]

    def step(self, force: np.ndarray, dt: float):
        f = wp.array(force.astype(np.float32), device=DEVICE)
        wp.launch(contacts.feet_air_time_kernel, dim=force.shape[0], inputs=[f, dt, contacts.FOOT_CONTACT_THRESHOLD],
                  outputs=self.arrays, device=DEVICE)  # fmt: skip
        air, contact, first, last = (a.numpy().copy() for a in self.arrays)  # CPU .numpy() is a view
        return air, contact, first, last


def test_air_time_scripted_flight():
    dt = 0.02
    # Foot 0: 5 steps stance, 15 steps flight (0.3 s), touchdown, 5 steps stance. Feet 1-3 stay down.
    in_air = np.array([0] * 5 + [1] * 15 + [0] * 6, dtype=bool)
    state = AirTimeState(1)
    for k, air_k in enumerate(in_air):
        force = np.full((1, 4), 50.0)
        force[0, 0] = 0.0 if air_k else 50.0
        air, contact, first, last = state.step(force, dt)
        if k == 20:  # touchdown step
            assert first[0, 0] == 1
            assert last[0, 0] == pytest.approx(0.3, abs=1e-6)
            assert air[0, 0] == 0.0 and contact[0, 0] == pytest.approx(dt)
        else:
            assert first[0, 0] == 0, k
        assert np.all(first[0, 1:] == 0)  # never left the ground
        if k > 20:
            assert last[0, 0] == pytest.approx(0.3, abs=1e-6)  # held until the next touchdown
        if 5 <= k < 20:
            assert air[0, 0] == pytest.approx((k - 4) * dt, abs=1e-6) and contact[0, 0] == 0.0


def test_air_time_random_sequence_matches_reference_and_resets():
    n, dt = 16, 0.02
    rng = np.random.default_rng(8)
    state, model = AirTimeState(n), ref.AirTime((n, 4))
    for _ in range(40):
        force = rng.uniform(0.0, 2.0, (n, 4)) * (rng.uniform(size=(n, 4)) < 0.6)
        got = state.step(force, dt)
        model.step(force.astype(np.float32), dt)
        for g, e in zip(got, (model.air, model.contact, model.first, model.last_air)):
            np.testing.assert_allclose(g, e, rtol=RTOL, atol=1e-5)
    reset = (np.arange(n) % 2).astype(np.int32)
    wp.launch(contacts.feet_air_time_reset_kernel, dim=n, inputs=[wp.array(reset, device=DEVICE)],
              outputs=state.arrays, device=DEVICE)  # fmt: skip
    for a in state.arrays:
        assert np.all(a.numpy()[reset == 1] == 0)


def test_touchdown_feeds_feet_air_time_reward():
    x = random_inputs(9, n=4)
    x["commands"][:] = [0.8, 0.0, 0.0]
    x["feet_first_contact"][:] = [1, 0, 0, 0]
    x["feet_last_air_time"][:] = [0.3, 0.9, 0.9, 0.9]
    x["air_time_threshold"][:] = 0.2
    _, terms, _ = launch_rewards(x)
    np.testing.assert_allclose(terms[:, reward_index("feet_air_time")], 0.1, rtol=RTOL, atol=ATOL)


# ---- terminations -----------------------------------------------------------------------------
def test_terminations_with_injected_nan():
    rng = np.random.default_rng(10)
    max_len = 1000
    force = rng.uniform(0.0, 0.9, N).astype(np.float32)
    length = rng.integers(0, max_len - 1, N).astype(np.int32)
    root_q, root_qd = rng.normal(size=(N, 7)).astype(np.float32), rng.normal(size=(N, 6)).astype(np.float32)
    q, qd = rng.normal(size=(N, 12)).astype(np.float32), rng.normal(size=(N, 12)).astype(np.float32)
    force[1] = 5.0  # base contact
    length[2] = max_len  # time-out
    force[3], length[3] = 5.0, max_len  # both: a failure, not a time-out
    root_q[4, 2] = np.nan
    root_qd[5, 4] = np.inf
    q[6, 11] = np.nan
    qd[7, 0] = -np.inf
    force[8] = np.nan
    length[9] = max_len + 3  # past the limit still times out
    root_qd[10, :3] = (15.0, 15.0, 0.0)  # 21.2 m/s: diverged
    root_qd[11, :3] = (0.0, 19.9, 0.0)  # fast but physical
    overflow = np.zeros(N, np.int32)
    overflow[12] = 1  # the solver dropped constraint rows: diverged, even with a finite, slow state
    length[12] = max_len  # ... and it is a failure, not a time-out
    arrays = [wp.array(a, device=DEVICE) for a in (root_q, root_qd, q, qd, overflow)]
    outs = [wp.zeros(N, dtype=wp.int32, device=DEVICE) for _ in range(4)]
    wp.launch(terminations.termination_kernel, dim=N,
              inputs=[wp.array(force, device=DEVICE), wp.array(length, device=DEVICE), max_len,
                      terminations.BASE_CONTACT_THRESHOLD, *arrays],
              outputs=outs, device=DEVICE)  # fmt: skip
    expected = ref.terminations(force, length, max_len, 1.0, root_q, root_qd, q, qd, capacity_overflow=overflow)
    for name, out in zip(("terminated", "time_out", "reset", "diverged"), outs):
        np.testing.assert_array_equal(out.numpy(), expected[name], err_msg=name)
    got = {name: out.numpy() for name, out in zip(("terminated", "time_out", "reset", "diverged"), outs)}
    assert list(np.flatnonzero(got["diverged"])) == [4, 5, 6, 7, 8, 10, 12]
    assert list(np.flatnonzero(got["terminated"])) == [1, 3, 4, 5, 6, 7, 8, 10, 12]
    assert list(np.flatnonzero(got["time_out"])) == [2, 9]


def test_terminations_accept_strided_state_views():
    # Newton keeps per-world joint_q as 19 coords (7 root + 12 joints): pass column views of it.
    joint_q = np.zeros((N, 19), np.float32)
    joint_q[10, 15] = np.nan
    wq = wp.array(joint_q, device=DEVICE)
    zeros6 = wp.zeros((N, 6), dtype=float, device=DEVICE)
    outs = [wp.zeros(N, dtype=wp.int32, device=DEVICE) for _ in range(4)]
    wp.launch(terminations.termination_kernel, dim=N,
              inputs=[wp.zeros(N, dtype=float, device=DEVICE), wp.zeros(N, dtype=wp.int32, device=DEVICE), 1000,
                      1.0, wq[:, 0:7], zeros6, wq[:, 7:19], wp.zeros((N, 12), dtype=float, device=DEVICE),
                      wp.zeros(N, dtype=wp.int32, device=DEVICE)],
              outputs=outs, device=DEVICE)  # fmt: skip
    assert list(np.flatnonzero(outs[3].numpy())) == [10]


def test_overflow_bits_accumulate_over_substeps():
    """Capacity bits of any substep stick for the policy step; iteration-limit bits are ignored; the
    first substep starts afresh."""
    ignored = 0b1100
    acc = wp.array([1, 0, 0, 0], dtype=wp.int32, device=DEVICE)  # world 0: a stale bit from the last step
    for first, bits in ((1, [0, 2, 4, 0]), (0, [0, 0, 8, 1])):
        wp.launch(terminations.accumulate_overflow_kernel, dim=4,
                  inputs=[wp.array(bits, dtype=wp.int32, device=DEVICE), ignored, first],
                  outputs=[acc], device=DEVICE)  # fmt: skip
    assert acc.numpy().tolist() == [0, 2, 0, 1]
