"""The physics core on the CPU: the robot holds its stance, resets touch only the flagged worlds."""

import numpy as np
import pytest

from newton_go2.scenes import go2


def test_stands_for_two_seconds(plane_sim):
    sim = plane_sim
    sim.reset_mask.fill_(1)
    sim.reset()
    sim.reset_mask.zero_()
    sim.t.actions.zero_()
    steps = int(2.0 / (sim.cfg.dt * sim.cfg.substeps))  # 100 policy steps
    heights = []
    for _ in range(steps):
        sim.step()
        heights.append(sim.t.base_pos[:, 2].clone())
    z = np.stack([h.numpy() for h in heights])
    assert np.isfinite(z).all()
    settled = z[steps // 2 :]
    assert settled.min() > 0.22 and settled.max() < 0.36, (settled.min(), settled.max())
    g = sim.t.projected_gravity.numpy()
    assert (g[:, 2] < -0.98).all(), g  # upright: gravity along -z of the base
    assert np.isfinite(sim.t.joint_q.numpy()).all() and np.isfinite(sim.t.joint_qd.numpy()).all()
    # the feet carry the weight (contact sensing sees it); the trunk does not touch the ground
    total_mass = go2.TOTAL_MASS - go2.BASE.mass + sim.base_mass
    assert sim.t.foot_force.sum(1).numpy() == pytest.approx(9.81 * total_mass, rel=0.25)
    assert (sim.t.base_force.numpy() < 1.0).all()
    assert sim.overflow_worlds() == 0


def test_reset_moves_only_flagged_worlds(plane_sim):
    sim = plane_sim
    for _ in range(5):
        sim.step()
    # push every world a little so a reset is visible
    sim.t.joint_qd[:, 0] = 0.3
    before_q = sim.t.joint_q.clone()
    before_qd = sim.t.joint_qd.clone()
    flagged = np.array([0, 1, 0, 1], dtype=np.int32)
    sim.reset_mask.assign(flagged)
    sim.reset()
    sim.reset_mask.zero_()
    q, qd = sim.t.joint_q, sim.t.joint_qd
    for w in (0, 2):
        assert (q[w] == before_q[w]).all() and (qd[w] == before_qd[w]).all()
    default = np.array([go2.DEFAULT_JOINT_POS[n] for n in go2.JOINT_NAMES], np.float32)
    for w in (1, 3):
        assert not (q[w] == before_q[w]).all()
        assert q[w, 2].item() == pytest.approx(sim.cfg.spawn_height)
        assert abs(q[w, 0].item()) <= sim.cfg.spawn_xy_range and abs(q[w, 1].item()) <= sim.cfg.spawn_xy_range
        assert q[w, 7:].numpy() == pytest.approx(default)
        assert (qd[w] == 0).all()
        # eval_fk ran: the derived base position follows the new root pose
        assert sim.t.base_pos[w].numpy() == pytest.approx(q[w, :3].numpy(), abs=1e-5)
    # the reset worlds keep simulating sanely
    for _ in range(10):
        sim.step()
    assert np.isfinite(sim.t.joint_q.numpy()).all()



def test_every_preloaded_module_exists(plane_sim):
    """STEP_MODULES (compiled side by side before the model is built; the list was read off the
    modules a cold CPU build and step loaded) must name modules that exist: a newton or MuJoCo-Warp
    release that renames one would otherwise be skipped unseen and compiled serially again."""
    from newton_go2.env.sim import STEP_MODULES, preload_kernels

    assert len(set(STEP_MODULES)) == len(STEP_MODULES) == 24
    assert preload_kernels(plane_sim.device) == len(STEP_MODULES)  # all found (loaded from the cache)
