"""Command sampling: per-env ranges, standing share, heading control, masks and determinism."""

from __future__ import annotations

import numpy as np
import reference_terms as ref
import warp as wp

from newton_go2.kernels import commands

DEVICE = "cpu"
N = 64

A1 = ((0.35, 0.0, 0.0), (1.0, 0.0, 0.0))
A2 = ((-1.0, -1.0, -1.0), (1.0, 1.0, 1.0))
C2 = ((0.4, -0.1, -0.2), (0.8, 0.1, 0.2))


class Commands:
    """The kernel's state and inputs as Warp arrays, with a numpy-facing launch."""

    def __init__(self, n, ranges, heading_control=0, standing_prob=0.0, seed=7):
        low = np.array([ranges[i % len(ranges)][0] for i in range(n)], np.float32)
        high = np.array([ranges[i % len(ranges)][1] for i in range(n)], np.float32)
        self.low, self.high = low, high
        arr = lambda a: wp.array(a, device=DEVICE)  # noqa: E731
        self.inputs = dict(
            ranges_low=arr(low), ranges_high=arr(high),
            heading_range=arr(np.tile(np.array([[-np.pi, np.pi]], np.float32), (n, 1))),
            heading_control=arr(np.broadcast_to(np.int32(heading_control), (n,)).astype(np.int32)),
            standing_prob=arr(np.full(n, standing_prob, np.float32)),
        )  # fmt: skip
        self.seed = arr(np.array([seed], np.int32))
        self.counter = arr(np.zeros(1, np.int32))
        self.commands = wp.zeros(n, dtype=wp.vec3, device=DEVICE)
        self.heading = wp.zeros(n, dtype=float, device=DEVICE)
        self.standing = wp.zeros(n, dtype=wp.int32, device=DEVICE)
        self.n = n

    def step(self, resample: np.ndarray, quat_xyzw: np.ndarray | None = None):
        if quat_xyzw is None:
            quat_xyzw = np.tile(np.array([0.0, 0.0, 0.0, 1.0], np.float32), (self.n, 1))
        inp = self.inputs
        wp.launch(commands.command_kernel, dim=self.n,
                  inputs=[wp.array(resample.astype(np.int32), device=DEVICE), inp["ranges_low"], inp["ranges_high"],
                          inp["heading_range"], inp["heading_control"], inp["standing_prob"],
                          wp.array(quat_xyzw.astype(np.float32), dtype=wp.quat, device=DEVICE),
                          commands.HEADING_STIFFNESS, self.seed, self.counter],
                  outputs=[self.commands, self.heading, self.standing], device=DEVICE)  # fmt: skip
        wp.launch(commands.advance_counter_kernel, dim=1, outputs=[self.counter], device=DEVICE)
        # .numpy() of a CPU array is a view of the live buffer: copy so earlier steps stay put.
        return self.commands.numpy().copy(), self.heading.numpy().copy(), self.standing.numpy().copy()


def random_quats(n: int, rng) -> np.ndarray:
    q = rng.normal(size=(n, 4))
    return (q / np.linalg.norm(q, axis=1, keepdims=True)).astype(np.float32)


def test_commands_within_per_env_ranges():
    c = Commands(N, [A1, A2, C2])
    for _ in range(5):
        cmd, _, standing = c.step(np.ones(N))
        assert np.all(standing == 0)
        assert np.all(cmd >= c.low) and np.all(cmd <= c.high)
    assert np.all(cmd[0::3, 1:] == 0.0)  # A1: vy = wz = 0 exactly
    assert c.counter.numpy()[0] == 5


def test_standing_share_and_zero_command():
    n, p = 4096, 0.2
    c = Commands(n, [A1], standing_prob=p)
    cmd, _, standing = c.step(np.ones(n))
    share = standing.mean()
    # Binomial std sqrt(p (1 - p) / n) = 0.006: 5 sigma.
    assert abs(share - p) < 0.03, share
    assert np.all(cmd[standing == 1] == 0.0)
    assert np.all(cmd[standing == 0, 0] >= 0.35)


def test_heading_control_formula():
    rng = np.random.default_rng(0)
    c = Commands(N, [A2, C2], heading_control=1)
    quats = random_quats(N, rng)
    cmd, heading, _ = c.step(np.ones(N), quats)
    assert np.all(np.abs(heading) <= np.pi)
    yaw = ref.yaw_from_quat_xyzw(quats.astype(np.float64))
    expected = ref.heading_yaw_rate(heading, yaw, 0.5, c.low[:, 2], c.high[:, 2])
    np.testing.assert_allclose(cmd[:, 2], expected, rtol=1e-5, atol=1e-5)
    assert np.any(np.abs(cmd[:, 2]) == 1.0) and np.any(np.abs(cmd[:, 2]) < 0.2)  # clipped and not

    # Without a resample the heading target is held and wz follows the new yaw every step.
    quats2 = random_quats(N, rng)
    cmd2, heading2, _ = c.step(np.zeros(N), quats2)
    np.testing.assert_array_equal(heading2, heading)
    np.testing.assert_array_equal(cmd2[:, :2], cmd[:, :2])
    yaw2 = ref.yaw_from_quat_xyzw(quats2.astype(np.float64))
    expected2 = ref.heading_yaw_rate(heading, yaw2, 0.5, c.low[:, 2], c.high[:, 2])
    np.testing.assert_allclose(cmd2[:, 2], expected2, rtol=1e-5, atol=1e-5)


def test_yaw_of_pure_yaw_quaternion():
    yaw = np.linspace(-3.0, 3.0, N)
    quats = np.stack([np.zeros(N), np.zeros(N), np.sin(yaw / 2), np.cos(yaw / 2)], axis=1)
    c = Commands(N, [((0.0, 0.0, -10.0), (0.0, 0.0, 10.0))], heading_control=1)
    cmd, heading, _ = c.step(np.ones(N), quats)
    np.testing.assert_allclose(cmd[:, 2], 0.5 * ref.wrap_to_pi(heading - yaw), atol=1e-5)


def test_resample_mask_and_standing_heading_envs():
    c = Commands(N, [A2], heading_control=1, standing_prob=0.5)
    cmd0, heading0, standing0 = c.step(np.ones(N))
    assert np.all(cmd0[standing0 == 1] == 0.0)  # standing overrides heading control
    mask = (np.arange(N) % 2).astype(np.int32)
    cmd1, heading1, standing1 = c.step(mask, random_quats(N, np.random.default_rng(1)))
    keep = mask == 0
    np.testing.assert_array_equal(heading1[keep], heading0[keep])
    np.testing.assert_array_equal(standing1[keep], standing0[keep])
    np.testing.assert_array_equal(cmd1[keep, :2], cmd0[keep, :2])
    assert np.all(cmd1[standing1 == 1] == 0.0)
    assert not np.array_equal(heading1[~keep], heading0[~keep])


def test_draws_are_deterministic_and_change_per_step():
    a = Commands(N, [A2], seed=3)
    b = Commands(N, [A2], seed=3)
    s = Commands(N, [A2], seed=4)
    ones = np.ones(N)
    a1, b1, s1 = a.step(ones)[0], b.step(ones)[0], s.step(ones)[0]
    np.testing.assert_array_equal(a1, b1)
    assert not np.array_equal(a1, s1)
    a2 = a.step(ones)[0]  # the counter advanced
    assert not np.array_equal(a1, a2)
    assert len(np.unique(a1[:, 0])) == N  # envs draw independently
