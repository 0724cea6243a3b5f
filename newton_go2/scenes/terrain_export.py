"""Terrain export: a UsdPhysics collision mesh and a PNG top view (for people, not for the env)."""

from __future__ import annotations

import io
import math
from pathlib import Path

import numpy as np

from newton_go2.scenes import write_stage
from newton_go2.scenes.terrain import Terrain
from newton_go2.util import atomic_write_bytes


def write_terrain_usd(terrain: Terrain, path: str | Path) -> Path:
    """Write ``/Terrain/Surface``, a triangle UsdGeom.Mesh of the whole grid (Z up, metres) with
    UsdPhysics.CollisionAPI (approximation none = the triangles themselves).

    Pits stay in as deep cells (``pit_depth`` down): a mesh collider needs a floor and walls, so
    unlike ``ray_mesh_arrays()`` nothing is omitted. Same vertex order and triangle split as the
    ray mesh. The file format follows the suffix (.usd = crate). Written to a temp file in the same
    folder, then renamed, so readers never see half a file.
    """
    from pxr import (  # lazy: the generator itself needs no USD
        Usd,
        UsdGeom,
        UsdPhysics,
        Vt,
    )

    verts, idx = terrain.ray_mesh_arrays(omit_pits=False, merge_flat=False)
    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    root = UsdGeom.Xform.Define(stage, "/Terrain")
    stage.SetDefaultPrim(root.GetPrim())
    mesh = UsdGeom.Mesh.Define(stage, "/Terrain/Surface")
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(verts))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(idx.size // 3, 3, dtype=np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(idx))
    mesh.CreateOrientationAttr(UsdGeom.Tokens.rightHanded)  # counter-clockwise seen from above
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    mesh.CreateDoubleSidedAttr(False)
    mesh.CreateExtentAttr(Vt.Vec3fArray.FromNumpy(np.stack([verts.min(0), verts.max(0)])))
    prim = mesh.GetPrim()
    UsdPhysics.CollisionAPI.Apply(prim)
    UsdPhysics.MeshCollisionAPI.Apply(prim).CreateApproximationAttr(UsdPhysics.Tokens.none)
    cfg = terrain.cfg
    prim.SetCustomDataByKey("newton_go2:terrain", {
        "seed": int(cfg.seed), "types": list(cfg.types), "proportions": list(cfg.proportions),
        "num_rows": int(cfg.num_rows), "num_cols": int(cfg.num_cols), "tile_size": float(cfg.tile_size),
        "border": float(cfg.border), "resolution": float(cfg.resolution), "pit_depth": float(cfg.pit_depth),
    })  # fmt: skip

    return write_stage(stage, path)


def _block(a: np.ndarray, f: int, reduce) -> np.ndarray:
    """Reduce ``a`` (H, W) over f x f blocks (edge-padded) with ``reduce(x, axis)``."""
    a = np.pad(a, ((0, -a.shape[0] % f), (0, -a.shape[1] % f)), mode="edge")
    return reduce(a.reshape(a.shape[0] // f, f, a.shape[1] // f, f), axis=(1, 3))


def write_terrain_preview(terrain: Terrain, path: str | Path, max_pixels: int = 1200) -> Path:
    """PNG top view of the tile grid (border left out): height colour map, tile borders, rows
    labelled "level r", columns by type name, pits in magenta. Downsampled by blocks to at most
    ``max_pixels`` per side; a block is a pit if any vertex in it is (thin gaps stay visible)."""
    import matplotlib
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    cfg, res = terrain.cfg, terrain.resolution
    n, b, rows, cols = cfg.cells_per_tile, cfg.border_cells, cfg.num_rows, cfg.num_cols
    sl = (slice(b, b + rows * n + 1), slice(b, b + cols * n + 1))
    h, pit = terrain.heights[sl].astype(np.float64), terrain.pit[sl]
    f = max(1, math.ceil(max(h.shape) / max_pixels))
    top = _block(np.where(pit, -np.inf, h), f, np.max)  # highest solid vertex of each block
    pit_b = _block(pit, f, np.any)
    img = np.ma.masked_array(np.where(pit_b, 0.0, top), mask=pit_b)

    x0 = terrain.origin_xy[0] + b * res
    y0 = terrain.origin_xy[1] + b * res
    w, t = cols * cfg.tile_size, cfg.tile_size
    fig = Figure(figsize=(max(6.0, 0.6 * cols + 2.5), max(4.0, 0.6 * rows + 2.0)), dpi=120)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    cmap = matplotlib.colormaps["viridis"].with_extremes(bad="magenta")
    im = ax.imshow(img, origin="lower", cmap=cmap, interpolation="nearest",
                   extent=(x0, x0 + w, y0, y0 + rows * t))  # fmt: skip
    for k in range(cols + 1):
        ax.axvline(x0 + k * t, color="k", lw=0.6)
    for k in range(rows + 1):
        ax.axhline(y0 + k * t, color="k", lw=0.6)
    names = [cfg.types[i] for i in terrain.tile_type]
    ax.set_xticks(x0 + (np.arange(cols) + 0.5) * t, names, rotation=90, fontsize=7)
    ax.set_yticks(y0 + (np.arange(rows) + 0.5) * t, [f"level {r}" for r in range(rows)], fontsize=7)
    ax.set_title(f"terrain seed {cfg.seed}: {rows} x {cols} tiles of {cfg.tile_size:g} m (pits magenta)")
    fig.colorbar(im, ax=ax, label="height [m]", shrink=0.8)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", bbox_inches="tight")
    return atomic_write_bytes(path, buf.getvalue())
