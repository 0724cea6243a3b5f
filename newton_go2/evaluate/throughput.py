"""Kernel-level benchmarking: env steps per second and per-phase cost of the policy step.

Each phase is timed in its own loop of K policy steps between device synchronisations, after a
warm-up that keeps kernel compilation and graph capture out of the numbers:
- physics: actions -> 4 substeps -> contact forces -> base/joint state (one CUDA graph on GPU);
- kernels: the per-step Warp kernels outside physics (height scan, when the terrain has one);
- reset: re-spawning a random 2 % of the worlds (masked kernels, ``eval_fk``, solver reset).
"""

from __future__ import annotations

import contextlib
import datetime
import platform
import time

import numpy as np
import warp as wp

MIXED_TYPES = ("flat", "rough", "stairs", "gap")


def _timed(fn, steps: int, device) -> float:
    """Seconds for ``steps`` calls of ``fn``, bracketed by device synchronisations."""
    wp.synchronize_device(device)
    t0 = time.perf_counter()
    for _ in range(steps):
        fn()
    wp.synchronize_device(device)
    return time.perf_counter() - t0


FULL_STEP_BLOCK = 20
"""Steps per timed block when the full step and physics alone alternate (``bench_full_step``)."""


def _blocks(steps: int, block: int) -> list[int]:
    """``steps`` split into blocks of ``block`` (the last one shorter)."""
    return [min(block, steps - i) for i in range(0, steps, block)]


def gpu_memory(device: str) -> dict | None:
    """GPU memory, read while the benchmark's worlds are still allocated (GiB; None on the CPU):
    the peak of this process's Warp memory pool and of torch's allocator, and what the whole card
    has in use (every process and context on it, from cudaMemGetInfo)."""
    dev = wp.get_device(device)
    if not dev.is_cuda:
        return None
    import torch

    gib = 1 / 2**30
    pool = getattr(wp, "get_mempool_used_mem_high", None)  # Warp's stream-ordered pool, if this Warp has it
    out = {"warp_pool_peak_gib": pool(dev) * gib if pool is not None else None,
           "torch_peak_gib": torch.cuda.max_memory_allocated(dev.ordinal) * gib if torch.cuda.is_initialized() else 0.0,
           "card_used_gib": (dev.total_memory - dev.free_memory) * gib if hasattr(dev, "free_memory") else None}  # fmt: skip
    return out


def build_terrain(name: str, num_rows: int = 10, num_cols: int = 20, seed: int = 0):
    """``plane`` -> None; ``mixed`` -> the four trained terrain types in equal shares."""
    if name == "plane":
        return None
    from newton_go2.scenes.terrain import TerrainCfg, generate_terrain

    cfg = TerrainCfg(types=MIXED_TYPES, proportions=(0.25,) * 4, num_rows=num_rows, num_cols=num_cols, seed=seed)
    return generate_terrain(cfg)


def spread_origins(terrain, num_envs: int, seed: int = 0) -> np.ndarray:
    """Tile-centre origins (N, 3), envs spread over all tiles; zeros on a plane."""
    if terrain is None:
        return np.zeros((num_envs, 3), np.float32)
    tiles = terrain.tile_origins.reshape(-1, 3)
    return tiles[np.random.default_rng(seed).integers(0, len(tiles), num_envs)]


def bench_env(num_envs: int, device: str, terrain: str = "plane", steps: int = 200, warmup: int = 20,
              seed: int = 0, contacts: str = "default") -> dict:  # fmt: skip
    """Build a ``Go2Sim`` with ``num_envs`` worlds and time its phases; returns one JSON-ready row."""
    from newton_go2.env.sim import HEIGHTFIELD_CFG, MUJOCO_HEIGHTFIELD_CONTACTS, Go2Sim, SimCfg
    from newton_go2.kernels.height_scan import RAY_MESH_BVH, HeightScanner, terrain_ray_mesh

    t_build = time.perf_counter()
    ground = build_terrain(terrain, seed=seed)
    cfg = SimCfg(seed=seed, origins=tuple(map(tuple, spread_origins(ground, num_envs, seed))))
    if ground is not None:
        cfg = SimCfg(**{**cfg.__dict__, **HEIGHTFIELD_CFG, **(MUJOCO_HEIGHTFIELD_CONTACTS if contacts == "mujoco" else {})})
    sim = Go2Sim(num_envs, device, cfg, terrain=ground)
    scanner = None
    if ground is not None:
        scanner = HeightScanner(terrain_ray_mesh(ground, sim.device), num_envs, device=sim.device)
    build_s = time.perf_counter() - t_build

    rng = np.random.default_rng(seed)
    reset_mask = (rng.random(num_envs) < 0.02).astype(np.int32)
    reset_mask[0] = 1

    def scan():
        scanner.update(sim.base_pos, sim.base_quat)

    def reset():
        sim.reset()

    # Warm-up: compile and load every module (and let the robots settle) before timing.
    for _ in range(warmup):
        sim.step()
        if scanner is not None:
            scan()
    physics_s = _timed(sim.step, steps, sim.device)
    kernels_s = _timed(scan, steps, sim.device) if scanner is not None else 0.0
    sim.reset_mask.assign(reset_mask)
    reset()
    reset_s = _timed(reset, steps, sim.device)
    sim.reset_mask.zero_()
    overflow = sim.overflow_worlds()
    finite = bool(np.isfinite(sim.t.base_pos.cpu().numpy()).all())
    scan_ms_by_bvh = {}
    if scanner is not None:  # the same rays on BVHs from each constructor (the env uses RAY_MESH_BVH)
        scan_ms_by_bvh[RAY_MESH_BVH] = 1e3 * kernels_s / steps  # the scanner above
        for bvh in sorted({"sah", "lbvh", "median"} - {RAY_MESH_BVH}):
            other = HeightScanner(terrain_ray_mesh(ground, sim.device, bvh), num_envs, device=sim.device)
            cast = lambda o=other: o.update(sim.base_pos, sim.base_quat)  # noqa: E731
            cast()
            scan_ms_by_bvh[bvh] = 1e3 * _timed(cast, steps, sim.device) / steps

    step_s = physics_s + kernels_s
    row = {
        "num_envs": num_envs,
        "terrain": terrain,
        "contacts": "newton" if cfg.newton_contacts else "mujoco",
        "height_scan": scanner is not None,
        "steps": steps,
        "env_steps_per_s": num_envs * steps / step_s,
        "physics_only_env_steps_per_s": num_envs * steps / physics_s,
        "physics_steps_per_s": num_envs * steps * cfg.substeps / physics_s,
        "ms_per_policy_step": {
            "physics": 1e3 * physics_s / steps,
            "kernels": 1e3 * kernels_s / steps,
            "reset": 1e3 * reset_s / steps,
        },
        "reset_fraction": float(reset_mask.mean()),
        "height_scan_share_of_step": kernels_s / step_s,
        "height_scan_ms_by_bvh": scan_ms_by_bvh,
        "ray_mesh_triangles": int(scanner.mesh.indices.shape[0] // 3) if scanner is not None else 0,
        "cuda_graph": sim.graph is not None,
        "overflow_worlds": overflow,
        "finite": finite,
        "build_s": build_s,
        "gpu_memory": gpu_memory(sim.device),
    }
    sim.close()  # the next world count starts from a clean device
    return row


def bench_full_step(num_envs: int, device: str, task: str = "MTL", steps: int = 200, warmup: int = 20,
                    seed: int = 0, contacts: str = "default") -> dict:  # fmt: skip
    """The full env policy step (all kernels, resets included) beside physics alone, in the same run.

    Physics alone replays a graph of just the physics step (actions -> substeps -> contacts -> state);
    the height scan is timed alone over all envs; the full step is ``Go2Env.step`` with random actions.
    The three are timed in alternating blocks of ``FULL_STEP_BLOCK`` steps, so all see the same states.
    """
    import torch

    from newton_go2.env.go2_env import Go2Env
    from newton_go2.env.sim import MUJOCO_HEIGHTFIELD_CONTACTS

    t_build = time.perf_counter()
    sim_cfg = MUJOCO_HEIGHTFIELD_CONTACTS if contacts == "mujoco" else None
    with contextlib.closing(Go2Env(task, num_envs, device, seed, sim=sim_cfg)) as env:
        build_s = time.perf_counter() - t_build
        sim, dev = env.sim, env.sim.device
        physics, post_physics = sim.physics_step, env._post_physics_step
        if dev.is_cuda:  # each part as its own graph, as the full step replays them together
            graphs = []
            for part in (sim.physics_step, env._post_physics_step):
                with wp.ScopedCapture(device=dev) as capture:
                    part()
                graphs.append(capture.graph)
            physics = lambda: wp.capture_launch(graphs[0])  # noqa: E731
            post_physics = lambda: wp.capture_launch(graphs[1])  # noqa: E731

        def scan():
            env.scanner.update(sim.base_pos, sim.base_quat)

        gen = torch.Generator(device=env.device).manual_seed(seed)
        actions = 0.3 * torch.randn(num_envs, env.num_actions, device=env.device, generator=gen)

        def full():
            env.step(actions)

        for _ in range(warmup):
            full()
        # Interleaved blocks: physics alone never resets, so timed after the full run it would play
        # robots that fell and stayed down (more contacts) instead of the full step's mix of states.
        # The env's own kernels (post-physics) are timed after physics blocks, so they see fresh states.
        full_s = physics_s = post_s = scan_s = 0.0
        for block in _blocks(steps, FULL_STEP_BLOCK):
            full_s += _timed(full, block, dev)
            physics_s += _timed(physics, block, dev)
            post_s += _timed(post_physics, block, dev)
            scan_s += _timed(scan, block, dev)
        log = env.pop_log()
        row = {
            "num_envs": num_envs,
            "terrain": "mixed " + "/".join(env.terrain.types),
            "task": task,
            "contacts": "newton" if env.sim.cfg.newton_contacts else "mujoco",
            "steps": steps,
            "env_steps_per_s": num_envs * steps / full_s,
            "physics_only_env_steps_per_s": num_envs * steps / physics_s,
            "full_over_physics": physics_s / full_s,
            "ms_per_policy_step": {"full": 1e3 * full_s / steps, "physics": 1e3 * physics_s / steps,
                                   "env_kernels": 1e3 * post_s / steps, "height_scan": 1e3 * scan_s / steps},  # fmt: skip
            "height_scan_share_of_step": scan_s / full_s,
            "cuda_graph": env.graph is not None,
            "overflow_worlds": sim.overflow_worlds(),
            "finite": bool(torch.isfinite(env.t_obs).all()),
            "episodes_finished": log.get("Episode/episodes", 0.0),
            "build_s": build_s,
            "gpu_memory": gpu_memory(env.sim.device),
        }
    return row


def bench_train(num_envs: int, device: str, task: str = "MTL", iterations: int = 10, warmup: int = 2,
                seed: int = 0, torch_compile: str | None = None, surgery: str = "none") -> dict:  # fmt: skip
    """PPO training throughput: env steps per second of collection + update (24 steps per env per
    iteration, 5 epochs x 4 mini-batches), timed over ``iterations`` after ``warmup`` iterations
    (which also absorb ``torch_compile``'s compilation). ``surgery``: the update with PCGrad or
    CAGrad between tasks (``train.pcgrad``), as ``train --pcgrad`` / ``--cagrad`` run it."""
    import copy

    import torch
    from rsl_rl.algorithms import PPO

    from newton_go2.env.go2_env import Go2Env
    from newton_go2.tasks import load_task
    from newton_go2.train.config import ppo_cfg

    with contextlib.closing(Go2Env(task, num_envs, device, seed)) as env:
        cfg = ppo_cfg(load_task(task), pcgrad=surgery == "pcgrad", cagrad=surgery == "cagrad")
        alg = PPO.construct_algorithm(env.get_observations(), env, copy.deepcopy(cfg), env.device)
        if torch_compile is not None:
            alg.compile(torch_compile)
        obs = env.get_observations()
        collect_s = update_s = 0.0
        for it in range(warmup + iterations):
            t0 = time.perf_counter()
            with torch.inference_mode():
                for _ in range(cfg["num_steps_per_env"]):
                    obs, rew, dones, extras = env.step(alg.act(obs))
                    alg.process_env_step(obs, rew, dones, extras)
                alg.compute_returns(obs)
            wp.synchronize_device(env.sim.device)
            t1 = time.perf_counter()
            alg.update()
            if env.device.startswith("cuda"):
                torch.cuda.synchronize()
            t2 = time.perf_counter()
            if it >= warmup:
                collect_s += t1 - t0
                update_s += t2 - t1
        memory = gpu_memory(env.sim.device)  # env, rollout storage and update all still allocated
    steps = iterations * cfg["num_steps_per_env"] * num_envs
    return {
        "num_envs": num_envs, "task": task, "iterations": iterations,
        "env_steps_per_s": steps / (collect_s + update_s),
        "collection_env_steps_per_s": steps / collect_s,
        "s_per_iteration": {"collect": collect_s / iterations, "update": update_s / iterations},
        "check_for_nan": cfg["check_for_nan"], "torch_compile": torch_compile, "surgery": surgery,
        "gpu_memory": memory,
    }  # fmt: skip


def bench_distributed(gpus: list[int], device: str, workdir, task: str = "B1", num_envs: int = 1024,
                      iterations: int = 30, warmup: int = 5, seed: int = 0, echo=print) -> list[dict]:
    """Training throughput of ``newton-go2 train --distributed`` at each rank count in ``gpus`` (one
    torchrun per count, one process a GPU, ``num_envs`` worlds a rank: weak scaling), timed from rank
    0's progress.jsonl over the iterations after ``warmup`` (the all-reduce makes rank 0 wait for the
    slowest rank). Scaling efficiency = throughput / (ranks x the 1-rank throughput of the same code)."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    rows = []
    for n in gpus:
        log_root = Path(workdir) / f"ranks_{n}"
        cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", str(n),
               "-m", "newton_go2", "train", "--task", task, "--num-envs", str(num_envs), "--seed", str(seed),
               "--max-iterations", str(warmup + iterations), "--device", device, "--distributed", "--quiet",
               "--log-root", str(log_root), "--run-name", "bench"]  # fmt: skip
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            raise RuntimeError(f"{n} ranks: torchrun exited {proc.returncode}: {proc.stderr.strip()[-1500:]}")
        run = log_root / task / "bench"
        timed = [r for r in map(json.loads, (run / "progress.jsonl").read_text().splitlines()) if r["iteration"] >= warmup]
        s_per_it = sum(r["collect_s"] + r["learn_s"] for r in timed) / len(timed)
        cfg = json.loads((run / "config.json").read_text())
        steps_per_it = cfg["ppo"]["num_steps_per_env"] * num_envs * n  # every rank steps its own worlds
        rows.append({"ranks": n, "task": task, "num_envs_per_rank": num_envs, "iterations": len(timed),
                     "s_per_iteration": s_per_it, "env_steps_per_s": steps_per_it / s_per_it})  # fmt: skip
        echo(f"{n} rank(s): {steps_per_it / s_per_it:,.0f} env steps/s ({s_per_it:.3f} s an iteration)")
    one = next((r["env_steps_per_s"] for r in rows if r["ranks"] == 1), None)
    for r in rows:
        r["scaling_efficiency"] = r["env_steps_per_s"] / (r["ranks"] * one) if one else None
    return rows


def machine_info(device: str) -> dict:
    dev = wp.get_device(device)
    import newton

    return {
        "device": str(dev),
        "gpu_name": dev.name if dev.is_cuda else None,
        "host": platform.node(),
        "cpu": platform.processor() or platform.machine(),
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "newton": newton.__version__,
        "warp": wp.__version__,
    }
