"""A recorded rollout as a time-sampled USD stage (robot and terrain), openable in any USD viewer.

Layout (Z up, metres, ``timeCodesPerSecond = framesPerSecond = fps``, time codes ``0 .. T - 1``):

* ``/Rollout`` (default prim)
* ``/Rollout/go2/<body>`` one ``Xform`` per Go2 body (``go2.BODY_NAMES``), siblings (not nested),
  each with a time-sampled ``xformOp:translate`` (double3) and ``xformOp:orient`` (quatf): the
  body's world pose at every frame. Under each body its collider primitives (``go2.COLLIDERS``)
  as plain visual geometry: ``Cube`` (size 2, scaled to the half extents) for boxes, ``Capsule``,
  ``Sphere``. No physics schemas: this is a recording, not a simulation input.
* ``/Rollout/Terrain/Surface`` a ``Mesh``: a large flat quad for the infinite plane, or, for a
  heightfield ``Terrain``, the vertex grid cropped to a window around the trajectory (at least
  ``crop_size`` metres a side) with pits kept as deep cells, so the file stays small.

One robot per stage (the caller records the first env); a second robot would be another
``/Rollout/go2_<k>`` subtree with the same layout.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np

from newton_go2.scenes import go2, write_stage

ROOT = "/Rollout"
ROBOT = f"{ROOT}/go2"
TERRAIN = f"{ROOT}/Terrain"
PLANE_HALF_SIZE = 50.0  # [m] the flat quad extends at least this far around the trajectory
CROP_SIZE = 12.0  # [m] least side of the terrain window
CROP_MARGIN = 2.0  # [m] kept around the trajectory's xy extent

_COLORS = {"trunk": (0.20, 0.22, 0.25), "head": (0.85, 0.55, 0.10), "hip": (0.35, 0.37, 0.40),
           "thigh": (0.55, 0.57, 0.60), "calf": (0.30, 0.32, 0.35), "foot": (0.10, 0.10, 0.10)}  # fmt: skip
_TERRAIN_COLOR = (0.62, 0.60, 0.55)


def check_body_q(body_q) -> np.ndarray:
    body_q = np.asarray(body_q, dtype=np.float64)
    nb = len(go2.BODY_NAMES)
    if body_q.ndim != 3 or body_q.shape[1:] != (nb, 7) or body_q.shape[0] < 1:
        raise ValueError(f"body_q has shape {body_q.shape}; expected (T >= 1, {nb}, 7) [x y z qx qy qz qw]")
    if not np.isfinite(body_q).all():
        raise ValueError("body_q holds non-finite values")
    return body_q


def crop_terrain(terrain, xy_min, xy_max, size: float = CROP_SIZE, margin: float = CROP_MARGIN):
    """The part of ``terrain``'s vertex grid around the box [xy_min, xy_max] (world x, y [m]):
    the box grown by ``margin`` and to at least ``size`` a side, clamped to the grid. Returns a
    ``Terrain`` (same cfg, cropped ``heights``/``pit``/``origin_xy``) whose mesh methods work as usual."""
    lo, hi = np.asarray(xy_min, np.float64) - margin, np.asarray(xy_max, np.float64) + margin
    centre, half = (lo + hi) / 2, np.maximum((hi - lo) / 2, size / 2)
    lo, hi = centre - half, centre + half
    res, (ox, oy) = terrain.resolution, terrain.origin_xy
    ny, nx = terrain.heights.shape
    ix0 = int(np.clip(math.floor((lo[0] - ox) / res), 0, nx - 2))
    ix1 = int(np.clip(math.ceil((hi[0] - ox) / res), ix0 + 1, nx - 1))
    iy0 = int(np.clip(math.floor((lo[1] - oy) / res), 0, ny - 2))
    iy1 = int(np.clip(math.ceil((hi[1] - oy) / res), iy0 + 1, ny - 1))
    return dataclasses.replace(
        terrain, heights=terrain.heights[iy0 : iy1 + 1, ix0 : ix1 + 1], pit=terrain.pit[iy0 : iy1 + 1, ix0 : ix1 + 1],
        origin_xy=(ox + ix0 * res, oy + iy0 * res),
    )  # fmt: skip


def _terrain_mesh(terrain, body_q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(vertices float32 (V, 3), triangle indices int32 (3 F,)) of the ground under the trajectory."""
    xy = body_q[:, 0, :2]
    lo, hi = xy.min(0), xy.max(0)
    if terrain is None or not hasattr(terrain, "heights"):  # the infinite plane (None or the env's plane stand-in)
        c, s = (lo + hi) / 2, max(PLANE_HALF_SIZE, float((hi - lo).max()) / 2 + PLANE_HALF_SIZE)
        verts = np.array([[c[0] - s, c[1] - s, 0], [c[0] + s, c[1] - s, 0], [c[0] + s, c[1] + s, 0],
                          [c[0] - s, c[1] + s, 0]], np.float32)  # fmt: skip
        return verts, np.array([0, 1, 2, 0, 2, 3], np.int32)
    return crop_terrain(terrain, lo, hi).ray_mesh_arrays(omit_pits=False, merge_flat=False)  # pits stay as deep cells


def _color(prim_api, rgb):
    from pxr import Gf, Vt

    prim_api.CreateDisplayColorAttr(Vt.Vec3fArray([Gf.Vec3f(*rgb)]))


def author_rollout_stage(body_q, fps: float, terrain=None, stage=None):
    """Author the rollout into ``stage`` (in memory unless given) and return it; see the module docstring."""
    from pxr import Gf, Sdf, Usd, UsdGeom, Vt

    body_q = check_body_q(body_q)
    if not (math.isfinite(fps) and fps > 0):
        raise ValueError(f"fps={fps!r}: must be > 0")
    num_frames = body_q.shape[0]
    stage = stage or Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    stage.SetTimeCodesPerSecond(float(fps))
    stage.SetFramesPerSecond(float(fps))
    stage.SetStartTimeCode(0.0)
    stage.SetEndTimeCode(float(num_frames - 1))
    root = UsdGeom.Xform.Define(stage, ROOT)
    stage.SetDefaultPrim(root.GetPrim())
    UsdGeom.Xform.Define(stage, ROBOT)

    samples = []
    for b, name in enumerate(go2.BODY_NAMES):
        body = UsdGeom.Xform.Define(stage, f"{ROBOT}/{name}")
        translate = body.AddTranslateOp(UsdGeom.XformOp.PrecisionDouble)
        orient = body.AddOrientOp(UsdGeom.XformOp.PrecisionFloat)
        translate.GetAttr().Set(Gf.Vec3d(*body_q[0, b, :3]))  # default = first frame
        orient.GetAttr().Set(Gf.Quatf(*body_q[0, b, [6, 3, 4, 5]]))
        samples.append((translate.GetAttr().GetPath(), orient.GetAttr().GetPath(), body_q[:, b]))
        for kind, part, pos, size, axis in go2.COLLIDERS[name]:
            geom = go2.define_primitive(stage, f"{ROBOT}/{name}/{part}", kind, pos, size, axis)
            _color(geom, _COLORS.get(part, (0.5, 0.5, 0.5)))

    layer = stage.GetEditTarget().GetLayer()
    with Sdf.ChangeBlock():  # Sdf-level writes: one notification for all T x 13 x 2 samples
        for t_path, o_path, q in samples:
            for k in range(num_frames):
                x, y, z, qx, qy, qz, qw = (float(v) for v in q[k])
                layer.SetTimeSample(t_path, float(k), Gf.Vec3d(x, y, z))
                layer.SetTimeSample(o_path, float(k), Gf.Quatf(qw, qx, qy, qz))

    verts, idx = _terrain_mesh(terrain, body_q)
    UsdGeom.Xform.Define(stage, TERRAIN)
    mesh = UsdGeom.Mesh.Define(stage, f"{TERRAIN}/Surface")
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(verts, np.float32)))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(idx.size // 3, 3, dtype=np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(np.ascontiguousarray(idx, np.int32)))
    mesh.CreateOrientationAttr(UsdGeom.Tokens.rightHanded)  # counter-clockwise seen from above
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    mesh.CreateExtentAttr(Vt.Vec3fArray.FromNumpy(np.stack([verts.min(0), verts.max(0)]).astype(np.float32)))
    _color(mesh, _TERRAIN_COLOR)
    return stage


def write_rollout_usd(path: str | Path, body_q: np.ndarray, fps: float, terrain=None) -> Path:
    """Write a rollout as time-sampled USD and return the path.

    Args:
        path: ``.usda`` (text), ``.usdc`` or ``.usd`` (crate).
        body_q: (T, 13, 7) world pose of every Go2 body (``go2.BODY_NAMES`` order) at every frame,
            ``[x y z qx qy qz qw]`` (Newton's ``body_q`` layout); frame k is time code k.
        fps: frames per second of ``body_q`` (50 for one frame per policy step).
        terrain: None (infinite plane: a flat quad) or a ``Terrain`` (cropped around the trajectory).

    Written to a temp file in the same folder, then renamed, so readers never see half a file.
    """
    return write_stage(author_rollout_stage(body_q, fps, terrain), path)
