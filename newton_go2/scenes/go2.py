"""The Unitree Go2: physical facts as a table, and the code that authors it as a UsdPhysics stage.

Facts (link offsets, masses, inertias, joint ranges) are read from the public Go2 model
(``shared/reference/go2/go2.xml``); collision geometry is simplified to primitives (box trunk,
capsules for links, spheres for feet). Joint order everywhere in this package is
FL, FR, RL, RR x (hip, thigh, calf): ``JOINT_NAMES``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

LEGS = ("FL", "FR", "RL", "RR")
LEG_JOINTS = ("hip", "thigh", "calf")
JOINT_NAMES = tuple(f"{leg}_{j}_joint" for leg in LEGS for j in LEG_JOINTS)
BODY_NAMES = ("base",) + tuple(f"{leg}_{j}" for leg in LEGS for j in LEG_JOINTS)

# Actuation (SPEC.md "Robot and simulation").
STIFFNESS = 25.0  # N m / rad
DAMPING = 0.5  # N m s / rad
EFFORT_LIMIT = 23.5  # N m
VELOCITY_LIMIT = 30.0  # rad / s
ACTION_SCALE = 0.25  # rad per unit action
SPAWN_HEIGHT = 0.4  # m
# Passive joint properties of the reference model.
JOINT_ARMATURE = 0.01  # kg m^2
JOINT_DAMPING = 0.1  # N m s / rad
JOINT_FRICTION = 0.2  # N m (friction loss)

# Default pose: hips +0.1 (left) / -0.1 (right), thighs 0.8 (front) / 1.0 (rear), calves -1.5.
DEFAULT_JOINT_POS = {
    "FL_hip_joint": 0.1, "FR_hip_joint": -0.1, "RL_hip_joint": 0.1, "RR_hip_joint": -0.1,
    "FL_thigh_joint": 0.8, "FR_thigh_joint": 0.8, "RL_thigh_joint": 1.0, "RR_thigh_joint": 1.0,
    "FL_calf_joint": -1.5, "FR_calf_joint": -1.5, "RL_calf_joint": -1.5, "RR_calf_joint": -1.5,
}  # fmt: skip

FOOT_RADIUS = 0.022  # m
FOOT_OFFSET = (-0.002, 0.0, -0.213)  # in the calf frame


@dataclass(frozen=True)
class Link:
    """One rigid body: where it sits on its parent and its mass properties (SI units)."""

    name: str
    parent: str | None
    pos: tuple[float, float, float]  # joint origin in the parent frame [m]
    com: tuple[float, float, float]  # centre of mass in the body frame [m]
    principal_axes: tuple[float, float, float, float]  # quaternion (w, x, y, z)
    mass: float  # [kg]
    inertia: tuple[float, float, float]  # principal moments [kg m^2]


@dataclass(frozen=True)
class Joint:
    """One revolute joint between a link and its parent."""

    name: str
    parent: str
    child: str
    axis: str  # "X" or "Y" in the joint frame
    lower: float  # [rad]
    upper: float  # [rad]
    effort_limit: float  # reference motor limit [N m]


_HIP_INERTIA = (0.00088403, 0.000596003, 0.000479967)
_THIGH_INERTIA = (0.00594973, 0.00584149, 0.000878787)
_CALF_INERTIA = (0.0014901, 0.00146356, 5.31397e-05)
_HIP_AXES = {
    "FL": (0.497014, 0.499245, 0.505462, 0.498237),
    "FR": (0.498237, 0.505462, 0.499245, 0.497014),
    "RL": (0.505462, 0.498237, 0.497014, 0.499245),
    "RR": (0.499245, 0.497014, 0.498237, 0.505462),
}
_THIGH_AXES_LEFT = (0.829533, 0.0847635, -0.0200632, 0.551623)
_THIGH_AXES_RIGHT = (0.551623, -0.0200632, 0.0847635, 0.829533)
_CALF_AXES_LEFT = (0.710672, 0.00154099, -0.00450087, 0.703508)
_CALF_AXES_RIGHT = (0.703508, -0.00450087, 0.00154099, 0.710672)


def _leg_links(leg: str) -> list[Link]:
    sx = 1.0 if leg[0] == "F" else -1.0
    sy = 1.0 if leg[1] == "L" else -1.0
    left = sy > 0
    return [
        Link(f"{leg}_hip", "base", (sx * 0.1934, sy * 0.0465, 0.0),
             (-sx * 0.0054, sy * 0.00194, -0.000105), _HIP_AXES[leg], 0.678, _HIP_INERTIA),
        Link(f"{leg}_thigh", f"{leg}_hip", (0.0, sy * 0.0955, 0.0), (-0.00374, -sy * 0.0223, -0.0327),
             _THIGH_AXES_LEFT if left else _THIGH_AXES_RIGHT, 1.152, _THIGH_INERTIA),
        Link(f"{leg}_calf", f"{leg}_thigh", (0.0, 0.0, -0.213), (0.00629595, -sy * 0.000622121, -0.141417),
             _CALF_AXES_LEFT if left else _CALF_AXES_RIGHT, 0.241352, _CALF_INERTIA),
    ]  # fmt: skip


def _leg_joints(leg: str) -> list[Joint]:
    front = leg[0] == "F"
    thigh_range = (-1.5708, 3.4907) if front else (-0.5236, 4.5379)
    return [
        Joint(f"{leg}_hip_joint", "base", f"{leg}_hip", "X", -1.0472, 1.0472, 23.7),
        Joint(f"{leg}_thigh_joint", f"{leg}_hip", f"{leg}_thigh", "Y", *thigh_range, 23.7),
        Joint(f"{leg}_calf_joint", f"{leg}_thigh", f"{leg}_calf", "Y", -2.7227, -0.83776, 45.43),
    ]


BASE = Link("base", None, (0.0, 0.0, 0.0), (0.021112, 0.0, -0.005366),
            (-0.000543471, 0.713435, -0.00173769, 0.700719), 6.921, (0.107027, 0.0980771, 0.0244531))  # fmt: skip
LINKS: tuple[Link, ...] = (BASE,) + tuple(link for leg in LEGS for link in _leg_links(leg))
JOINTS: tuple[Joint, ...] = tuple(j for leg in LEGS for j in _leg_joints(leg))
TOTAL_MASS = sum(link.mass for link in LINKS)

# Collision primitives per body, in the body frame: (kind, name, pos, size, axis).
# box size = half extents; capsule size = (radius, half height of the cylinder part); sphere = (radius,).
COLLIDERS: dict[str, tuple[tuple, ...]] = {
    "base": (("box", "trunk", (0.0, 0.0, 0.0), (0.1881, 0.04675, 0.057), None),
             ("sphere", "head", (0.285, 0.0, 0.0), (0.05,), None)),
}  # fmt: skip
for _leg in LEGS:
    _sy = 1.0 if _leg[1] == "L" else -1.0
    COLLIDERS[f"{_leg}_hip"] = (("capsule", "hip", (0.0, _sy * 0.08, 0.0), (0.046, 0.02), "Y"),)
    COLLIDERS[f"{_leg}_thigh"] = (("capsule", "thigh", (0.0, 0.0, -0.1065), (0.02, 0.08), "Z"),)
    COLLIDERS[f"{_leg}_calf"] = (
        ("capsule", "calf", (0.012, 0.0, -0.1), (0.013, 0.07), "Z"),
        ("sphere", "foot", FOOT_OFFSET, (FOOT_RADIUS,), None),
    )

ROBOT_PRIM = "/go2"
SHIPPED_USD = Path(__file__).parent / "assets" / "go2.usda"


def _world_positions() -> dict[str, tuple[float, float, float]]:
    """Body origins in the robot frame with all joints at zero (no rotations in the chain)."""
    out: dict[str, tuple[float, float, float]] = {}
    for link in LINKS:
        p = (0.0, 0.0, 0.0) if link.parent is None else out[link.parent]
        out[link.name] = tuple(round(a + b, 6) for a, b in zip(p, link.pos))
    return out


def define_primitive(stage, path: str, kind: str, pos, size, axis):
    """Author one collider primitive of ``COLLIDERS`` (box, sphere or capsule) with its extent."""
    from pxr import Gf, UsdGeom, Vt

    if kind == "box":
        geom = UsdGeom.Cube.Define(stage, path)
        geom.CreateSizeAttr(2.0)
        geom.AddTranslateOp().Set(Gf.Vec3d(*pos))
        geom.AddScaleOp().Set(Gf.Vec3f(*size))
        half = (1.0, 1.0, 1.0)
    elif kind == "sphere":
        geom = UsdGeom.Sphere.Define(stage, path)
        geom.CreateRadiusAttr(size[0])
        geom.AddTranslateOp().Set(Gf.Vec3d(*pos))
        half = (size[0],) * 3
    elif kind == "capsule":
        geom = UsdGeom.Capsule.Define(stage, path)
        geom.CreateRadiusAttr(size[0])
        geom.CreateHeightAttr(2.0 * size[1])
        geom.CreateAxisAttr(axis)
        geom.AddTranslateOp().Set(Gf.Vec3d(*pos))
        half = [size[0]] * 3
        half["XYZ".index(axis)] = size[0] + size[1]
    else:
        raise ValueError(f"unknown collider kind {kind!r} at {path}; allowed: box, sphere, capsule")
    geom.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(*(-h for h in half)), Gf.Vec3f(*half)]))
    return geom


def author_go2_stage(stage=None):
    """Author the Go2 into a USD stage (in memory unless ``stage`` is given) and return it."""
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdPhysics

    stage = stage or Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    UsdPhysics.SetStageKilogramsPerUnit(stage, 1.0)
    root = UsdGeom.Xform.Define(stage, ROBOT_PRIM)
    stage.SetDefaultPrim(root.GetPrim())
    UsdPhysics.ArticulationRootAPI.Apply(root.GetPrim())

    positions = _world_positions()
    for link in LINKS:
        body = UsdGeom.Xform.Define(stage, f"{ROBOT_PRIM}/{link.name}")
        body.AddTranslateOp().Set(Gf.Vec3d(*positions[link.name]))
        prim = body.GetPrim()
        UsdPhysics.RigidBodyAPI.Apply(prim)
        mass = UsdPhysics.MassAPI.Apply(prim)
        mass.CreateMassAttr(link.mass)
        mass.CreateCenterOfMassAttr(Gf.Vec3f(*link.com))
        mass.CreateDiagonalInertiaAttr(Gf.Vec3f(*link.inertia))
        w, x, y, z = link.principal_axes
        mass.CreatePrincipalAxesAttr(Gf.Quatf(w, x, y, z).GetNormalized())
        for kind, name, pos, size, axis in COLLIDERS[link.name]:
            geom = define_primitive(stage, f"{ROBOT_PRIM}/{link.name}/{name}", kind, pos, size, axis)
            UsdPhysics.CollisionAPI.Apply(geom.GetPrim())

    for joint in JOINTS:
        rev = UsdPhysics.RevoluteJoint.Define(stage, f"{ROBOT_PRIM}/joints/{joint.name}")
        rev.CreateBody0Rel().SetTargets([Sdf.Path(f"{ROBOT_PRIM}/{joint.parent}")])
        rev.CreateBody1Rel().SetTargets([Sdf.Path(f"{ROBOT_PRIM}/{joint.child}")])
        child = next(link for link in LINKS if link.name == joint.child)
        rev.CreateLocalPos0Attr(Gf.Vec3f(*child.pos))
        rev.CreateLocalPos1Attr(Gf.Vec3f(0.0, 0.0, 0.0))
        rev.CreateLocalRot0Attr(Gf.Quatf(1.0))
        rev.CreateLocalRot1Attr(Gf.Quatf(1.0))
        rev.CreateAxisAttr(joint.axis)
        # UsdPhysics angles are in degrees and angular drive gains are per degree.
        rev.CreateLowerLimitAttr(math.degrees(joint.lower))
        rev.CreateUpperLimitAttr(math.degrees(joint.upper))
        drive = UsdPhysics.DriveAPI.Apply(rev.GetPrim(), "angular")
        drive.CreateTypeAttr("force")
        drive.CreateStiffnessAttr(STIFFNESS * math.pi / 180.0)
        drive.CreateDampingAttr(DAMPING * math.pi / 180.0)
        drive.CreateMaxForceAttr(EFFORT_LIMIT)
        drive.CreateTargetPositionAttr(math.degrees(DEFAULT_JOINT_POS[joint.name]))
    return stage


def go2_usda_text() -> str:
    """The authored stage as .usda text (what ``newton-go2 scene robot`` writes)."""
    stage = author_go2_stage()  # keep the stage alive while its layer is exported
    return stage.GetRootLayer().ExportToString()


def write_go2_usd(path: str | Path) -> Path:
    """Write the authored Go2 to ``path`` (.usda text, .usdc or .usd crate; atomically) and return it."""
    from newton_go2.scenes import write_stage

    return write_stage(author_go2_stage(), path)


def shipped_usd_path() -> Path:
    """The packaged ``go2.usda`` (regenerated from the table if it is missing)."""
    if not SHIPPED_USD.exists():
        write_go2_usd(SHIPPED_USD)
    return SHIPPED_USD
