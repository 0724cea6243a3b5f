"""Terrain curriculum kernel against a numpy reference of the SPEC rule."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

from newton_go2.kernels.curriculum import initial_levels, terrain_curriculum_kernel

DEV = "cpu"
EP_S, TILE, ROWS = 20.0, 8.0, 10


def run(level, reset, dist, cmd, cap=9, frozen=0, seed=0, counter=0, start=None, mask_dtype=wp.int32):
    n = len(level)
    lv = wp.array(np.asarray(level, np.int32), dtype=wp.int32, device=DEV)
    st = wp.array(np.full(n, -7, np.int32) if start is None else np.asarray(start, np.int32), dtype=wp.int32, device=DEV)
    mask = np.asarray(reset).astype(bool if mask_dtype == wp.bool else np.int32)
    wp.launch(
        terrain_curriculum_kernel,
        dim=n,
        inputs=[
            wp.array(mask, dtype=mask_dtype, device=DEV),
            wp.array(np.asarray(dist, np.float32), dtype=float, device=DEV),
            wp.array(np.asarray(cmd, np.float32), dtype=float, device=DEV),
            EP_S,
            TILE,
            ROWS,
            wp.array([cap], dtype=wp.int32, device=DEV),
            wp.array([frozen], dtype=wp.int32, device=DEV),
            wp.array([seed], dtype=wp.int32, device=DEV),
            wp.array([counter], dtype=wp.int32, device=DEV),
        ],
        outputs=[lv, st],
        device=DEV,
    )
    return lv.numpy(), st.numpy()


def reference(level, reset, dist, cmd):
    """Level update without the random wrap (wrapped entries marked -1)."""
    level = np.asarray(level).copy()
    up = dist > TILE / 2
    down = ~up & (dist < 0.5 * cmd * EP_S)
    new = np.maximum(level + up.astype(int) - down.astype(int), 0)
    new = np.where(new >= ROWS, -1, new)
    return np.where(reset, new, level)


@pytest.mark.parametrize("mask_dtype", [wp.int32, wp.bool])
def test_basic_rules(mask_dtype):
    #            promote  demote  between  clamp0  promote-beats-demote
    level = [3, 3, 3, 0, 5]
    dist = [4.5, 1.0, 3.0, 0.2, 4.2]
    cmd = [0.5, 0.5, 0.2, 1.0, 1.0]  # demote thresholds 5, 5, 2, 10, 10 m
    lv, st = run(level, [1] * 5, dist, cmd, mask_dtype=mask_dtype)
    np.testing.assert_array_equal(lv, [4, 2, 3, 0, 6])
    np.testing.assert_array_equal(st, lv)


def test_wrap_past_top_is_random_in_range():
    n = 256
    lv, st = run([ROWS - 1] * n, [1] * n, [5.0] * n, [0.5] * n, seed=3)
    assert lv.min() >= 0 and lv.max() <= ROWS - 1
    assert len(np.unique(lv)) >= 8  # spread over the rows
    np.testing.assert_array_equal(st, lv)
    lv2, _ = run([ROWS - 1] * n, [1] * n, [5.0] * n, [0.5] * n, seed=3, counter=1)
    assert (lv2 != lv).any()
    lv3, _ = run([ROWS - 1] * n, [1] * n, [5.0] * n, [0.5] * n, seed=3)
    np.testing.assert_array_equal(lv3, lv)  # deterministic for the same seed / counter


def test_cap():
    lv, st = run([0, 2, 5, 9], [1] * 4, [3.0] * 4, [0.1] * 4, cap=2)  # no level change
    np.testing.assert_array_equal(lv, [0, 2, 5, 9])
    np.testing.assert_array_equal(st, [0, 2, 2, 2])
    _, st = run([0, 2, 5, 9], [1] * 4, [3.0] * 4, [0.1] * 4, cap=-1)  # no cap
    np.testing.assert_array_equal(st, [0, 2, 5, 9])


def test_frozen_leaves_levels():
    level = [3, 3, 9, 0]
    lv, st = run(level, [1] * 4, [5.0, 0.0, 5.0, 0.0], [1.0] * 4, cap=1, frozen=1)
    np.testing.assert_array_equal(lv, level)
    np.testing.assert_array_equal(st, [1, 1, 1, 0])


def test_non_reset_untouched():
    level = [3, 3, 9, 0]
    lv, st = run(level, [0, 1, 0, 0], [5.0] * 4, [1.0] * 4, start=[11, 12, 13, 14])
    np.testing.assert_array_equal(lv, [3, 4, 9, 0])
    np.testing.assert_array_equal(st, [11, 4, 13, 14])


def test_random_against_reference():
    rng = np.random.default_rng(0)
    n = 512
    level = rng.integers(0, ROWS, n)
    reset = rng.random(n) < 0.6
    dist = rng.uniform(0.0, 8.0, n)
    cmd = rng.uniform(0.0, 1.0, n)
    cap = 4
    lv, st = run(level, reset, dist, cmd, cap=cap, seed=11, start=np.full(n, 99))
    exp = reference(level, reset, dist, cmd)
    fixed = exp >= 0
    np.testing.assert_array_equal(lv[fixed], exp[fixed])
    wrapped = ~fixed
    assert wrapped.any() and ((lv[wrapped] >= 0) & (lv[wrapped] < ROWS)).all()
    np.testing.assert_array_equal(st[reset], np.minimum(lv[reset], cap))
    assert (st[~reset] == 99).all()


def test_initial_levels():
    x = initial_levels(1000, 5, np.random.default_rng(1))
    assert x.dtype == np.int32 and x.shape == (1000,)
    assert set(np.unique(x)) == set(range(6))
    assert (initial_levels(10, 0, np.random.default_rng(1)) == 0).all()
