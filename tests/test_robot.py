"""The authored Go2 USD: shipped file == generated, and Newton loads the physical facts of the table."""

import math

import numpy as np
import pytest

from newton_go2.scenes import go2


def test_shipped_usd_equals_generated():
    assert go2.SHIPPED_USD.read_text() == go2.go2_usda_text()


def test_scene_robot_cli_writes_the_same_file(tmp_path):
    from click.testing import CliRunner

    from newton_go2.cli import main

    out = tmp_path / "go2.usda"
    result = CliRunner().invoke(main, ["scene", "robot", "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert out.read_text() == go2.SHIPPED_USD.read_text()
    # a crate file is written as crate (the format follows the suffix), with the same prims
    from pxr import Usd

    crate = tmp_path / "go2.usdc"
    assert CliRunner().invoke(main, ["scene", "robot", "--out", str(crate)]).exit_code == 0
    assert crate.read_bytes()[:8] == b"PXR-USDC"
    text_stage, crate_stage = Usd.Stage.Open(str(out)), Usd.Stage.Open(str(crate))
    assert [p.GetPath() for p in crate_stage.Traverse()] == [p.GetPath() for p in text_stage.Traverse()]


@pytest.fixture(scope="module")
def builder():
    import newton

    b = newton.ModelBuilder(up_axis=newton.Axis.Z)
    b.add_usd(str(go2.SHIPPED_USD), enable_self_collisions=False)
    return b


def test_body_tree(builder):
    import newton

    assert builder.body_count == 13
    assert [lbl.rsplit("/", 1)[-1] for lbl in builder.body_label] == list(go2.BODY_NAMES)
    types = list(builder.joint_type)
    assert types[0] == newton.JointType.FREE
    assert types[1:] == [newton.JointType.REVOLUTE] * 12
    assert builder.joint_dof_count == 6 + 12 and builder.joint_coord_count == 7 + 12


def test_masses_and_inertia(builder):
    assert sum(builder.body_mass) == pytest.approx(go2.TOTAL_MASS, abs=1e-4)
    assert go2.TOTAL_MASS == pytest.approx(15.206, abs=1e-3)
    for link, mass, inertia in zip(go2.LINKS, builder.body_mass, builder.body_inertia):
        assert mass == pytest.approx(link.mass, rel=1e-6)
        # principal moments survive the rotation into the body frame
        eig = np.sort(np.linalg.eigvalsh(np.array(inertia, dtype=np.float64).reshape(3, 3)))
        assert eig == pytest.approx(np.sort(link.inertia), rel=1e-4)


def test_joint_limits_axes_and_drives(builder):
    lower = np.array(builder.joint_limit_lower[6:])
    upper = np.array(builder.joint_limit_upper[6:])
    assert lower == pytest.approx([j.lower for j in go2.JOINTS], abs=1e-5)
    assert upper == pytest.approx([j.upper for j in go2.JOINTS], abs=1e-5)
    assert builder.joint_target_ke[6:] == pytest.approx([go2.STIFFNESS] * 12, rel=1e-6)
    assert builder.joint_target_kd[6:] == pytest.approx([go2.DAMPING] * 12, rel=1e-6)
    assert builder.joint_effort_limit[6:] == pytest.approx([go2.EFFORT_LIMIT] * 12)
    axes = np.array(builder.joint_axis[6:], dtype=float)
    want = {"X": (1, 0, 0), "Y": (0, 1, 0)}
    assert axes == pytest.approx(np.array([want[j.axis] for j in go2.JOINTS], float))


def test_default_pose_is_within_limits():
    for j in go2.JOINTS:
        assert j.lower < go2.DEFAULT_JOINT_POS[j.name] < j.upper
    assert go2.DEFAULT_JOINT_POS["FL_hip_joint"] == 0.1 and go2.DEFAULT_JOINT_POS["RR_thigh_joint"] == 1.0
    assert math.isclose(go2.ACTION_SCALE, 0.25)
