"""Height scan: 17 x 11 downward ray casts per env against the static terrain mesh (SPEC, Observation).

Ray pattern (``scan_pattern``): a 1.6 m x 1.0 m grid, 0.1 m apart, centred on the base, in the
yaw-aligned base frame (x forward, y left). Ordering is Isaac Lab's GridPattern ``ordering="xy"``:
x varies fastest, ray ``k = iy * SCAN_NX + ix`` with x = -0.8 + 0.1 ix, y = -0.5 + 0.1 iy.

Each ray starts ``RAY_START_HEIGHT`` (2 m) above the base at the base's xy plus the yaw-rotated
offset, and is cast straight down (0, 0, -1) up to ``RAY_MAX_DIST`` (12 m). Only the yaw of the
base orientation rotates the pattern (roll and pitch are ignored).

Per ray:
* ``hit_z`` [m]: world z of the hit, or NaN on a miss (``MISS_HEIGHT``; test with ``wp.isnan``).
* ``scan``: clip(base_z - hit_z - 0.5 + noise, -1, 1) with noise ~ U(-a, a), a = ``noise_scale[0]``;
  exactly -1 on a miss (no noise on misses).

Terrain-relative base height (rewards): ``base_height = base_z - mean(hit_z over rays that hit)``
and ``num_hits``. If every ray missed (over a gap), ``base_height`` keeps its previous value (the
last valid one; 0 after allocation) and ``num_hits = 0``: rewards must ignore envs with 0 hits.

Noise RNG: per step ``s = rand_init(seed[0], counter[0])``, per thread
``rand_init(int(s), env * NUM_RAYS + ray)``; the caller increments ``counter`` between steps.
"""

from __future__ import annotations

import numpy as np
import warp as wp

SCAN_NX = 17  # rays along the yaw-frame x (forward) axis, 1.6 m
SCAN_NY = 11  # rays along the yaw-frame y (lateral) axis, 1.0 m
SCAN_SPACING = 0.1  # [m]
NUM_RAYS = SCAN_NX * SCAN_NY  # 187
SCAN_OFFSET = 0.5  # [m] subtracted from base_z - hit_z
RAY_START_HEIGHT = 2.0  # [m] rays start this far above the base (no terrain rises higher; short rays prune the BVH)
RAY_MAX_DIST = 12.0  # [m]
SCAN_CLIP = 1.0
MISS_HEIGHT = float("nan")  # hit_z on a miss

assert NUM_RAYS == 187


def scan_pattern() -> np.ndarray:
    """Ray (x, y) offsets [m] in the yaw frame, float32 (187, 2), x fastest (k = iy * 17 + ix)."""
    x = (np.arange(SCAN_NX) - (SCAN_NX - 1) / 2) * SCAN_SPACING
    y = (np.arange(SCAN_NY) - (SCAN_NY - 1) / 2) * SCAN_SPACING
    gx, gy = np.meshgrid(x, y, indexing="xy")  # (NY, NX): x varies along the last axis
    return np.stack([gx.ravel(), gy.ravel()], axis=1).astype(np.float32)


@wp.func
def yaw_from_quat(q: wp.quat) -> float:
    """Yaw [rad] of a Warp quaternion (x, y, z, w)."""
    return wp.atan2(2.0 * (q[3] * q[2] + q[0] * q[1]), 1.0 - 2.0 * (q[1] * q[1] + q[2] * q[2]))


@wp.kernel
def height_scan_kernel(
    mesh: wp.uint64,
    base_pos: wp.array(dtype=wp.vec3),
    base_quat: wp.array(dtype=wp.quat),
    pattern: wp.array(dtype=wp.vec2),
    noise_scale: wp.array(dtype=float),
    seed: wp.array(dtype=wp.int32),
    counter: wp.array(dtype=wp.int32),
    env_mask: wp.array(dtype=wp.int32),
    use_mask: int,
    # outputs
    scan: wp.array2d(dtype=float),
    hit_z: wp.array2d(dtype=float),
):
    """dim = (num_envs, NUM_RAYS). base_pos [m] (N,), base_quat (N,); scan, hit_z (N, 187).

    With ``use_mask`` only envs whose ``env_mask`` is set are re-cast (e.g. just re-spawned ones).
    """
    i, k = wp.tid()
    if k >= pattern.shape[0]:
        return
    if use_mask != 0 and env_mask[i] == 0:
        return
    p = base_pos[i]
    yaw = yaw_from_quat(base_quat[i])
    c = wp.cos(yaw)
    s = wp.sin(yaw)
    o = pattern[k]
    start = wp.vec3(p[0] + c * o[0] - s * o[1], p[1] + s * o[0] + c * o[1], p[2] + RAY_START_HEIGHT)
    q = wp.mesh_query_ray(mesh, start, wp.vec3(0.0, 0.0, -1.0), RAY_MAX_DIST)
    if not q.result:
        hit_z[i, k] = wp.nan
        scan[i, k] = -SCAN_CLIP
        return
    z = start[2] - q.t
    hit_z[i, k] = z
    v = p[2] - z - SCAN_OFFSET
    a = noise_scale[0]
    if a > 0.0:
        step_seed = wp.rand_init(seed[0], counter[0])
        state = wp.rand_init(wp.int32(step_seed), i * pattern.shape[0] + k)
        v += wp.randf(state, -a, a)
    scan[i, k] = wp.clamp(v, -SCAN_CLIP, SCAN_CLIP)


@wp.kernel
def terrain_height_kernel(
    base_pos: wp.array(dtype=wp.vec3),
    hit_z: wp.array2d(dtype=float),
    env_mask: wp.array(dtype=wp.int32),
    use_mask: int,
    # outputs
    base_height: wp.array(dtype=float),
    num_hits: wp.array(dtype=wp.int32),
):
    """dim = num_envs. base_height [m] = base_z - mean finite hit_z; unchanged if no ray hit."""
    i = wp.tid()
    if i >= hit_z.shape[0]:
        return
    if use_mask != 0 and env_mask[i] == 0:
        return
    total = float(0.0)
    n = int(0)
    for k in range(hit_z.shape[1]):
        h = hit_z[i, k]
        if not wp.isnan(h):
            total += h
            n += 1
    num_hits[i] = n
    if n > 0:
        base_height[i] = base_pos[i][2] - total / float(n)


RAY_MESH_BVH = "sah"  # best traversal on the GPU too (default there is lbvh); built once, 1-2 s on a CPU


def terrain_ray_mesh(terrain, device=None, bvh: str = RAY_MESH_BVH) -> wp.Mesh:
    """The ``wp.Mesh`` the rays are cast on: ``terrain.ray_mesh_arrays()`` (level cells merged, pits
    open) with a BVH from constructor ``bvh`` ("sah", "median" or "lbvh")."""
    verts, idx = terrain.ray_mesh_arrays()
    with wp.ScopedDevice(device):
        return wp.Mesh(points=wp.array(verts, dtype=wp.vec3), indices=wp.array(idx, dtype=wp.int32),
                       bvh_constructor=bvh)  # fmt: skip


class HeightScanner:
    """Owns the scan buffers for ``num_envs`` envs and launches both kernels (no host syncs).

    Attributes (warp arrays on ``device``): ``scan`` (N, 187) float, ``hit_z`` (N, 187) float,
    ``base_height`` (N,) float [m], ``num_hits`` (N,) int32, ``pattern`` (187,) vec2,
    ``noise_scale`` (1,) float, ``seed`` (1,) int32, ``counter`` (1,) int32. ``seed`` / ``counter``
    may be passed in to share the env's RNG arrays; the caller increments ``counter``.
    """

    def __init__(
        self,
        mesh: wp.Mesh,
        num_envs: int,
        device=None,
        noise_scale: float = 0.0,
        seed: int | wp.array = 0,
        counter: wp.array | None = None,
    ):
        self.mesh = mesh  # keep the mesh alive: kernels only get its id
        self.num_envs = int(num_envs)
        self.device = wp.get_device(device)
        d = self.device
        self.pattern = wp.array(scan_pattern(), dtype=wp.vec2, device=d)
        self.noise_scale = wp.array([float(noise_scale)], dtype=float, device=d)
        self.seed = seed if isinstance(seed, wp.array) else wp.array([int(seed)], dtype=wp.int32, device=d)
        self.counter = counter if counter is not None else wp.zeros(1, dtype=wp.int32, device=d)
        self.scan = wp.zeros((self.num_envs, NUM_RAYS), dtype=float, device=d)
        self.hit_z = wp.zeros((self.num_envs, NUM_RAYS), dtype=float, device=d)
        self.base_height = wp.zeros(self.num_envs, dtype=float, device=d)
        self.num_hits = wp.zeros(self.num_envs, dtype=wp.int32, device=d)

    def set_noise(self, scale: float) -> None:
        """Set the uniform noise amplitude (host write, outside graph capture)."""
        self.noise_scale.fill_(float(scale))

    def update(self, base_pos: wp.array, base_quat: wp.array, env_mask: wp.array | None = None) -> None:
        """Cast the rays for base_pos (N,) vec3 [m] and base_quat (N,) quat (x, y, z, w).

        ``env_mask`` (N,) int32: only envs with a non-zero entry are re-cast (None: all).
        Graph-capturable; pass the same (persistent) arrays on every call when capturing.
        """
        use_mask = int(env_mask is not None)
        env_mask = env_mask if env_mask is not None else self.num_hits  # placeholder, never read
        wp.launch(
            height_scan_kernel,
            dim=(self.num_envs, NUM_RAYS),
            inputs=[self.mesh.id, base_pos, base_quat, self.pattern, self.noise_scale, self.seed, self.counter,
                    env_mask, use_mask],
            outputs=[self.scan, self.hit_z],
            device=self.device,
        )
        wp.launch(
            terrain_height_kernel,
            dim=self.num_envs,
            inputs=[base_pos, self.hit_z, env_mask, use_mask],
            outputs=[self.base_height, self.num_hits],
            device=self.device,
        )
