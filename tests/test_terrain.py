"""Terrain generator, ray mesh, heightfield arrays and exports (small grids, fast)."""

from __future__ import annotations

import time
from fractions import Fraction

import numpy as np
import pytest

from newton_go2.scenes.terrain import (
    HELD_OUT_TYPES,
    SUB_TERRAINS,
    TRAINED_TYPES,
    TerrainCfg,
    column_types,
    generate_terrain,
)

FOUR = ("flat", "rough", "stairs", "gap")


def small_cfg(**kw) -> TerrainCfg:
    base = dict(types=FOUR, proportions=(0.25, 0.25, 0.25, 0.25), num_rows=10, num_cols=4, border=1.0, seed=3)
    base.update(kw)
    return TerrainCfg(**base)


@pytest.fixture(scope="module")
def terrain():
    return generate_terrain(small_cfg())


def tile(t, r, c):
    """(heights, pit) of tile (r, c), (n + 1, n + 1)."""
    n, b = t.cfg.cells_per_tile, t.cfg.border_cells
    sl = (slice(b + r * n, b + (r + 1) * n + 1), slice(b + c * n, b + (c + 1) * n + 1))
    return t.heights[sl].astype(np.float64), t.pit[sl]


def column_of(t, name):
    return int(np.flatnonzero(t.tile_type == t.cfg.types.index(name))[0])


# --- column assignment -------------------------------------------------------------------------


def largest_remainder(props: tuple[str, ...], cols: int) -> list[int]:
    """Reference in exact rational arithmetic (proportions given as decimal strings)."""
    q = [Fraction(p) * cols for p in props]
    counts = [int(x) for x in q]  # floor (all >= 0)
    order = sorted(range(len(q)), key=lambda i: (-(q[i] - counts[i]), i))
    for i in order[: cols - sum(counts)]:
        counts[i] += 1
    return counts


def test_column_types_p0_exact():
    cfg = TerrainCfg(types=FOUR, proportions=(0.35, 0.35, 0.15, 0.15), num_cols=20)
    expected = [0] * 7 + [1] * 7 + [2] * 3 + [3] * 3
    got = column_types(cfg)
    assert got.dtype == np.int32 and got.shape == (20,)
    assert got.tolist() == expected


@pytest.mark.parametrize(
    "props",
    [("0.35", "0.35", "0.15", "0.15"), ("0.25", "0.35", "0.25", "0.15"), ("0.10", "0.10", "0.75", "0.05"),
     ("0.15", "0.25", "0.40", "0.20"), ("0.25", "0.25", "0.25", "0.25"), ("0.3", "0.3", "0.3", "0.1")],
)  # fmt: skip
@pytest.mark.parametrize("cols", [20, 7, 3])
def test_column_types_largest_remainder(props, cols):
    cfg = TerrainCfg(types=FOUR, proportions=tuple(float(p) for p in props), num_cols=cols)
    got = column_types(cfg)
    counts = largest_remainder(props, cols)
    assert np.bincount(got, minlength=4).tolist() == counts
    assert got.tolist() == sorted(got.tolist())  # contiguous, in type order


def test_column_types_ties_go_to_earlier_type():
    cfg = TerrainCfg(types=("flat", "rough", "stairs"), proportions=(1 / 3, 1 / 3, 1 / 3), num_cols=20)
    assert np.bincount(column_types(cfg)).tolist() == [7, 7, 6]
    cfg = TerrainCfg(types=("flat", "rough"), proportions=(0.5, 0.5), num_cols=3)
    assert column_types(cfg).tolist() == [0, 0, 1]


# --- per-type geometry, measured from the grid -------------------------------------------------


def test_difficulty_rows(terrain):
    d = terrain.tile_difficulty
    assert d.shape == (10, 4) and d.dtype == np.float32
    rows = np.arange(10)[:, None]
    assert np.all(d >= rows / 10) and np.all(d < (rows + 1) / 10)


def test_stairs_step_height_from_grid(terrain):
    c = column_of(terrain, "stairs")
    n = terrain.cfg.cells_per_tile
    for r in range(terrain.cfg.num_rows):
        h, pit = tile(terrain, r, c)
        d = float(terrain.tile_difficulty[r, c])
        prm = terrain.tile_params[r][c]
        assert not pit.any()
        line = h[n // 2, n // 2 :]  # centre outwards along +x
        rises = np.diff(line)
        rises = rises[np.abs(rises) > 1e-6]
        assert len(rises) == prm["num_steps"] == 8
        np.testing.assert_allclose(rises, 0.04 + 0.12 * d, atol=1e-3)  # every step measured
        assert line[-1] == 0.0 and line[0] == pytest.approx(-8 * (0.04 + 0.12 * d), abs=1e-5)
        # platform 3 m: 61 vertices (both step edges on grid lines), steps 0.3 m = 6 cells apart
        assert np.count_nonzero(h[n // 2] == h.min()) == 61
        edges = np.flatnonzero(np.abs(np.diff(line)) > 1e-6)
        assert np.all(np.diff(edges) == 6) and edges[0] == 30
        assert prm["step_width"] == 0.3 and prm["platform"] == 3.0


def test_gap_width_by_row(terrain):
    c = column_of(terrain, "gap")
    res, n = terrain.resolution, terrain.cfg.cells_per_tile
    realised = []
    for r in range(terrain.cfg.num_rows):
        h, pit = tile(terrain, r, c)
        d = float(terrain.tile_difficulty[r, c])
        prm = terrain.tile_params[r][c]
        w = prm["gap_width"]
        assert w == pytest.approx(0.2 * d, rel=1e-6)
        line = pit[n // 2, n // 2 :]
        pits = np.flatnonzero(line)
        opening = 0.0 if pits.size == 0 else (pits.size + 1) * res  # between the last solid vertices
        if pits.size:
            assert np.all(np.diff(pits) == 1) and pits[0] == 21  # platform edge at 1.0 m
            np.testing.assert_allclose(h[pit], -terrain.cfg.pit_depth)
        assert prm["gap_width_grid"] == pytest.approx(opening, abs=1e-9)
        if w >= 1.5 * res:
            assert abs(opening - w) <= 0.5 * res + 1e-9
        else:  # below 1.5 cells only 0 or 2 cells exist: nearest of the two, none at <= 1 cell
            assert opening == (0.0 if w <= res else pytest.approx(2 * res))
        assert np.all(h[~pit] == 0.0)
        realised.append(opening)
    assert realised == sorted(realised) and realised[-1] > 0.1


def test_rough_amplitude_grows(terrain):
    c = column_of(terrain, "rough")
    peaks = []
    for r in range(terrain.cfg.num_rows):
        h, _ = tile(terrain, r, c)
        a = terrain.tile_params[r][c]["amplitude"]
        assert a == pytest.approx(0.01 + 0.05 * float(terrain.tile_difficulty[r, c]), rel=1e-6)
        assert h.min() >= 0.0 and h.max() <= a + 1e-6
        coarse = h[::2, ::2]  # the 0.1 m samples, quantised to 0.005 m
        np.testing.assert_allclose(coarse / 0.005, np.round(coarse / 0.005), atol=1e-3)
        peaks.append(h.max())
    assert np.all(np.diff(peaks) > 0)


def test_all_sub_terrains_contract():
    n, res = 160, 0.05
    edge = np.zeros((n + 1, n + 1), dtype=bool)
    edge[[0, -1], :] = edge[:, [0, -1]] = True
    assert set(TRAINED_TYPES) | set(HELD_OUT_TYPES) == set(SUB_TERRAINS)
    for name, fn in SUB_TERRAINS.items():
        for d in (0.0, 0.5, 0.99):
            h, pit, prm = fn(d, n, res, np.random.default_rng(0))
            assert h.shape == pit.shape == (n + 1, n + 1) and pit.dtype == bool, name
            assert np.all(h[edge] == 0) and not pit[edge].any(), name
            assert not pit[n // 2 - 19 : n // 2 + 20, n // 2 - 19 : n // 2 + 20].any(), name  # spawn area
            assert isinstance(prm, dict)


def test_held_out_generate():
    t = generate_terrain(small_cfg(types=HELD_OUT_TYPES, num_rows=3))
    assert np.isfinite(t.heights).all()
    c = column_of(t, "stepping_stones")
    assert t.pit.any() and all(t.tile_params[r][c]["stone_gap"] >= 0.1 for r in range(3))


# --- determinism, frame, queries -----------------------------------------------------------------


def test_determinism():
    a, b = generate_terrain(small_cfg(num_rows=4)), generate_terrain(small_cfg(num_rows=4))
    for f in ("heights", "pit", "tile_origins", "tile_difficulty", "tile_type"):
        assert getattr(a, f).tobytes() == getattr(b, f).tobytes(), f
    assert a.tile_params == b.tile_params
    c = generate_terrain(small_cfg(num_rows=4, seed=4))
    assert a.heights.tobytes() != c.heights.tobytes()
    assert not np.array_equal(a.tile_difficulty, c.tile_difficulty)


def test_frame_and_tile_origins(terrain):
    ny, nx = terrain.heights.shape
    n, b = terrain.cfg.cells_per_tile, terrain.cfg.border_cells
    assert (ny, nx) == (10 * n + 2 * b + 1, 4 * n + 2 * b + 1) and terrain.heights.dtype == np.float32
    assert terrain.origin_xy == pytest.approx((-(nx - 1) * 0.025, -(ny - 1) * 0.025))  # centred on 0
    o = terrain.tile_origins
    assert o.shape == (10, 4, 3) and o.dtype == np.float32
    np.testing.assert_allclose(o[0, 0, :2], (-16 + 4, -40 + 4), atol=1e-5)
    np.testing.assert_allclose(o[:, 1, 0] - o[:, 0, 0], 8.0, atol=1e-5)
    np.testing.assert_allclose(o[1, :, 1] - o[0, :, 1], 8.0, atol=1e-5)
    np.testing.assert_allclose(terrain.height_at(o[..., 0], o[..., 1]), o[..., 2], atol=1e-6)
    stairs = column_of(terrain, "stairs")
    assert np.all(o[:, stairs, 2] < -0.3)  # spawn on the low platform


def test_height_at_matches_vertices_and_is_bilinear(terrain):
    xs, ys = terrain.vertex_xy()
    iy, ix = np.array([0, 5, 400, 800]), np.array([0, 7, 300, 500])
    np.testing.assert_allclose(terrain.height_at(xs[ix], ys[iy]), terrain.heights[iy, ix], atol=1e-6)
    h = terrain.heights
    mid = terrain.height_at(xs[300] + 0.01, ys[400] + 0.03)
    tx, ty = 0.2, 0.6
    ref = (h[400, 300] * (1 - tx) + h[400, 301] * tx) * (1 - ty) + (h[401, 300] * (1 - tx) + h[401, 301] * tx) * ty
    assert mid == pytest.approx(float(ref), abs=1e-6)
    assert terrain.height_at(1e4, -1e4) == 0.0  # clamped onto the flat border


def test_heightfield_arrays(terrain):
    h, hx, hy, centre = terrain.heightfield_arrays()
    ny, nx = h.shape
    assert h.dtype == np.float32 and centre == pytest.approx((0.0, 0.0), abs=1e-9)
    assert hx == pytest.approx((nx - 1) * 0.025) and hy == pytest.approx((ny - 1) * 0.025)
    assert h[terrain.pit].max() == pytest.approx(-terrain.cfg.pit_depth)


def test_ray_mesh_pit_free_count():
    t = generate_terrain(small_cfg(types=("flat", "stairs"), proportions=(0.5, 0.5), num_rows=2, num_cols=2))
    v, i = t.ray_mesh_arrays(merge_flat=False)
    ny, nx = t.heights.shape
    assert v.dtype == np.float32 and v.shape == (ny * nx, 3) and i.dtype == np.int32
    assert i.size == 3 * 2 * (ny - 1) * (nx - 1)
    tri = v[i.reshape(-1, 3)]
    e1, e2 = tri[:, 1, :2] - tri[:, 0, :2], tri[:, 2, :2] - tri[:, 0, :2]
    assert np.all(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0] > 0)  # counter-clockwise from above
    np.testing.assert_array_equal(v[:, 2], t.heights.ravel())


def test_ray_mesh_omits_pit_triangles(terrain):
    v, i = terrain.ray_mesh_arrays(merge_flat=False)
    _, full = terrain.ray_mesh_arrays(omit_pits=False, merge_flat=False)
    pit = terrain.pit.ravel()
    assert pit.any() and not pit[i].any()
    # every omitted triangle touches a pit vertex, so the hole is exactly the pit neighbourhood
    full_t = full.reshape(-1, 3)
    assert i.size // 3 == np.count_nonzero(~pit[full_t].any(axis=1))
    # a downward ray over the middle of the widest gap finds no triangle under it
    c, r = column_of(terrain, "gap"), terrain.cfg.num_rows - 1
    ox, oy, _ = terrain.tile_origins[r, c]
    x = ox + 1.0 + terrain.tile_params[r][c]["gap_width_grid"] / 2
    tri = v[i.reshape(-1, 3)]
    inside = (tri[:, :, 0].min(1) <= x) & (tri[:, :, 0].max(1) >= x)
    inside &= (tri[:, :, 1].min(1) <= oy) & (tri[:, :, 1].max(1) >= oy)
    assert not inside.any()


def test_merged_ray_mesh_is_the_same_surface(terrain):
    """Level rectangles replace their cells: far fewer triangles, the same height under every ray."""
    import warp as wp

    v, i = terrain.ray_mesh_arrays()
    v0, i0 = terrain.ray_mesh_arrays(merge_flat=False)
    assert i.dtype == np.int32 and v.dtype == np.float32 and i.size < 0.6 * i0.size
    assert np.array_equal(np.unique(i), np.arange(len(v)))  # every kept vertex is used by a triangle
    k = np.lexsort((v[:, 0], v[:, 1]))  # kept vertices stay in grid order (row by row, x within)
    assert np.array_equal(k, np.arange(len(v)))
    tri = v[i.reshape(-1, 3)].astype(np.float64)
    e1, e2 = tri[:, 1, :2] - tri[:, 0, :2], tri[:, 2, :2] - tri[:, 0, :2]
    assert np.all(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0] > 0)  # counter-clockwise from above
    # same area covered: the merged triangles tile exactly what the kept grid triangles tile
    def area(t):  # total of the triangles' areas seen from above (z of the 2-D cross product)
        a, b = t[:, 1, :2] - t[:, 0, :2], t[:, 2, :2] - t[:, 0, :2]
        return 0.5 * np.abs(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]).astype(np.float64).sum()
    assert area(tri) == pytest.approx(area(v0[i0.reshape(-1, 3)].astype(np.float64)), rel=1e-9)
    xs, ys = terrain.vertex_xy()
    rng = np.random.default_rng(1)
    n = 20000  # random points, plus points exactly on grid lines (the T-junction edges)
    px = np.concatenate([rng.uniform(xs[0], xs[-1], n), rng.choice(xs, n)])
    py = np.concatenate([rng.choice(ys, n), rng.uniform(ys[0], ys[-1], n)])
    px, py = np.concatenate([px, rng.uniform(xs[0], xs[-1], n)]), np.concatenate([py, rng.uniform(ys[0], ys[-1], n)])
    starts = wp.array(np.stack([px, py, np.full_like(px, 5.0)], 1).astype(np.float32), dtype=wp.vec3, device="cpu")
    out = []
    for verts, idx in ((v, i), (v0, i0)):
        mesh = wp.Mesh(points=wp.array(verts, dtype=wp.vec3, device="cpu"), indices=wp.array(idx, dtype=wp.int32, device="cpu"))
        t = wp.zeros(len(px), dtype=float, device="cpu")
        wp.launch(_cast_down, dim=len(px), inputs=[mesh.id, starts], outputs=[t], device="cpu")
        out.append(t.numpy())
    hit = ~np.isnan(out[1])
    assert hit.mean() > 0.9 and np.array_equal(hit, ~np.isnan(out[0]))
    np.testing.assert_allclose(out[0][hit], out[1][hit], atol=1e-5)


def test_full_size_is_fast():
    cfg = TerrainCfg(types=FOUR, proportions=(0.35, 0.35, 0.15, 0.15))
    t0 = time.perf_counter()
    t = generate_terrain(cfg)
    assert time.perf_counter() - t0 < 5.0
    assert t.heights.shape == (2401, 4001)


# --- validation ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "kw, needle",
    [
        (dict(types=("flat", "lava"), proportions=(0.5, 0.5)), "'lava'"),
        (dict(proportions=(0.5, 0.5, 0.25, 0.25)), "1.5"),
        (dict(proportions=(0.5, 0.5, 0.25)), "proportions="),
        (dict(proportions=(1.25, -0.25, 0.0, 0.0)), "-0.25"),
        (dict(types=("flat", "flat"), proportions=(0.5, 0.5)), "duplicates"),
        (dict(num_rows=0), "num_rows=0"),
        (dict(num_cols=2.5), "num_cols=2.5"),
        (dict(tile_size=-8.0), "tile_size=-8.0"),
        (dict(tile_size=8.03), "tile_size=8.03"),
        (dict(tile_size=8.05), "tile_size=8.05"),  # odd number of cells: no centre vertex
        (dict(resolution=0.0), "resolution=0.0"),
        (dict(border=-1.0), "border=-1.0"),
        (dict(border=1.01), "border=1.01"),
        (dict(pit_depth=0.0), "pit_depth=0.0"),
        (dict(seed=-1), "seed=-1"),
    ],
)
def test_bad_config_raises(kw, needle):
    with pytest.raises(ValueError) as e:
        small_cfg(**kw)
    assert needle in str(e.value) and "\n" not in str(e.value)


# --- exports ------------------------------------------------------------------------------------


def test_usd_round_trip(tmp_path):
    pytest.importorskip("pxr")
    from pxr import Usd, UsdGeom, UsdPhysics

    from newton_go2.scenes.terrain_export import write_terrain_usd

    t = generate_terrain(small_cfg(num_rows=2))
    out = write_terrain_usd(t, tmp_path / "terrain.usda")
    assert [p.name for p in tmp_path.iterdir()] == ["terrain.usda"]  # no temp file left behind
    stage = Usd.Stage.Open(str(out))
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z and UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/Terrain/Surface"))
    ny, nx = t.heights.shape
    pts = np.asarray(mesh.GetPointsAttr().Get())
    assert pts.shape == (ny * nx, 3)
    counts = np.asarray(mesh.GetFaceVertexCountsAttr().Get())
    assert counts.size == 2 * (ny - 1) * (nx - 1) and np.all(counts == 3)  # pits kept as deep cells
    assert pts[:, 2].min() == pytest.approx(-t.cfg.pit_depth)
    assert mesh.GetPrim().HasAPI(UsdPhysics.CollisionAPI)


def test_preview_png(tmp_path):
    from newton_go2.scenes.terrain_export import write_terrain_preview

    t = generate_terrain(small_cfg(num_rows=3))
    out = write_terrain_preview(t, tmp_path / "preview.png")
    data = out.read_bytes()
    assert len(data) > 1000 and data[:8] == b"\x89PNG\r\n\x1a\n"


import warp as _wp  # noqa: E402


@_wp.kernel
def _cast_down(mesh: _wp.uint64, starts: _wp.array(dtype=_wp.vec3), t: _wp.array(dtype=float)):
    k = _wp.tid()
    q = _wp.mesh_query_ray(mesh, starts[k], _wp.vec3(0.0, 0.0, -1.0), 20.0)
    t[k] = q.t if q.result else _wp.nan
