"""Curriculum terrain: a grid of square tiles (rows = difficulty levels, columns = terrain types).

Pure numpy, no Newton dependency (SPEC.md "Terrain"). All lengths in metres.

Grid. The whole terrain is one vertex grid ``heights[iy, ix]`` (row index = y, column index = x)
with spacing ``resolution``. A tile of ``n = tile_size / resolution`` cells owns ``(n + 1)^2``
vertices; neighbouring tiles SHARE their edge vertices, and every sub-terrain has its outer vertex
ring at height 0 and not a pit, so tiles and the flat border join without steps.
Tile (row r, col c) covers vertices ``[b + r n, b + (r + 1) n] x [b + c n, b + (c + 1) n]`` (y, x),
``b = border / resolution``. Rows run along +y, columns along +x.

World frame. The grid (border included) is centred on (0, 0): vertex [0, 0] sits at
``origin_xy = (-(nx - 1) res / 2, -(ny - 1) res / 2)``; z = 0 is the level of the border and of
every tile's outer edge.

Pits. Gaps are vertices flagged in ``pit`` and lowered by ``pit_depth`` below the surface the tile
would otherwise have there. The collision surface (``heights``, ``heightfield_arrays``) is a deep
trench; the ray mesh drops every triangle touching a pit vertex, so downward rays miss.
An opening of q cells between the last solid vertices needs q - 1 pit vertices, so the achievable
gap widths are 0, 2, 3, ... cells (see ``_gap``).

Randomness (deterministic). ``rng = np.random.default_rng(cfg.seed)``; first
``u = rng.random((num_rows, num_cols))`` (row-major) gives difficulty ``(r + u[r, c]) / num_rows``;
then ``rng.spawn(num_rows * num_cols)`` gives one child generator per tile in row-major order,
so a tile's content depends only on (seed, r, c, its type, its difficulty).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

TRAINED_TYPES = ("flat", "rough", "stairs", "gap")  # one-hot order of the conditioned policy
HELD_OUT_TYPES = ("pyramid_slope", "discrete_obstacles", "stepping_stones", "wave")

_EPS = 1e-9


def _cheb(n: int) -> np.ndarray:
    """Chebyshev distance from the tile centre in cells, int (n + 1, n + 1); n is even."""
    o = np.abs(np.arange(n + 1) - n // 2)
    return np.maximum(o[:, None], o[None, :])


def _cells(length: float, res: float) -> int:
    """Nearest whole number of cells for a length [m] (half rounds up)."""
    return int(math.floor(length / res + 0.5 + _EPS))


def _gap_cells(width: float, res: float) -> int:
    """Opening in cells nearest to ``width`` among the achievable 0, 2, 3, ...

    One cell cannot be open (its two vertices are solid). A gap of at most one cell is dropped
    (no pit): at 0.05 m it is about the Go2 foot diameter (0.044 m) and cannot catch a foot.
    """
    x = width / res
    return 0 if x <= 1.0 + _EPS else max(2, int(math.floor(x + 0.5)))


def _zeros(n: int):
    return np.zeros((n + 1, n + 1)), np.zeros((n + 1, n + 1), dtype=bool)


def flat(difficulty: float, n: int, resolution: float, rng):
    """Plane at 0."""
    h, pit = _zeros(n)
    return h, pit, {}


def rough(difficulty: float, n: int, resolution: float, rng):
    """U(0, a) heights on a 0.1 m coarse grid, a = 0.01 + 0.05 d [m], floored to 0.005 m (so never
    above a), coarse outer ring 0 (clean tile edges), bilinearly upsampled to the vertex grid."""
    a = 0.01 + 0.05 * difficulty
    mc = max(1, _cells(n * resolution, 0.1))  # coarse cells per side
    coarse = rng.uniform(0.0, a, size=(mc + 1, mc + 1))
    coarse = np.floor(coarse / 0.005 + _EPS) * 0.005
    coarse[[0, -1], :] = 0.0
    coarse[:, [0, -1]] = 0.0
    t = np.arange(n + 1) * mc / n  # coarse coordinate of every fine vertex (exact at the ends)
    i0 = np.minimum(np.floor(t).astype(np.int64), mc - 1)
    f = t - i0
    rows = coarse[i0] * (1 - f)[:, None] + coarse[i0 + 1] * f[:, None]  # interpolate along y
    h = rows[:, i0] * (1 - f)[None, :] + rows[:, i0 + 1] * f[None, :]  # then along x
    return h, np.zeros(h.shape, dtype=bool), {"amplitude": a}


def stairs(difficulty: float, n: int, resolution: float, rng):
    """Inverted pyramid stairs: 3 m central platform (lowest), 0.3 m steps rising by
    h = 0.04 + 0.12 d [m] outwards; the outermost level (the last ring, widened to the tile edge)
    is 0, the platform -num_steps h. Vertices on a step edge belong to the inner, lower level, so a
    riser is a one-cell ramp just outside the edge."""
    h = 0.04 + 0.12 * difficulty
    s, p = max(1, _cells(0.3, resolution)), _cells(1.5, resolution)
    k = max(0, (n // 2 - p) // s)
    level = np.clip(-((p - _cheb(n)) // s), 0, k)  # ceil((m - p) / s): ring index, 0 = platform
    heights = -(k - level) * h
    params = {"step_height": h, "step_width": round(s * resolution, 9),
              "platform": round(2 * p * resolution, 9), "num_steps": int(k)}  # fmt: skip
    return heights.astype(np.float64), np.zeros(heights.shape, dtype=bool), params


def gap(difficulty: float, n: int, resolution: float, rng):
    """2 m central platform at 0 ringed by a pit of width w = 0.20 d [m], outer ground at 0.
    ``gap_width_grid`` is the realised opening between the last solid vertices (what the ray mesh
    and the feet see), the nearest achievable to w (``_gap_cells``)."""
    w = 0.20 * difficulty
    p = _cells(1.0, resolution)
    q = min(_gap_cells(w, resolution), max(0, n // 2 - p - 1))  # keep the tile edge solid
    m = _cheb(n)
    h, _ = _zeros(n)
    pit = (m > p) & (m < p + q)
    return h, pit, {"gap_width": w, "gap_width_grid": round(q * resolution, 9)}


def pyramid_slope(difficulty: float, n: int, resolution: float, rng):
    """Pyramid rising with slope 0.4 d (rise / run) from the edge (0) to a 2 m central platform."""
    slope = 0.4 * difficulty
    p = _cells(1.0, resolution)
    h = slope * (n // 2 - np.maximum(_cheb(n), p)) * resolution
    return h.astype(np.float64), np.zeros(h.shape, dtype=bool), {"slope": slope, "platform": 2.0}


def discrete_obstacles(difficulty: float, n: int, resolution: float, rng):
    """40 boxes, 0.5-2 m wide per side, height 0.05 + 0.15 d [m], uniformly placed; a 2 m central
    platform and the outer vertex ring are cleared to 0."""
    hb, count = 0.05 + 0.15 * difficulty, 40
    h, pit = _zeros(n)
    size = rng.uniform(0.5, 2.0, size=(count, 2)) / resolution  # cells (y, x)
    centre = rng.uniform(0.0, n, size=(count, 2))
    lo = np.clip(np.rint(centre - size / 2), 0, n).astype(np.int64)
    hi = np.clip(np.rint(centre + size / 2), 0, n).astype(np.int64)
    for (y0, x0), (y1, x1) in zip(lo, hi):  # 40 slice writes, not a per-cell loop
        h[y0 : y1 + 1, x0 : x1 + 1] = hb
    m = _cheb(n)
    h[(m <= _cells(1.0, resolution)) | (m == n // 2)] = 0.0
    return h, pit, {"obstacle_height": hb, "num_obstacles": count}


def stepping_stones(difficulty: float, n: int, resolution: float, rng):
    """Square stones (width 0.8 - 0.4 d [m]) at 0 on a lattice with a random phase, separated by
    pit channels of opening 0.10 + 0.15 d [m]; a 2 m central platform and a 0.4 m frame at the
    tile edge are solid."""
    sc = max(1, _cells(0.8 - 0.4 * difficulty, resolution))
    q = max(2, _gap_cells(0.10 + 0.15 * difficulty, resolution))
    period = sc + q
    phase = rng.integers(0, period, size=2)
    j = np.arange(n + 1)
    py, px = ((j - phase[0]) % period) > sc, ((j - phase[1]) % period) > sc
    m = _cheb(n)
    pit = (py[:, None] | px[None, :]) & (m > _cells(1.0, resolution))
    pit &= m < n // 2 - _cells(0.4, resolution)
    params = {"stone_width": round(sc * resolution, 9), "stone_gap": round(q * resolution, 9)}
    return np.zeros(pit.shape), pit, params


def wave(difficulty: float, n: int, resolution: float, rng):
    """Egg-crate waves A sin(2 pi k u) sin(2 pi k v), A = 0.2 d [m], k = 4 waves per tile
    (u, v in [0, 1] across the tile): 0 on the tile edges and at the centre."""
    a, k = 0.2 * difficulty, 4
    s = np.sin(2 * np.pi * k * np.arange(n + 1) / n)
    s[[0, -1]] = 0.0  # exact zeros at the edge (sin(2 pi k) is ~1e-15)
    h = a * s[:, None] * s[None, :]
    return h, np.zeros(h.shape, dtype=bool), {"amplitude": a, "wavelength": n * resolution / k}


SubTerrainFn = Callable[[float, int, float, np.random.Generator], tuple]
# fn(difficulty in [0, 1), n cells per side, resolution [m], rng) -> (heights float64 (n+1, n+1)
# [m] row = y, col = x, relative to the tile edge at 0; pit bool (n+1, n+1); params dict).
SUB_TERRAINS: dict[str, SubTerrainFn] = {
    "flat": flat, "rough": rough, "stairs": stairs, "gap": gap,
    "pyramid_slope": pyramid_slope, "discrete_obstacles": discrete_obstacles,
    "stepping_stones": stepping_stones, "wave": wave,
}  # fmt: skip


def _multiple(x: float, res: float) -> bool:
    return abs(x / res - round(x / res)) < 1e-6


@dataclass(frozen=True)
class TerrainCfg:
    """Terrain layout. Sizes in metres; ``pit_depth`` is how far gap bottoms lie below the surface."""

    types: tuple[str, ...]
    proportions: tuple[float, ...]
    num_rows: int = 10
    num_cols: int = 20
    tile_size: float = 8.0
    border: float = 20.0
    resolution: float = 0.05
    seed: int = 0
    pit_depth: float = 2.0

    def __post_init__(self):
        object.__setattr__(self, "types", tuple(self.types))
        object.__setattr__(self, "proportions", tuple(float(p) for p in self.proportions))
        known = ", ".join(SUB_TERRAINS)
        for t in self.types:
            if t not in SUB_TERRAINS:
                raise ValueError(f"unknown terrain type {t!r}; allowed: {known}")
        if not self.types or len(set(self.types)) != len(self.types):
            raise ValueError(f"types={self.types!r}: need at least one type, no duplicates")
        if len(self.proportions) != len(self.types):
            raise ValueError(f"proportions={self.proportions!r}: need one per type ({len(self.types)})")
        if not all(math.isfinite(p) and p >= 0 for p in self.proportions):
            raise ValueError(f"proportions={self.proportions!r}: must be finite and >= 0")
        if abs(sum(self.proportions) - 1.0) > 1e-6:
            raise ValueError(f"proportions={self.proportions!r} sum to {sum(self.proportions)!r}; must sum to 1")
        for name in ("num_rows", "num_cols"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise ValueError(f"{name}={v!r}: must be an integer >= 1")
        for name in ("tile_size", "resolution", "pit_depth"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name}={v!r}: must be > 0")
        if not (math.isfinite(self.border) and self.border >= 0):
            raise ValueError(f"border={self.border!r}: must be >= 0")
        if not _multiple(self.tile_size, self.resolution) or round(self.tile_size / self.resolution) % 2:
            raise ValueError(
                f"tile_size={self.tile_size!r}: must be an even number of cells of resolution={self.resolution!r}"
            )
        if not _multiple(self.border, self.resolution):
            raise ValueError(f"border={self.border!r}: must be a multiple of resolution={self.resolution!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise ValueError(f"seed={self.seed!r}: must be an integer >= 0")

    @property
    def cells_per_tile(self) -> int:
        return int(round(self.tile_size / self.resolution))

    @property
    def border_cells(self) -> int:
        return int(round(self.border / self.resolution))


def column_types(cfg: TerrainCfg) -> np.ndarray:
    """Type index (into ``cfg.types``) of every column, int32 (num_cols,).

    Counts are the largest-remainder rounding of proportions x num_cols (ties to the earlier type);
    columns are filled in type order. Products are rounded to 1e-9 first so 0.35 x 20 is exactly 7.
    """
    counts = largest_remainder_counts(cfg.proportions, cfg.num_cols)
    return np.repeat(np.arange(len(counts), dtype=np.int32), counts)


def largest_remainder_counts(shares, total: int) -> np.ndarray:
    """Integer counts summing to ``total`` closest to ``shares * total`` (largest remainder, ties by order)."""
    quota = np.round(np.asarray(shares, dtype=np.float64) * total, 9)
    counts = np.floor(quota).astype(np.int64)
    extra = total - int(counts.sum())
    order = np.argsort(-(quota - counts), kind="stable")  # largest remainder first, ties by order
    counts[order[:extra]] += 1
    return counts


@dataclass
class Terrain:
    """A generated terrain (see the module docstring for the grid and the world frame).

    heights float32 (ny, nx) [m] vertex heights, pits included (deep); pit bool (ny, nx);
    resolution [m]; origin_xy world (x, y) of vertex [0, 0]; tile_origins float32 (rows, cols, 3)
    world xyz of each tile centre on the surface; tile_type int32 (cols,); tile_difficulty float32
    (rows, cols); tile_params[r][c] the sub-terrain's params dict.
    """

    cfg: TerrainCfg
    heights: np.ndarray
    pit: np.ndarray
    resolution: float
    origin_xy: tuple[float, float]
    tile_origins: np.ndarray
    tile_type: np.ndarray
    tile_difficulty: np.ndarray
    tile_params: list

    @property
    def num_rows(self) -> int:
        return self.cfg.num_rows

    @property
    def num_cols(self) -> int:
        return self.cfg.num_cols

    @property
    def tile_size(self) -> float:
        return self.cfg.tile_size

    @property
    def types(self) -> tuple[str, ...]:
        return self.cfg.types

    def height_at(self, x, y):
        """Bilinear height [m] of the vertex grid at world (x, y) (arrays broadcast; clamped to the
        grid). Pits read deep. Note: the triangulated surface (mesh, heightfield) differs from the
        bilinear one inside cells whose corners are not coplanar."""
        x, y = np.broadcast_arrays(np.asarray(x, np.float64), np.asarray(y, np.float64))
        ny, nx = self.heights.shape
        fx = np.clip((x - self.origin_xy[0]) / self.resolution, 0, nx - 1)
        fy = np.clip((y - self.origin_xy[1]) / self.resolution, 0, ny - 1)
        ix, iy = np.minimum(fx.astype(np.int64), nx - 2), np.minimum(fy.astype(np.int64), ny - 2)
        tx, ty = fx - ix, fy - iy
        h = self.heights
        top = h[iy, ix] * (1 - tx) + h[iy, ix + 1] * tx
        bot = h[iy + 1, ix] * (1 - tx) + h[iy + 1, ix + 1] * tx
        out = top * (1 - ty) + bot * ty
        return float(out) if out.ndim == 0 else out

    def vertex_xy(self) -> tuple[np.ndarray, np.ndarray]:
        """World x (nx,) and y (ny,) [m] of the grid lines, float64."""
        ny, nx = self.heights.shape
        return (self.origin_xy[0] + np.arange(nx) * self.resolution,
                self.origin_xy[1] + np.arange(ny) * self.resolution)  # fmt: skip

    def ray_mesh_arrays(self, omit_pits: bool = True, merge_flat: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """Surface for ray casts: vertices float32 (V, 3) [m] and indices int32 (3 F,), triangles
        counter-clockwise seen from above, split along (ix, iy)-(ix+1, iy+1) like Newton's heightfield.

        ``omit_pits`` drops every triangle touching a pit vertex, so downward rays miss there
        (``False`` keeps them: the full collision surface with deep pits). ``merge_flat`` replaces
        each rectangle of level cells (border, flat tiles, stair treads, platforms) by two triangles:
        the surface is the same point for point, and the BVH the rays traverse shrinks several-fold.
        The long edges make T-junctions, which stay watertight for vertical rays: every vertex on
        such an edge lies on the same horizontal line. Unused vertices are dropped; ``merge_flat=False``
        keeps the full grid (vertex k = iy nx + ix)."""
        ny, nx = self.heights.shape
        xs, ys = self.vertex_xy()
        verts = np.empty((ny, nx, 3), dtype=np.float32)
        verts[..., 0] = xs[None, :]
        verts[..., 1] = ys[:, None]
        verts[..., 2] = self.heights
        idx = np.arange(ny * nx, dtype=np.int32).reshape(ny, nx)
        tris = np.empty((ny - 1, nx - 1, 2, 3), dtype=np.int32)  # (cell y, cell x, triangle, corner)
        tris[..., 0] = idx[:-1, :-1, None]  # both triangles start at (ix, iy)
        tris[:, :, 0, 1], tris[:, :, 0, 2] = idx[:-1, 1:], idx[1:, 1:]  # (ix+1, iy), (ix+1, iy+1)
        tris[:, :, 1, 1], tris[:, :, 1, 2] = idx[1:, 1:], idx[1:, :-1]  # (ix+1, iy+1), (ix, iy+1)
        p = self.pit
        keep = np.ones((ny - 1, nx - 1, 2), dtype=bool)
        if omit_pits and p.any():
            diag = p[:-1, :-1] | p[1:, 1:]
            keep &= ~np.stack([diag | p[:-1, 1:], diag | p[1:, :-1]], axis=2)
        if not merge_flat:
            return verts.reshape(-1, 3), tris[keep].reshape(-1)
        h = self.heights
        level = (h[:-1, :-1] == h[:-1, 1:]) & (h[:-1, :-1] == h[1:, :-1]) & (h[:-1, :-1] == h[1:, 1:])
        level &= ~(p[:-1, :-1] | p[:-1, 1:] | p[1:, :-1] | p[1:, 1:])
        keep &= ~level[..., None]
        quads = _level_rectangles(level, h[:-1, :-1])  # (R, 4): y0, x0, y1, x1 in vertex indices
        y0, x0, y1, x1 = quads.T
        a, b, c, d = idx[y0, x0], idx[y0, x1], idx[y1, x1], idx[y1, x0]
        big = np.stack([np.stack([a, b, c], 1), np.stack([a, c, d], 1)], 1).reshape(-1, 3)
        tris = np.concatenate([tris[keep].reshape(-1, 3), big]).reshape(-1)
        # drop unused vertices, keeping their order (np.unique's result, without its sort of every index)
        used = np.flatnonzero(np.bincount(tris, minlength=ny * nx))
        remap = np.zeros(ny * nx, dtype=np.int32)
        remap[used] = np.arange(len(used), dtype=np.int32)
        return verts.reshape(-1, 3)[used], remap[tris]

    def heightfield_arrays(self) -> tuple[np.ndarray, float, float, tuple[float, float]]:
        """(heights float32 (ny, nx) [m] with pits at pit_depth below, hx, hy [m] half extents,
        centre (x, y) [m]) for ``newton.Heightfield(data, nrow=ny, ncol=nx, hx, hy)`` placed at the
        centre: data[row, col], row -> y, col -> x, spanning [-hx, hx] x [-hy, hy]. ``heights`` is
        the terrain's own array, not a copy."""
        ny, nx = self.heights.shape
        hx, hy = (nx - 1) * self.resolution / 2, (ny - 1) * self.resolution / 2
        centre = (self.origin_xy[0] + hx, self.origin_xy[1] + hy)
        return self.heights, hx, hy, centre


def _level_rectangles(level: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Cover the True cells of ``level`` (cy, cx) with rectangles of one height ``z`` (cy, cx):
    maximal runs along x in each row, then identical runs in consecutive rows stacked. Returns
    int (R, 4) = (y0, x0, y1, x1), vertex indices of opposite corners (cells y0..y1-1, x0..x1-1)."""
    cy, cx = level.shape
    same_as_left = np.zeros_like(level)
    same_as_left[:, 1:] = level[:, 1:] & level[:, :-1] & (z[:, 1:] == z[:, :-1])
    starts = level & ~same_as_left
    ends = level.copy()
    ends[:, :-1] &= ~same_as_left[:, 1:]
    ry, rx0 = np.nonzero(starts)  # row-major, so the i-th start pairs with the i-th end
    _, rx1 = np.nonzero(ends)
    rz = z[ry, rx0]
    order = np.lexsort((ry, rz, rx1, rx0))  # group identical (x0, x1, z), rows ascending
    ry, rx0, rx1, rz = ry[order], rx0[order], rx1[order], rz[order]
    new = np.ones(len(ry), dtype=bool)
    new[1:] = (rx0[1:] != rx0[:-1]) | (rx1[1:] != rx1[:-1]) | (rz[1:] != rz[:-1]) | (ry[1:] != ry[:-1] + 1)
    first = np.nonzero(new)[0]
    last = np.append(first[1:], len(ry)) - 1
    return np.stack([ry[first], rx0[first], ry[last] + 1, rx1[last] + 1], axis=1)


def generate_terrain(cfg: TerrainCfg) -> Terrain:
    """Build the whole grid (see the module docstring for layout and draw order)."""
    n, b, res = cfg.cells_per_tile, cfg.border_cells, cfg.resolution
    rows, cols = cfg.num_rows, cfg.num_cols
    ny, nx = rows * n + 2 * b + 1, cols * n + 2 * b + 1
    heights = np.zeros((ny, nx), dtype=np.float32)
    pit = np.zeros((ny, nx), dtype=bool)
    origin = (-(nx - 1) * res / 2, -(ny - 1) * res / 2)

    rng = np.random.default_rng(cfg.seed)
    difficulty = (np.arange(rows)[:, None] + rng.random((rows, cols))) / rows
    tile_rngs = rng.spawn(rows * cols)
    col_type = column_types(cfg)
    origins = np.zeros((rows, cols, 3), dtype=np.float32)
    params: list[list[dict]] = [[{} for _ in range(cols)] for _ in range(rows)]
    edge = _cheb(n) == n // 2
    for r in range(rows):  # 200 tiles, each vectorised
        for c in range(cols):
            name = cfg.types[col_type[c]]
            h, p, params[r][c] = SUB_TERRAINS[name](float(difficulty[r, c]), n, res, tile_rngs[r * cols + c])
            if h.shape != (n + 1, n + 1) or p.shape != h.shape:
                raise ValueError(f"sub-terrain {name!r} returned shape {h.shape}; expected {(n + 1, n + 1)}")
            if np.any(h[edge] != 0) or np.any(p[edge]):
                raise ValueError(f"sub-terrain {name!r}: the tile's outer vertex ring must be 0 and no pit")
            y0, x0 = b + r * n, b + c * n
            heights[y0 : y0 + n + 1, x0 : x0 + n + 1] = h - cfg.pit_depth * p
            pit[y0 : y0 + n + 1, x0 : x0 + n + 1] = p
            origins[r, c] = (origin[0] + (x0 + n // 2) * res, origin[1] + (y0 + n // 2) * res,
                             heights[y0 + n // 2, x0 + n // 2])  # fmt: skip
    return Terrain(cfg=cfg, heights=heights, pit=pit, resolution=res, origin_xy=origin,
                   tile_origins=origins, tile_type=col_type, tile_difficulty=difficulty.astype(np.float32),
                   tile_params=params)  # fmt: skip
