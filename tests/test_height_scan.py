"""Height-scan kernels against analytic meshes on the CPU (plane, step with a vertical riser, pit)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import warp as wp

from newton_go2.kernels.height_scan import (
    NUM_RAYS,
    SCAN_NX,
    SCAN_NY,
    SCAN_OFFSET,
    HeightScanner,
    scan_pattern,
)

DEV = "cpu"
L = 5.0  # half extent of the test surfaces [m]
STEP_X, STEP_H = 0.05, 0.2  # riser at x = 0.05 (between grid lines), lower side z = 0
HOLE = (-0.25, 0.35, -0.15, 0.25)  # pit x0, x1, y0, y1 (edges between grid lines)


def _mesh(quads: list[np.ndarray]) -> wp.Mesh:
    pts, idx = [], []
    for q in quads:
        b = len(pts)
        pts.extend(q)
        idx.extend([b, b + 1, b + 2, b, b + 2, b + 3])
    return wp.Mesh(
        points=wp.array(np.asarray(pts, np.float32), dtype=wp.vec3, device=DEV),
        indices=wp.array(np.asarray(idx, np.int32), dtype=wp.int32, device=DEV),
    )


def _hquad(x0, x1, y0, y1, z):
    return np.array([[x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z]], np.float32)


def plane_mesh(z=0.3):
    return _mesh([_hquad(-L, L, -L, L, z)])


def step_mesh():
    riser = np.array([[STEP_X, -L, 0.0], [STEP_X, L, 0.0], [STEP_X, L, STEP_H], [STEP_X, -L, STEP_H]], np.float32)
    return _mesh([_hquad(-L, STEP_X, -L, L, 0.0), _hquad(STEP_X, L, -L, L, STEP_H), riser])


def hole_mesh(hole=HOLE):
    x0, x1, y0, y1 = hole
    return _mesh(
        [
            _hquad(-L, x0, -L, L, 0.0),
            _hquad(x1, L, -L, L, 0.0),
            _hquad(x0, x1, -L, y0, 0.0),
            _hquad(x0, x1, y1, L, 0.0),
        ]
    )


def h_plane(x, y, z=0.3):
    return np.full_like(x, z)


def h_step(x, y):
    return np.where(x > STEP_X, STEP_H, 0.0)


def h_hole(x, y, hole=HOLE):
    x0, x1, y0, y1 = hole
    return np.where((x > x0) & (x < x1) & (y > y0) & (y < y1), np.nan, 0.0)


def yaw_quat(yaw, roll=0.0, pitch=0.0):
    """Warp (x, y, z, w) quaternion for R = Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return [
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    ]


def reference(hfun, pos, yaws):
    """Numpy reference: expected (scan, hit_z) (N, 187) for bases at pos (N, 3) with yaws (N,)."""
    p = scan_pattern().astype(np.float64)
    out_s, out_h = [], []
    for (bx, by, bz), yaw in zip(pos, yaws):
        c, s = math.cos(yaw), math.sin(yaw)
        wx = bx + c * p[:, 0] - s * p[:, 1]
        wy = by + s * p[:, 0] + c * p[:, 1]
        h = hfun(wx, wy)
        sc = np.clip(bz - h - SCAN_OFFSET, -1.0, 1.0)
        out_s.append(np.where(np.isnan(h), -1.0, sc))
        out_h.append(h)
    return np.array(out_s), np.array(out_h)


def run(mesh, pos, quats, noise=0.0, seed=0, counter=0):
    hs = HeightScanner(mesh, len(pos), DEV, noise_scale=noise, seed=seed)
    hs.counter.fill_(counter)
    hs.update(
        wp.array(np.asarray(pos, np.float32), dtype=wp.vec3, device=DEV),
        wp.array(np.asarray(quats, np.float32), dtype=wp.quat, device=DEV),
    )
    return hs


def test_pattern_layout():
    p = scan_pattern()
    assert p.shape == (NUM_RAYS, 2) and p.dtype == np.float32
    np.testing.assert_allclose(p.mean(0), 0.0, atol=1e-6)
    np.testing.assert_allclose(p.min(0), [-0.8, -0.5], atol=1e-6)
    np.testing.assert_allclose(p.max(0), [0.8, 0.5], atol=1e-6)
    g = p.reshape(SCAN_NY, SCAN_NX, 2)  # x varies fastest
    np.testing.assert_allclose(np.diff(g[..., 0], axis=1), 0.1, atol=1e-6)
    np.testing.assert_allclose(np.diff(g[..., 1], axis=0), 0.1, atol=1e-6)
    np.testing.assert_allclose(np.diff(g[..., 1], axis=1), 0.0, atol=1e-7)


def test_plane_values_and_base_height():
    pos = [[0.0, 0.0, 0.9], [1.0, -2.0, 0.7], [-3.0, 2.5, 0.65]]
    yaws = [0.0, 1.0, -2.5]
    hs = run(plane_mesh(), pos, [yaw_quat(y) for y in yaws])
    exp, _ = reference(h_plane, pos, yaws)
    np.testing.assert_allclose(hs.scan.numpy(), exp, atol=1e-3)
    np.testing.assert_allclose(hs.hit_z.numpy(), 0.3, atol=1e-3)
    np.testing.assert_allclose(hs.base_height.numpy(), np.array(pos)[:, 2] - 0.3, atol=1e-3)
    assert (hs.num_hits.numpy() == NUM_RAYS).all()


@pytest.mark.parametrize("yaw", [0.0, math.pi / 2, 0.7, -2.0, math.pi])
def test_step_matches_reference(yaw):
    pos = [[0.0, 0.0, 0.8], [0.3, 0.2, 0.75]]
    yaws = [yaw, yaw]
    hs = run(step_mesh(), pos, [yaw_quat(y) for y in yaws])
    exp_s, exp_h = reference(h_step, pos, yaws)
    np.testing.assert_allclose(hs.scan.numpy(), exp_s, atol=1e-3)
    np.testing.assert_allclose(hs.hit_z.numpy(), exp_h, atol=1e-3)
    np.testing.assert_allclose(hs.base_height.numpy(), np.array(pos)[:, 2] - exp_h.mean(1), atol=1e-3)


def test_step_axis_rotates_with_yaw():
    """Yaw 0: the step runs along the grid x axis; yaw 90 deg: along the grid y axis."""
    hs = run(step_mesh(), [[0.0, 0.0, 0.8]] * 2, [yaw_quat(0.0), yaw_quat(math.pi / 2)])
    g = hs.scan.numpy().reshape(2, SCAN_NY, SCAN_NX)
    # yaw 0: columns ix <= 8 (x <= 0) low (0.3), ix >= 9 high (0.1); constant along y
    np.testing.assert_allclose(g[0][:, :9], 0.3, atol=1e-3)
    np.testing.assert_allclose(g[0][:, 9:], 0.1, atol=1e-3)
    # yaw 90: world x = -y_local, so rows with y_local < 0 (iy <= 4) are high, the rest low
    np.testing.assert_allclose(g[1][:5, :], 0.1, atol=1e-3)
    np.testing.assert_allclose(g[1][5:, :], 0.3, atol=1e-3)


def test_roll_pitch_ignored():
    pos = [[0.2, -0.1, 0.8]] * 2
    hs = run(step_mesh(), pos, [yaw_quat(0.6), yaw_quat(0.6, roll=0.4, pitch=-0.5)])
    s = hs.scan.numpy()
    np.testing.assert_allclose(s[0], s[1], atol=1e-5)
    np.testing.assert_allclose(s, reference(h_step, pos, [0.6, 0.6])[0], atol=1e-3)


def test_hole_misses_read_minus_one():
    pos = [[0.0, 0.0, 0.8], [0.1, 0.0, 0.8]]
    yaws = [0.0, math.pi / 2]
    hs = run(hole_mesh(), pos, [yaw_quat(y) for y in yaws], noise=0.1)
    exp_s, exp_h = reference(h_hole, pos, yaws)
    miss = np.isnan(exp_h)
    assert miss.sum(1).min() > 0 and (~miss).sum(1).min() > 0
    s, h = hs.scan.numpy(), hs.hit_z.numpy()
    assert (s[miss] == -1.0).all()  # exact, even with noise on
    assert np.isnan(h[miss]).all() and np.isfinite(h[~miss]).all()
    np.testing.assert_allclose(s[~miss], exp_s[~miss], atol=0.1 + 1e-3)
    np.testing.assert_array_equal(hs.num_hits.numpy(), (~miss).sum(1))
    np.testing.assert_allclose(hs.base_height.numpy(), 0.8, atol=1e-3)  # misses ignored (hits at z=0)


def test_all_miss_keeps_base_height_finite():
    big = (-2.0, 2.0, -2.0, 2.0)
    hs = run(hole_mesh(big), [[0.0, 0.0, 0.8], [3.0, 0.0, 0.5]], [yaw_quat(0.3)] * 2)
    assert (hs.scan.numpy()[0] == -1.0).all()
    np.testing.assert_array_equal(hs.num_hits.numpy(), [0, NUM_RAYS])
    bh = hs.base_height.numpy()
    assert np.isfinite(bh).all()
    np.testing.assert_allclose(bh, [0.0, 0.5], atol=1e-3)  # all-miss env keeps its previous value (0)
    # after a valid reading, an all-miss step keeps the last valid value
    pos_ok = wp.array(np.array([[3.0, 0.0, 0.6], [3.0, 0.0, 0.5]], np.float32), dtype=wp.vec3, device=DEV)
    quat = wp.array(np.array([yaw_quat(0.3)] * 2, np.float32), dtype=wp.quat, device=DEV)
    hs.update(pos_ok, quat)
    pos_gap = wp.array(np.array([[0.0, 0.0, 0.9], [3.0, 0.0, 0.5]], np.float32), dtype=wp.vec3, device=DEV)
    hs.update(pos_gap, quat)
    np.testing.assert_allclose(hs.base_height.numpy(), [0.6, 0.5], atol=1e-3)
    assert hs.num_hits.numpy()[0] == 0


def test_clipping():
    hs = run(plane_mesh(0.3), [[0.0, 0.0, 3.0], [0.0, 0.0, -0.7], [0.0, 0.0, 1.7]], [yaw_quat(0.0)] * 3)
    s = hs.scan.numpy()
    assert (s[0] == 1.0).all() and (s[1] == -1.0).all()
    np.testing.assert_allclose(s[2], 0.9, atol=1e-3)


def test_noise_bounded_and_changes_with_counter():
    pos, q = [[0.0, 0.0, 0.9]] * 3, [yaw_quat(0.0)] * 3
    clean = 0.9 - 0.3 - SCAN_OFFSET
    amp = 0.05
    a = run(plane_mesh(), pos, q, noise=amp, seed=7, counter=0).scan.numpy()
    a2 = run(plane_mesh(), pos, q, noise=amp, seed=7, counter=0).scan.numpy()
    b = run(plane_mesh(), pos, q, noise=amp, seed=7, counter=1).scan.numpy()
    c = run(plane_mesh(), pos, q, noise=amp, seed=8, counter=0).scan.numpy()
    for x in (a, b, c):
        dev = x - clean
        assert np.abs(dev).max() <= amp + 1e-3
        assert dev.std() > 0.2 * amp  # actually noisy
    np.testing.assert_array_equal(a, a2)  # deterministic
    assert not np.allclose(a, b) and not np.allclose(a, c)
    assert not np.allclose(a[0], a[1])  # envs get different noise
    hs = run(plane_mesh(), pos, q, noise=amp)
    hs.set_noise(0.0)
    hs.update(
        wp.array(np.asarray(pos, np.float32), dtype=wp.vec3, device=DEV),
        wp.array(np.asarray(q, np.float32), dtype=wp.quat, device=DEV),
    )
    np.testing.assert_allclose(hs.scan.numpy(), clean, atol=1e-3)
